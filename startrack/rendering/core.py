"""Rendering: stars + PSF + detector (+ camera and attitude) -> frame and truth table.

Stage 1 of the pipeline. A star touches only a ``k x k`` stamp around the
pixel that holds its centre; all stamps come from one vectorised
``psf.stamp`` call and are scatter-added into the frame with one
``np.bincount`` on flat pixel indices (no per-star Python loop). The mean
image is exact (the PSF's pixel integrals); the :class:`~startrack.detector.Detector`
then adds shot noise, read noise, gain, offset, rounding and clipping.

Truth tables (:class:`~startrack.table.Table`) have one row per input star,
in input order: ``id``, ``x``, ``y`` (px), ``flux_e`` (total electrons of the
star), ``flux_frame_e`` (electrons of its stamp that landed on the frame),
``flags`` (:class:`~startrack.flags.Flag`: ``OUTSIDE_FRAME`` when the centre
lies outside the frame area [-0.5, W - 0.5] x [-0.5, H - 0.5],
``PARTLY_OUTSIDE`` when the centre is on the frame but the stamp is cut by
the edge, ``SATURATED`` when a pixel of the 3 x 3 around the star's centre
pixel is at or above the detector's saturation level), and ``mag`` (and
``ra``, ``dec`` for sky fields) where known.

Reproducible renders: :func:`render_field` and :func:`render_sky_field` take
an integer seed and return the settings dict that :func:`rerender` turns
back into the same frame; :func:`save_render` writes frame, truth CSV and
JSON sidecar.
"""

from __future__ import annotations

__all__ = [
    "random_stars",
    "render",
    "render_sky",
    "render_field",
    "render_sky_field",
    "rerender",
    "save_render",
    "psf_from_dict",
    "stars_from_catalog",
]

import logging

import numpy as np

from startrack._validate import check_finite, check_frame_shape, check_nonnegative, check_positive
from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.psf.models import PSF, Airy, ImagePSF, PixelGaussian
from startrack.table import Table

log = logging.getLogger(__name__)

#: largest star flux render accepts, electrons (numpy's Poisson sampler stops near 9e18)
MAX_FLUX_E = 1e15


