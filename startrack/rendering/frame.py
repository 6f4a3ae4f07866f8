"""One frame from a star table: the exact mean image, the detector's recording, and the truth table.

A star touches only a ``k x k`` stamp around the pixel that holds its centre;
all stamps come from one vectorised ``psf.stamp`` call and are scatter-added
into the frame with one ``np.bincount`` on flat pixel indices (no per-star
Python loop). The mean image is exact (the PSF's pixel integrals); the
:class:`~startrack.detector.Detector` then adds shot noise, read noise, gain,
offset, rounding and clipping.

The truth table has one row per input star, in input order: ``id``, ``x``,
``y`` (px), ``flux_e`` (total electrons of the star), ``flux_frame_e``
(electrons of its stamp that landed on the frame), ``flags``
(:class:`~startrack.flags.Flag`: ``OUTSIDE_FRAME`` when the centre lies
outside the frame area [-0.5, W - 0.5] x [-0.5, H - 0.5], ``PARTLY_OUTSIDE``
when the centre is on the frame but the stamp is cut by the edge,
``SATURATED`` when a pixel of the 3 x 3 around the star's centre pixel is at
or above the detector's saturation level), and ``mag`` (and ``ra``, ``dec``
for sky fields) where known.

Moving stars (``smear_px`` or ``paths``): the PSF is integrated along each
star's path during the exposure (:mod:`startrack.rendering.streaks`, better
than 1e-4 relative per pixel against a brute-force time integral). Their
truth adds ``dx``, ``dy`` (px, the streak: position at the end of the star's
exposure minus the start) and ``t_mid_s`` (s, the star's mid-exposure time;
its row's with a rolling shutter); ``x``, ``y`` are the positions at
``t_mid_s``. ``STREAK_CUT`` marks a streak whose path leaves the frame area
(the truth keeps its full length), ``PARTLY_OUTSIDE`` a streak whose light is
cut by the edge, ``SATURATED`` a saturated pixel near any point of the streak.
"""

from __future__ import annotations

__all__ = ["mean_signal", "render", "render_memory", "check_render_memory"]

import numpy as np

from startrack._validate import as_real, check_finite, check_frame_shape
from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.limits import array_bytes, check_memory
from startrack.motion import Exposure, LinearPaths, StarPaths
from startrack.psf import PSF, PixelGaussian, smear_nodes
from startrack.rendering.stars import as_generator, check_stars
from startrack.rendering.streaks import streak_memory, streak_signal
from startrack.sensor import Sensor
from startrack.table import Table


def _stamp_size(psf, stamp_size, shape):
    k = psf.stamp_size() if stamp_size is None else stamp_size
    try:
        k_int = int(k)
        ok = bool(k_int == k) and k_int >= 1 and k_int % 2 == 1
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(f"`stamp_size` must be an odd integer >= 1, got {k!r}")
    if k_int > max(shape):
        raise ParameterError(
            f"`stamp_size` {k_int} (the PSF's stamp) is larger than the frame {shape}; pass a smaller stamp_size "
            f"or a larger frame"
        )
    return k_int


#: peak bytes per frame pixel of a noisy render: the mean image, its copy with background, the Poisson
#: draw, the float frame and the read noise (five float64 arrays) plus the output
_BYTES_PER_PIXEL = 48
#: peak bytes per stamp pixel: the stamp, its flux-scaled copy, flat indices, the mask, the selected
#: indices and weights, and the on-frame flux sum (float64 and int64 arrays)
_BYTES_PER_STAMP_PIXEL = 56
#: bytes per star outside the stamps: truth columns and the 3 x 3 saturation check
_BYTES_PER_STAR = 400


def render_memory(n_stars: int, shape, k: int, *, n_nodes=None, rolling: bool = False) -> int:
    """Estimated peak bytes of :func:`render` for `n_stars` stars on a frame of `shape` with k x k stamps.

    Parameters
    ----------
    n_stars : int
        Stars in the table.
    shape : (int, int)
        Frame shape (H, W), pixels.
    k : int
        Stamp size, pixels (``psf.stamp_size()`` by default).
    n_nodes : int, optional
        Smeared stars: the time-quadrature nodes of all streaks (about
        ``5 * ceil(length_px / 0.5)`` per star); each node is a k x k stamp.
    rolling : bool
        Rolling shutter (k PSF evaluations per node).

    Returns
    -------
    int
        Bytes: 48 per frame pixel + 56 per stamp pixel + 400 per star (an
        upper bound within a factor of about 2 of the measured peak); with
        `n_nodes`, plus :func:`~startrack.rendering.streaks.streak_memory`
        (160 per node, one chunk of node stamps, 16 per frame pixel).
    """
    h, w = shape
    static = (array_bytes(h, w, itemsize=_BYTES_PER_PIXEL) + array_bytes(n_stars, k, k, itemsize=_BYTES_PER_STAMP_PIXEL)
              + array_bytes(n_stars, itemsize=_BYTES_PER_STAR))
    if n_nodes is None:
        return static
    return static + streak_memory(n_nodes, shape, k, rolling=rolling)


