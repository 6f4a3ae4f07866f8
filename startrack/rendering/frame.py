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
"""

from __future__ import annotations

__all__ = ["mean_signal", "render", "render_memory", "check_render_memory"]

import numpy as np

from startrack._validate import check_frame_shape
from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.limits import array_bytes, check_memory
from startrack.psf import PSF
from startrack.rendering.stars import as_generator, check_stars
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


def render_memory(n_stars: int, shape, k: int) -> int:
    """Estimated peak bytes of :func:`render` for `n_stars` stars on a frame of `shape` with k x k stamps.

    Parameters
    ----------
    n_stars : int
        Stars in the table.
    shape : (int, int)
        Frame shape (H, W), pixels.
    k : int
        Stamp size, pixels (``psf.stamp_size()`` by default).

    Returns
    -------
    int
        Bytes: 48 per frame pixel + 56 per stamp pixel + 400 per star (an
        upper bound within a factor of about 2 of the measured peak).
    """
    h, w = shape
    return (array_bytes(h, w, itemsize=_BYTES_PER_PIXEL) + array_bytes(n_stars, k, k, itemsize=_BYTES_PER_STAMP_PIXEL)
            + array_bytes(n_stars, itemsize=_BYTES_PER_STAR))


def _check_render_memory(n_stars, shape, k):
    check_memory(
        f"rendering {n_stars} star(s) with {k}x{k} stamps on a frame of `shape`={tuple(shape)}",
        render_memory(n_stars, shape, k),
        hint="use a smaller frame, fewer stars or a smaller `stamp_size`",
    )


def check_render_memory(n_stars, shape, psf: PSF, stamp_size=None) -> None:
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
        _check_render_memory(n, (h, w), _stamp_size(psf, stamp_size, (h, w)))


def mean_signal(stars, psf: PSF, shape, *, stamp_size=None):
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
        frame, missing columns, an `rng` that is not an int, a Generator or
        None, or a request whose estimated memory (:func:`render_memory`)
        exceeds the limit of :mod:`startrack.limits`.
    """
    if not isinstance(detector, Detector):
        raise ParameterError(f"`detector` must be a Detector, got {type(detector).__name__}")
    if not isinstance(psf, PSF):
        raise ParameterError(f"`psf` must be a startrack.psf.PSF, got {type(psf).__name__}")
    stars = check_stars(stars)
    if not isinstance(noise, (bool, np.bool_, int, np.integer)):
        raise ParameterError(f"`noise` must be True or False, got {noise!r} ({type(noise).__name__})")
    gen = as_generator("rng", rng) if noise else None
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
        frame = detector.record(mean, gen)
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