# ---------------------------------------------------------------------------
# star tables
# ---------------------------------------------------------------------------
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
    """
    from scipy.spatial import cKDTree

    h, w = check_frame_shape("shape", shape)
    try:
        n_int = int(n)
        ok = n_int == n and n_int >= 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`n` must be an integer >= 0, got {n!r}")
    n = n_int
    lo, hi = (float(v) for v in flux_range_e)
    check_positive("flux_range_e", [lo, hi])
    if hi < lo:
        raise ParameterError(f"`flux_range_e` must be (lo, hi) with lo <= hi, got {flux_range_e!r}")
    check_nonnegative("margin", margin)
    check_nonnegative("min_separation", min_separation)
    x_lo, x_hi = -0.5 + margin, w - 0.5 - margin
    y_lo, y_hi = -0.5 + margin, h - 0.5 - margin
    if n and (x_hi <= x_lo or y_hi <= y_lo):
        raise ParameterError(f"`margin` {margin!r} leaves no room on a frame of shape {(h, w)}")
    rng = np.random.default_rng(rng)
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


def _check_stars(stars) -> Table:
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


def psf_from_dict(d: dict) -> PSF:
    """A PSF from its ``describe()`` dict (PixelGaussian, Airy, or ImagePSF with its image)."""
    kind = d.get("type")
    if kind == "PixelGaussian":
        return PixelGaussian(d["sigma"])
    if kind == "Airy":
        return Airy(d["wavelength_um"], d["f_number"], d["pixel_pitch_um"], samples=d.get("samples"))
    if kind == "ImagePSF":
        if "image" not in d:
            raise ParameterError("`psf` ImagePSF description has no image (too large to store); pass the PSF")
        return ImagePSF(np.asarray(d["image"]), d["oversampling"], centre=d.get("centre"), total=d.get("total", 1.0))
    raise ParameterError(f"`psf` type must be one of ['Airy', 'ImagePSF', 'PixelGaussian'], got {kind!r}")


# ---------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------
def _stamp_size(psf, stamp_size, shape):
    k = psf.stamp_size() if stamp_size is None else stamp_size
    try:
        k_int = int(k)
        ok = k_int == k and k_int >= 1 and k_int % 2 == 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`stamp_size` must be an odd integer >= 1, got {k!r}")
    if k_int > max(shape):
        raise ParameterError(
            f"`stamp_size` {k_int} (the PSF's stamp) is larger than the frame {shape}; pass a smaller stamp_size "
            f"or a larger frame"
        )
    return k_int


def mean_signal(stars, psf: PSF, shape, *, stamp_size=None):
    """Mean star electrons per pixel (H, W) float64, and per-star flux on the frame and flags.

    Returns
    -------
    image : ndarray (H, W)
    flux_frame_e : ndarray (n,)
    flags : ndarray of int64 (n,)
    """
    h, w = check_frame_shape("shape", shape)
    stars = _check_stars(stars)
    k = _stamp_size(psf, stamp_size, (h, w))
    n = len(stars)
    x = np.asarray(stars["x"], dtype=float)
    y = np.asarray(stars["y"], dtype=float)
    flux = np.asarray(stars["flux_e"], dtype=float)
    flags = np.zeros(n, np.int64)
    flux_frame = np.zeros(n)
    if n == 0:
        return np.zeros((h, w)), flux_frame, flags
    ix = np.floor(x + 0.5).astype(np.int64)
    iy = np.floor(y + 0.5).astype(np.int64)
    r = k // 2
    centre_in = (x >= -0.5) & (x < w - 0.5) & (y >= -0.5) & (y < h - 0.5)
    stamp_in = (ix - r >= 0) & (ix + r < w) & (iy - r >= 0) & (iy + r < h)
    touches = (ix + r >= 0) & (ix - r < w) & (iy + r >= 0) & (iy - r < h) & (flux > 0)
    flags[~centre_in] |= int(Flag.OUTSIDE_FRAME)
    flags[centre_in & ~stamp_in] |= int(Flag.PARTLY_OUTSIDE)
    sel = np.flatnonzero(touches)
    img = np.zeros(h * w)
    if sel.size:
        stamps = psf.stamp(x[sel] - ix[sel], y[sel] - iy[sel], k) * flux[sel, None, None]  # (m, k, k)
        off = np.arange(k) - r
        rows = iy[sel, None] + off[None, :]  # (m, k)
        cols = ix[sel, None] + off[None, :]
        inside = ((rows >= 0) & (rows < h))[:, :, None] & ((cols >= 0) & (cols < w))[:, None, :]
        flat = rows[:, :, None] * w + cols[:, None, :]
        img = np.bincount(flat[inside], weights=stamps[inside], minlength=h * w)
        flux_frame[sel] = np.where(inside, stamps, 0.0).sum(axis=(1, 2))
    return img.reshape(h, w), flux_frame, flags


def render(stars, psf: PSF, detector: Detector, rng=None, noise: bool = True, *, stamp_size=None):
    """Render a star table through a PSF and a detector.

    Parameters
    ----------
    stars : Table
        Columns ``x``, ``y`` (px, finite) and ``flux_e`` (total electrons,
        >= 0); ``id``, ``mag``, ``ra``, ``dec`` are carried into the truth.
        An empty table gives a frame of background and noise only.
    psf : PSF
        PixelGaussian, Airy, ImagePSF or any :class:`~startrack.psf.PSF`.
    detector : Detector
        Frame shape and noise model.
    rng : int, Generator or None
        Noise source (unused with ``noise=False``).
    noise : bool
        True: the recorded ADU frame (``detector.dtype``). False: the exact
        mean-electron image, float64, including background and dark
        (``detector.mean_image_e``); for a PixelGaussian star with no
        background pixel (i, j) holds Np f(x_i, x0) f(y_j, y0) (paper Eq. 31).
    stamp_size : int, optional
        Odd stamp size k; default ``psf.stamp_size()``. Light outside the
        stamp is not rendered (``flux_frame_e`` in the truth says how much was).

    Returns
    -------
    frame : ndarray (H, W)
    truth : Table
        See the module docstring.

    Raises
    ------
    ParameterError
        Non-finite positions, negative or NaN fluxes, a stamp larger than the
        frame, missing columns.
    """
    if not isinstance(detector, Detector):
        raise ParameterError(f"`detector` must be a Detector, got {type(detector).__name__}")
    if not isinstance(psf, PSF):
        raise ParameterError(f"`psf` must be a startrack.psf.PSF, got {type(psf).__name__}")
    stars = _check_stars(stars)
    signal, flux_frame, flags = mean_signal(stars, psf, detector.shape, stamp_size=stamp_size)
    cols = {"id": stars["id"] if "id" in stars else np.arange(len(stars))}
    cols["x"] = np.asarray(stars["x"], dtype=float)
    cols["y"] = np.asarray(stars["y"], dtype=float)
    cols["flux_e"] = np.asarray(stars["flux_e"], dtype=float)
    cols["flux_frame_e"] = flux_frame
    for extra in ("mag", "ra", "dec"):
        if extra in stars:
            cols[extra] = stars[extra]
    cols["flags"] = flags
    truth = Table(cols, {"psf": psf.describe(), "detector": detector.describe()})
    mean = signal + detector.mean_background_e()  # finite and >= 0 by construction: no re-validation
    if noise:
        frame = detector._record(mean, np.random.default_rng(rng))
        level = detector.saturation_adu
    else:
        frame = mean
        level = (detector.saturation_adu - detector.offset_adu) * detector.gain_e_per_adu
    truth["flags"] = flags | _saturated(frame, level, stars, detector.shape)
    return frame, truth


def _saturated(frame, level, stars, shape):
    """SATURATED bit for stars with a pixel >= `level` in the 3 x 3 pixels around their centre pixel."""
    n = len(stars)
    out = np.zeros(n, np.int64)
    if n == 0 or not np.isfinite(level):
        return out
    h, w = shape
    ix = np.floor(np.asarray(stars["x"], float) + 0.5).astype(np.int64)
    iy = np.floor(np.asarray(stars["y"], float) + 0.5).astype(np.int64)
    off = np.array([-1, 0, 1])
    rows = iy[:, None, None] + off[None, :, None]
    cols = ix[:, None, None] + off[None, None, :]
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    vals = np.where(inside, frame[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)], -np.inf)
    out[(vals >= level).any(axis=(1, 2))] = int(Flag.SATURATED)
    return out


# ---------------------------------------------------------------------------
# sky fields
# ---------------------------------------------------------------------------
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
        Anything :func:`startrack.camera.as_attitude_matrix` takes.
    detector : Detector
        Exposure time and QE.
    aperture_mm : float
        Entrance pupil diameter, mm.
    mag_limit : float, optional
        Keep stars with mag <= mag_limit.
    epoch : float, optional
        Apply proper motion to this epoch (years) first.
    zero_point_photons, throughput
        See :func:`startrack.catalog.mag_to_electrons`.
    margin : float
        Keep stars whose centre is at least `margin` px inside the frame edge;
        negative keeps stars just outside whose light spills in. Default -10.

    Returns
    -------
    Table
        ``id``, ``x``, ``y``, ``flux_e``, ``mag``, ``ra``, ``dec``, brightest first.
    """
    from startrack.camera import Camera
    from startrack.sky.catalog import V_ZERO_POINT_PHOTONS, apply_proper_motion, mag_to_electrons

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