def _check_render_memory(n_stars, shape, k):
    check_memory(
        f"rendering {n_stars} star(s) with {k}x{k} stamps on a frame of `shape`={tuple(shape)}",
        render_memory(n_stars, shape, k),
        hint="use a smaller frame, fewer stars or a smaller `stamp_size`",
    )


def check_render_memory(n_stars, shape, psf: PSF, stamp_size=None, *, smear_length_px: float = 0.0) -> None:
    """ParameterError when rendering `n_stars` stars of `psf` on a frame of `shape` would exceed the memory limit.

    :func:`render` checks this itself; callers that build the star table
    first (:func:`~startrack.rendering.render_field`) call it before, so that a
    huge request is refused before the table is made. A `n_stars` that is
    not an integer >= 0 is left for the star-table builder to name.

    Parameters
    ----------
    n_stars : int
        Stars to render.
    shape : (int, int)
        Frame shape (H, W), pixels.
    psf : PSF
        Its ``stamp_size()`` is the default stamp.
    stamp_size : int, optional
        Odd stamp size k.
    smear_length_px : float
        Longest streak, px (0: static stars); counts its quadrature nodes.
    """
    h, w = check_frame_shape("shape", shape)
    if not isinstance(psf, PSF):
        raise ParameterError(f"`psf` must be a startrack.psf.PSF, got {type(psf).__name__}")
    try:
        n = int(n_stars)
        ok = n == n_stars and n >= 0
    except (TypeError, ValueError, OverflowError):
        ok = False
    if ok:
        k = _stamp_size(psf, stamp_size, (h, w))
        _check_render_memory(n, (h, w), k)
        length = float(smear_length_px)
        if length > 0 and np.isfinite(length):
            nodes = n * len(smear_nodes(length)[0])
            check_memory(f"smearing {n} star(s) over {nodes} quadrature nodes with {k}x{k} stamps",
                         render_memory(n, (h, w), k, n_nodes=nodes),
                         hint="use shorter streaks (lower rate or exposure), fewer stars or a smaller `stamp_size`")


def mean_signal(stars, psf: PSF, shape, *, stamp_size=None, smear_px=None, paths=None):
    """Mean star electrons per pixel (H, W) float64, and per-star flux on the frame and flags.

    Parameters
    ----------
    stars : Table
        Star table (``x``, ``y`` in px, ``flux_e`` in e-), as for :func:`render`.
    psf : PSF
        The PSF whose stamps are added.
    shape : (int, int)
        Frame shape (H, W), pixels.
    stamp_size : int, optional
        Odd stamp size k; default ``psf.stamp_size()``.
    smear_px, paths
        Moving stars, as for :func:`render`.

    Returns
    -------
    image : ndarray (H, W)
        Mean star electrons per pixel, no background.
    flux_frame_e : ndarray (n,)
        Electrons of each star's stamp that landed on the frame.
    flags : ndarray of int64 (n,)
        ``OUTSIDE_FRAME`` and ``PARTLY_OUTSIDE`` bits (see the module docstring).
    """
    h, w = check_frame_shape("shape", shape)
    stars = check_stars(stars)
    k = _stamp_size(psf, stamp_size, (h, w))
    n = len(stars)
    _check_render_memory(n, (h, w), k)
    motion = _motion(stars, smear_px, paths, (h, w), None)
    if motion is not None:
        img, flux_frame, flags, _, _ = streak_signal(motion, stars["flux_e"], psf, (h, w), k,
                                                     base_bytes=render_memory(n, (h, w), k))
        return img, flux_frame, flags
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


