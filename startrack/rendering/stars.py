"""Star tables for the renderer: random fields, catalogue stars projected through a camera, and their check.

A star table is a :class:`~startrack.table.Table` with columns ``x``, ``y``
(px, finite), ``flux_e`` (total electrons, >= 0) and optionally ``id``,
``mag``, ``ra``, ``dec``, which the truth table carries along.
"""

from __future__ import annotations

__all__ = ["MAX_FLUX_E", "random_stars", "check_stars", "stars_from_catalog", "as_generator"]

import numpy as np

from startrack._validate import check_count, check_finite, check_frame_shape, check_nonnegative, check_positive
from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError
from startrack.limits import array_bytes, check_memory
from startrack.sky import V_ZERO_POINT_PHOTONS, apply_proper_motion, mag_to_electrons
from startrack.table import Table

#: largest star flux render accepts, electrons (numpy's Poisson sampler stops near 9e18)
MAX_FLUX_E = 1e15
#: peak bytes per star of random_stars: four columns and two float64 temporaries
_BYTES_PER_STAR = 48
#: peak bytes per star with a minimum separation: candidates (twice as many), k-d trees, pairs
_BYTES_PER_STAR_SEPARATED = 400


def as_generator(name: str, rng) -> np.random.Generator:
    """``np.random.default_rng(rng)``; ParameterError naming `name` for anything it does not take.

    Parameters
    ----------
    name : str
        The parameter's name, for the message.
    rng : None, int >= 0, sequence of ints, SeedSequence, BitGenerator or Generator
        As :func:`numpy.random.default_rng` takes.
    """
    if isinstance(rng, (str, bytes, float, np.floating)):
        ok = False
    else:
        try:
            return np.random.default_rng(rng)
        except (TypeError, ValueError):
            ok = False
    if not ok:
        text = repr(rng)
        text = text if len(text) <= 60 else text[:57] + "..."
        raise ParameterError(
            f"`{name}` must be None, an integer seed >= 0 or a numpy Generator, got {text} ({type(rng).__name__})"
        )


def random_stars(
    n: int,
    shape,
    flux_range_e=(1e3, 1e5),
    rng=None,
    *,
    margin: float = 5.0,
    min_separation: float = 0.0,
    max_rounds: int = 100,
) -> Table:
    """Random star field: uniform positions, log-uniform fluxes.

    Parameters
    ----------
    n : int
        Number of stars, >= 0.
    shape : (int, int)
        Frame shape (H, W), pixels.
    flux_range_e : (float, float)
        (lo, hi) total electrons per star, 0 < lo <= hi; fluxes are
        log-uniform in [lo, hi].
    rng : int, Generator or None
    margin : float
        Minimum distance of a centre from the frame's outer pixel edges, px.
    min_separation : float
        Minimum distance between any two centres, px (0: no constraint).
        Dart throwing in vectorised rounds: each round draws candidates and
        keeps those that clear the accepted stars and earlier candidates.
    max_rounds : int
        Rounds before giving up (ParameterError: the field is too crowded).

    Returns
    -------
    Table
        Columns ``id`` (0..n-1), ``x``, ``y`` (px), ``flux_e``.

    Raises
    ------
    ParameterError
        A bad argument, a field too crowded for `min_separation`, or more
        stars than fit in the memory limit of :mod:`startrack.limits` (about
        48 bytes per star, 400 with `min_separation`).
    """
    from scipy.spatial import cKDTree  # heavy: loaded on first use

    h, w = check_frame_shape("shape", shape)
    try:
        n_int = int(n)
        ok = bool(n_int == n) and n_int >= 0
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(f"`n` must be an integer >= 0, got {n!r}")
    n = n_int
    try:
        lo, hi = (float(v) for v in flux_range_e)
    except (TypeError, ValueError):
        raise ParameterError(f"`flux_range_e` must be two numbers (lo, hi) in e-, got {flux_range_e!r}") from None
    check_positive("flux_range_e", [lo, hi])
    if hi < lo:
        raise ParameterError(f"`flux_range_e` must be (lo, hi) with lo <= hi, got {flux_range_e!r}")
    for name, value in (("margin", margin), ("min_separation", min_separation)):
        check_nonnegative(name, value)
        if np.ndim(value) != 0:
            raise ParameterError(f"`{name}` must be a single number >= 0 (px), got {value!r}")
    margin, min_separation = float(margin), float(min_separation)
    max_rounds = check_count("max_rounds", max_rounds)
    x_lo, x_hi = -0.5 + margin, w - 0.5 - margin
    y_lo, y_hi = -0.5 + margin, h - 0.5 - margin
    if n and (x_hi <= x_lo or y_hi <= y_lo):
        raise ParameterError(f"`margin` {margin!r} leaves no room on a frame of shape {(h, w)}")
    per_star = _BYTES_PER_STAR if min_separation == 0 else _BYTES_PER_STAR_SEPARATED
    check_memory(f"`n`={n} random stars", array_bytes(n, itemsize=per_star), hint="ask for fewer stars")
    rng = as_generator("rng", rng)
    if min_separation == 0 or n <= 1:
        x = rng.uniform(x_lo, x_hi, n)
        y = rng.uniform(y_lo, y_hi, n)
    else:
        acc = np.empty((0, 2))
        for _ in range(max_rounds):
            need = n - len(acc)
            cand = np.column_stack([rng.uniform(x_lo, x_hi, 2 * need), rng.uniform(y_lo, y_hi, 2 * need)])
            ok = np.ones(len(cand), bool)
            if len(acc):
                d, _ = cKDTree(acc).query(cand, k=1)
                ok &= d >= min_separation
            pairs = cKDTree(cand).query_pairs(min_separation, output_type="ndarray")
            if len(pairs):
                # drop the later candidate of each close pair (keeps the field's statistics uniform)
                ok[pairs.max(axis=1)] = False
            acc = np.vstack([acc, cand[ok][:need]])
            if len(acc) >= n:
                break
        else:
            raise ParameterError(
                f"cannot place `n`={n} stars with `min_separation`={min_separation} on a frame of shape "
                f"{(h, w)} with margin {margin} (placed {len(acc)})"
            )
        x, y = acc[:n, 0], acc[:n, 1]
    flux = np.exp(rng.uniform(np.log(lo), np.log(hi), n))
    return Table({"id": np.arange(n), "x": x, "y": y, "flux_e": flux})