def render_sky(
    catalog: Table,
    camera,
    attitude,
    psf: PSF,
    detector: Detector,
    *,
    aperture_mm: float,
    mag_limit=None,
    epoch=None,
    zero_point_photons=None,
    throughput: float = 1.0,
    rng=None,
    noise: bool = True,
    stamp_size=None,
):
    """Render a catalogue field seen by `camera` at `attitude`.

    Stars are projected (:func:`stars_from_catalog`), given electrons by
    :func:`startrack.catalog.mag_to_electrons` (zero point, aperture, the
    detector's exposure and QE, throughput) and rendered by :func:`render`.

    Returns
    -------
    frame : ndarray (H, W)
    truth : Table
        As :func:`render`, with ``id`` the catalogue id (HR number for
        BSC5), ``mag``, ``ra``, ``dec``; brightest first.
    """
    stars = stars_from_catalog(
        catalog, camera, attitude, detector, aperture_mm=aperture_mm, mag_limit=mag_limit, epoch=epoch,
        zero_point_photons=zero_point_photons, throughput=throughput,
        margin=-(psf.stamp_size() if stamp_size is None else stamp_size),
    )
    return render(stars, psf, detector, rng=rng, noise=noise, stamp_size=stamp_size)


# ---------------------------------------------------------------------------
# reproducible renders
# ---------------------------------------------------------------------------
def _seed(seed):
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"`seed` must be an integer >= 0 (so the render can be repeated), got {seed!r}")
    stars_ss, noise_ss = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(stars_ss), np.random.default_rng(noise_ss)