def render(stars, psf: PSF, detector: Detector, rng=None, noise: bool = True, *, stamp_size=None, sensor=None,
           smear_px=None, paths=None):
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
        Smeared stars use this stamp at each time node along the streak.
    smear_px : (dx, dy) or (n, 2) array, optional
        Uniform image motion during the exposure, px (end minus start of the
        exposure), one vector for every star or one per star; the stars'
        ``x``, ``y`` are then their mid-exposure positions. The PSF is
        integrated along each streak (:mod:`startrack.rendering.streaks`).
    paths : startrack.motion.StarPaths, optional
        General motion (a trajectory seen through a camera, rolling
        shutter: :class:`~startrack.motion.SkyPaths`); its mid-exposure
        positions must be the stars' ``x``, ``y`` (within 1e-6 px).
        :func:`render_sky` builds it from a trajectory. Not with `smear_px`.
    sensor : Sensor, optional
        Real-sensor effects (:class:`~startrack.sensor.Sensor`: pixel
        response, defects, non-uniformity, stray light, cosmic rays). None or
        an ideal sensor: the frame is exactly the one without. Otherwise the
        truth's meta holds ``sensor`` (its description) and
        ``sensor_events`` (a Table of the defects and this frame's hits), and
        ``flags`` gains ``DEFECT`` / ``COSMIC_RAY`` for stars whose 3 x 3
        touches one. Intra-pixel sensitivity and diffusion need a
        PixelGaussian PSF. Telegraph states and hits are drawn from `rng`
        (with ``noise=False``: the expected frame, no hits).

    Returns
    -------
    frame : ndarray (H, W)
    truth : Table
        See the module docstring.

    Raises
    ------
    ParameterError
        Non-finite positions, negative or NaN fluxes, a stamp larger than the
        frame, missing columns, an `rng` that is not an int, a Generator or
        None, or a request whose estimated memory (:func:`render_memory`)
        exceeds the limit of :mod:`startrack.limits` (smeared stars: with
        their quadrature nodes); a NaN or infinite `smear_px`, a streak
        longer than the frame (|dx| >= W or |dy| >= H), both `smear_px` and
        `paths`, or `paths` whose mid-exposure positions are not the table's.
    ShapeError
        A `smear_px` that is neither (dx, dy) nor (n, 2), or `paths` for
        another number of stars.
    """
    if not isinstance(detector, Detector):
        raise ParameterError(f"`detector` must be a Detector, got {type(detector).__name__}")
    if not isinstance(psf, PSF):
        raise ParameterError(f"`psf` must be a startrack.psf.PSF, got {type(psf).__name__}")
    stars = check_stars(stars)
    if not isinstance(noise, (bool, np.bool_, int, np.integer)):
        raise ParameterError(f"`noise` must be True or False, got {noise!r} ({type(noise).__name__})")
    gen = as_generator("rng", rng) if noise else None
    sensor = _check_sensor(sensor, psf, detector)
    stamp_psf = sensor.collection_psf(psf.sigma) if sensor is not None and sensor.response.needs_gaussian else psf
    signal, flux_frame, flags, motion_cols, probe = _signal(stars, stamp_psf, detector, stamp_size, smear_px, paths)
    cols = {"id": stars["id"] if "id" in stars else np.arange(len(stars))}
    cols["x"] = np.asarray(stars["x"], dtype=float)
    cols["y"] = np.asarray(stars["y"], dtype=float)
    cols["flux_e"] = np.asarray(stars["flux_e"], dtype=float)
    cols["flux_frame_e"] = flux_frame
    for extra in ("mag", "ra", "dec"):
        if extra in stars:
            cols[extra] = stars[extra]
    if motion_cols is not None:
        cols.update(motion_cols)
    cols["flags"] = flags
    truth = Table(cols, {"psf": psf.describe(), "detector": detector.describe()})
    mean = signal + detector.mean_background_e()  # finite and >= 0 by construction: no re-validation
    if sensor is not None:
        sf = sensor.expose(signal, background_e=detector.background_e, dark_current_e_s=detector.dark_current_e_s,
                           exposure_s=detector.exposure_s, rng=gen)
        mean = sf.mean_e
        flags = flags | sf.star_flags(cols["x"], cols["y"])
        truth.meta.update(sensor=sensor.describe(), sensor_events=sf.events)
    if noise:
        frame = detector.record(mean, gen)
        level = detector.saturation_adu
    else:
        frame = mean
        level = (detector.saturation_adu - detector.offset_adu) * detector.gain_e_per_adu
    truth["flags"] = flags | _saturated(frame, level, stars, detector.shape, probe)
    return frame, truth


def _check_sensor(sensor, psf, detector):
    """The sensor to apply (None when ideal); ParameterError for a wrong type or a PSF it cannot take."""
    if sensor is None:
        return None
    if not isinstance(sensor, Sensor):
        raise ParameterError(f"`sensor` must be a startrack.sensor.Sensor or None, got {type(sensor).__name__}")
    if sensor.is_ideal:
        return None
    sensor.check_shape(detector.shape)
    if sensor.response.needs_gaussian and not isinstance(psf, PixelGaussian):
        raise ParameterError(f"intra-pixel sensitivity and charge diffusion need a PixelGaussian PSF, got "
                             f"{type(psf).__name__}; use crosstalk only, or a PixelGaussian")
    return sensor


def _saturated(frame, level, stars, shape, probe=None):
    """SATURATED bit for stars with a pixel >= `level` in the 3 x 3 pixels around their centre pixel.

    `probe` (owner, ix, iy): centre pixels along smeared stars' streaks, checked instead.
    """
    n = len(stars)
    out = np.zeros(n, np.int64)
    if n == 0 or not np.isfinite(level):
        return out
    h, w = shape
    if probe is not None:
        owner, ix, iy = probe
    else:
        owner = None
        ix = np.floor(np.asarray(stars["x"], float) + 0.5).astype(np.int64)
        iy = np.floor(np.asarray(stars["y"], float) + 0.5).astype(np.int64)
    off = np.array([-1, 0, 1])
    rows = iy[:, None, None] + off[None, :, None]
    cols = ix[:, None, None] + off[None, None, :]
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    vals = np.where(inside, frame[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)], -np.inf)
    hit = (vals >= level).any(axis=(1, 2))
    if owner is not None:
        hit = np.bincount(owner[hit], minlength=n) > 0
    out[hit] = int(Flag.SATURATED)
    return out


def _motion(stars, smear_px, paths, shape, detector):
    """The StarPaths of a render (None for static stars), checked against the star table."""
    if smear_px is None and paths is None:
        return None
    if smear_px is not None and paths is not None:
        raise ParameterError("give `smear_px` (uniform streaks) or `paths` (general motion), not both")
    n = len(stars)
    xy = np.column_stack([np.asarray(stars["x"], float), np.asarray(stars["y"], float)]).reshape(n, 2)
    if paths is not None:
        if not isinstance(paths, StarPaths):
            raise ParameterError(f"`paths` must be a startrack.motion.StarPaths, got {type(paths).__name__}")
        if paths.n != n:
            raise ShapeError(f"`paths` describes {paths.n} star(s), the star table has {n}")
        _, mid = paths.mid_exposure(shape[0])
        off = np.abs(mid - xy)
        bad = ~(off <= 1e-6).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ParameterError(f"`paths` puts star {i} at {mid[i].tolist()} px at mid-exposure, the star table at "
                                 f"{xy[i].tolist()}: the table's x, y must be the mid-exposure positions")
        return paths
    arr = as_real("smear_px", smear_px)
    if arr.shape == (2,):
        dx, dy = arr[0], arr[1]
    elif arr.shape == (n, 2):
        dx, dy = arr[:, 0], arr[:, 1]
    else:
        raise ShapeError(f"`smear_px` must be (dx, dy) px or an array of shape ({n}, 2), got shape {arr.shape}")
    check_finite("smear_px", arr)
    exposure = None if detector is None else Exposure(detector.exposure_s)
    return LinearPaths(xy[:, 0], xy[:, 1], dx, dy, exposure)


def _signal(stars, psf, detector, stamp_size, smear_px, paths):
    """Mean star image, flux on the frame, flags, truth columns of moving stars and the saturation probe."""
    shape = detector.shape
    motion = _motion(stars, smear_px, paths, shape, detector)
    if motion is None:
        signal, flux_frame, flags = mean_signal(stars, psf, shape, stamp_size=stamp_size)
        return signal, flux_frame, flags, None, None
    k = _stamp_size(psf, stamp_size, shape)
    n = len(stars)
    _check_render_memory(n, shape, k)
    signal, flux_frame, flags, streaks, probe = streak_signal(motion, stars["flux_e"], psf, shape, k,
                                                              base_bytes=render_memory(n, shape, k))
    cols = {"dx": streaks["dx"], "dy": streaks["dy"], "t_mid_s": streaks["t_mid_s"]}
    return signal, flux_frame, flags, cols, probe