def check_stars(stars) -> Table:
    """`stars` as a checked star Table (a dict is converted); an empty table gets the four basic columns.

    Raises
    ------
    ParameterError
        Not a Table or dict, missing ``x``, ``y`` or ``flux_e``, non-finite
        positions, negative or NaN fluxes, or a flux above :data:`MAX_FLUX_E`.
    """
    if not isinstance(stars, Table):
        if isinstance(stars, dict):
            stars = Table(stars)
        else:
            raise ParameterError(f"`stars` must be a Table with x, y, flux_e columns, got {type(stars).__name__}")
    if len(stars) == 0:
        return Table({"id": np.zeros(0, int), "x": np.zeros(0), "y": np.zeros(0), "flux_e": np.zeros(0)})
    missing = [c for c in ("x", "y", "flux_e") if c not in stars]
    if missing:
        raise ParameterError(f"`stars` lacks column(s) {missing}; it has {stars.colnames}")
    for c in ("x", "y"):
        check_finite(f"stars['{c}']", stars[c])
    check_nonnegative("stars['flux_e']", stars["flux_e"])
    if np.max(stars["flux_e"]) > MAX_FLUX_E:
        raise ParameterError(
            f"`stars['flux_e']` must be <= {MAX_FLUX_E:g} e- (the Poisson sampler's range), "
            f"got {float(np.max(stars['flux_e'])):g}"
        )
    return stars


def stars_from_catalog(
    catalog: Table,
    camera,
    attitude,
    detector: Detector,
    *,
    aperture_mm: float,
    mag_limit=None,
    epoch=None,
    zero_point_photons=None,
    throughput: float = 1.0,
    margin: float = -10.0,
) -> Table:
    """Project catalogue stars onto the frame and give each its electrons.

    Parameters
    ----------
    catalog : Table
        ``id``, ``ra``, ``dec`` (rad), ``mag`` (and ``pm_ra``, ``pm_dec`` for `epoch`).
    camera : startrack.camera.Camera
        Its shape must equal the detector's.
    attitude
        Anything :func:`startrack.sky.as_attitude_matrix` takes.
    detector : Detector
        Exposure time and QE.
    aperture_mm : float
        Entrance pupil diameter, mm.
    mag_limit : float, optional
        Keep stars with mag <= mag_limit.
    epoch : float, optional
        Apply proper motion to this epoch (years) first.
    zero_point_photons, throughput
        See :func:`startrack.sky.mag_to_electrons`.
    margin : float
        Keep stars whose centre is at least `margin` px inside the frame edge;
        negative keeps stars just outside whose light spills in. Default -10.

    Returns
    -------
    Table
        ``id``, ``x``, ``y``, ``flux_e``, ``mag``, ``ra``, ``dec``, brightest first.
    """
    if not isinstance(camera, Camera):
        raise ParameterError(f"`camera` must be a Camera, got {type(camera).__name__}")
    if tuple(camera.shape) != tuple(detector.shape):
        raise ShapeError(f"`camera` shape {camera.shape} differs from the detector shape {detector.shape}")
    cat = catalog
    if epoch is not None:
        cat = apply_proper_motion(cat, epoch)
    if mag_limit is not None:
        check_finite("mag_limit", mag_limit)
        cat = cat[np.flatnonzero(cat["mag"] <= mag_limit)]
    xy, on = camera.project(cat["ra"], cat["dec"], attitude, margin=margin)
    cat = cat[np.flatnonzero(on)]
    xy = xy[on]
    zp = V_ZERO_POINT_PHOTONS if zero_point_photons is None else zero_point_photons
    flux = mag_to_electrons(cat["mag"], aperture_mm=aperture_mm, exposure_s=detector.exposure_s,
                            qe=detector.qe, throughput=throughput, zero_point_photons=zp)
    t = Table({"id": cat["id"], "x": xy[:, 0], "y": xy[:, 1], "flux_e": flux, "mag": cat["mag"],
               "ra": cat["ra"], "dec": cat["dec"]})
    return t.sorted("flux_e", descending=True)