def _version():
    try:
        from startrack._version import __version__

        return __version__
    except ImportError:  # pragma: no cover
        return "unknown"


def _sidecar_base(kind, seed, psf, detector, stamp_size, noise, frame) -> dict:
    """The sidecar settings every rendered frame carries (plain JSON types)."""
    return {
        "startrack_version": _version(),
        "kind": kind,
        "seed": int(seed),
        "shape": list(detector.shape),
        "psf": psf.describe(),
        "detector": detector.describe(),
        "stamp_size": None if stamp_size is None else int(stamp_size),
        "noise": bool(noise),
        "frame_dtype": str(frame.dtype),
    }


def render_field(
    shape,
    n_stars: int,
    psf: PSF,
    detector: Detector,
    seed: int,
    *,
    flux_range_e=(1e3, 1e5),
    margin: float = 5.0,
    min_separation: float = 0.0,
    noise: bool = True,
    stamp_size=None,
):
    """Random field, rendered reproducibly from an integer `seed`.

    The seed is split with ``SeedSequence(seed).spawn(2)`` into the star
    field's and the noise's streams.

    Returns
    -------
    frame, truth, settings
        `settings` (plain JSON types) holds every setting and the seed;
        ``rerender(settings)`` returns the same frame and truth.
    """
    if tuple(check_frame_shape("shape", shape)) != tuple(detector.shape):
        raise ShapeError(f"`shape` {tuple(shape)} differs from the detector shape {detector.shape}")
    star_rng, noise_rng = _seed(seed)
    stars = random_stars(n_stars, shape, flux_range_e, star_rng, margin=margin, min_separation=min_separation)
    frame, truth = render(stars, psf, detector, rng=noise_rng, noise=noise, stamp_size=stamp_size)
    settings = {
        **_sidecar_base("random", seed, psf, detector, stamp_size, noise, frame),
        "stars": {"n": int(n_stars), "flux_range_e": [float(v) for v in flux_range_e], "margin": float(margin),
                  "min_separation": float(min_separation)},
    }
    return frame, truth, settings


def render_sky_field(
    camera,
    attitude,
    psf: PSF,
    detector: Detector,
    seed: int,
    *,
    aperture_mm: float,
    catalog: str = "bsc5",
    mag_limit=None,
    epoch=None,
    zero_point_photons=None,
    throughput: float = 1.0,
    noise: bool = True,
    stamp_size=None,
):
    """A catalogue field rendered reproducibly; like :func:`render_field` for :func:`render_sky`.

    `catalog` is ``"bsc5"`` (the packaged copy) or a path to a BSC5-format
    file; `attitude` is (ra_deg, dec_deg, roll_deg) or a dict/matrix/quaternion.
    """
    from startrack.sky.catalog import read_bsc5
    from startrack.sky.rotations import as_attitude_matrix, matrix_to_quaternion, radecroll_from_matrix

    cat = read_bsc5(None if catalog == "bsc5" else catalog)
    R = as_attitude_matrix(attitude)
    _, noise_rng = _seed(seed)
    frame, truth = render_sky(
        cat, camera, R, psf, detector, aperture_mm=aperture_mm, mag_limit=mag_limit, epoch=epoch,
        zero_point_photons=zero_point_photons, throughput=throughput, rng=noise_rng, noise=noise,
        stamp_size=stamp_size,
    )
    ra, dec, roll = radecroll_from_matrix(R)
    settings = {
        **_sidecar_base("sky", seed, psf, detector, stamp_size, noise, frame),
        "catalog": str(catalog),
        "attitude": {"ra_deg": ra, "dec_deg": dec, "roll_deg": roll, "quaternion": matrix_to_quaternion(R).tolist(),
                     "matrix": R.tolist(),
                     "convention": "tetra3: roll = angle of north from image up, counter-clockwise"},
        "camera": camera.describe(),
        "sky": {"aperture_mm": float(aperture_mm), "mag_limit": None if mag_limit is None else float(mag_limit),
                "epoch": None if epoch is None else float(epoch),
                "zero_point_photons": None if zero_point_photons is None else float(zero_point_photons),
                "throughput": float(throughput)},
    }
    return frame, truth, settings


def rerender(settings: dict):
    """Render again from a settings dict (or sidecar) of :func:`render_field` / :func:`render_sky_field`.

    Returns
    -------
    frame, truth, settings
    """
    from startrack.camera import Camera

    if not isinstance(settings, dict) or "kind" not in settings:
        raise ParameterError("`settings` must be a render settings dict with a 'kind' key (from a sidecar)")
    psf = psf_from_dict(settings["psf"])
    det = Detector.from_dict(settings["detector"])
    if settings["kind"] == "random":
        s = settings["stars"]
        return render_field(
            settings["shape"], s["n"], psf, det, settings["seed"], flux_range_e=s["flux_range_e"],
            margin=s["margin"], min_separation=s["min_separation"], noise=settings["noise"],
            stamp_size=settings.get("stamp_size"),
        )
    if settings["kind"] == "sky":
        sky = settings["sky"]
        att = settings["attitude"]
        return render_sky_field(
            Camera.from_dict(settings["camera"]), np.asarray(att["matrix"]), psf, det, settings["seed"],
            aperture_mm=sky["aperture_mm"], catalog=settings["catalog"], mag_limit=sky["mag_limit"],
            epoch=sky["epoch"], zero_point_photons=sky["zero_point_photons"], throughput=sky["throughput"],
            noise=settings["noise"], stamp_size=settings.get("stamp_size"),
        )
    raise ParameterError(f"`settings['kind']` must be 'random' or 'sky', got {settings['kind']!r}")


def save_render(path, frame, truth: Table, settings: dict):
    """Write the frame, its truth CSV and JSON sidecar beside it (each atomically).

    ``field.png`` -> ``field.png``, ``field.truth.csv``, ``field.json``
    (see :func:`startrack.io.sidecar_paths`). Everything is rendered before
    anything is written; each file goes through a temporary file and a rename.

    Returns
    -------
    (frame_path, truth_path, sidecar_path)
    """
    from pathlib import Path

    from startrack.io import files as io_files
    from startrack.io import frames as io_frames

    path = Path(path)
    truth_path, side_path = io_files.sidecar_paths(path)
    settings = dict(settings, frame=path.name, truth=truth_path.name)
    io_frames.write_frame(path, frame)
    io_files.write_truth(truth_path, truth)
    io_files.write_sidecar(side_path, settings)
    return path, truth_path, side_path
