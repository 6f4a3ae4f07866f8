"""Background and noise of a frame: global (median of a subsample) or local (interpolated block medians).

Frame values stay in the frame's units (ADU). Coordinates are (x, y) =
(column, row), 0-based, integer values at pixel centres.

Functions
---------
:func:`global_background`
    Median and robust sigma of a strided subsample (a few hundred
    microseconds on a 2048 x 2048 frame).
:func:`local_background`
    Block medians on a subsample, median-filtered against bright stars and
    interpolated (bilinearly by default) to a full-frame map, with a noise
    map, for frames with gradients.
:func:`estimate_background`
    Either of the two by name.
:func:`threshold_level`
    The detection level, background + k x noise (a scalar or a map).
"""

from __future__ import annotations

__all__ = [
    "Background",
    "GLOBAL_SAMPLES",
    "CLIP_FRACTION",
    "global_background",
    "local_background",
    "estimate_background",
    "threshold_level",
]

import math
from dataclasses import dataclass

import cv2
import numpy as np

from startrack._validate import check_choice, check_nonnegative, check_odd_roi, check_positive
from startrack.acquire.checks import check_frame
from startrack.errors import ParameterError

#: A Gaussian's sigma from its interquartile range: IQR = 2 * 0.67449 sigma.
_IQR_TO_SIGMA = 1.0 / (2.0 * 0.6744897501960817)

#: number of pixels the global estimate samples (a strided subsample)
GLOBAL_SAMPLES = 65536


@dataclass(frozen=True)
class Background:
    """A background and noise estimate of a frame, in the frame's units (ADU).

    Attributes
    ----------
    level : float or ndarray of shape (H, W), float32
        Background level per pixel (a scalar for the global estimate, a map
        for the local one), ADU.
    noise : float
        Robust standard deviation of the background pixels, ADU (for the
        local estimate: from differences of adjacent pixels, so that a
        gradient does not inflate it).
    method : str
        ``"global"`` or ``"local"``.
    n_samples : int
        Number of pixels the estimate used.
    noise_map : ndarray of shape (H, W) or None
        Local noise per pixel (local method with ``noise_map=True``), ADU.
    grids : tuple or None
        Local method: (level grid, noise grid or None, block size, OpenCV
        interpolation flag), the block values the maps were interpolated
        from (used to build the threshold map in one interpolation).
    """

    level: object
    noise: float
    method: str
    n_samples: int
    noise_map: object = None
    grids: object = None

    def at(self, x, y):
        """Background level (ADU) at integer pixels ``(x, y)`` (arrays of equal shape)."""
        if np.ndim(self.level) == 0:
            return np.full(np.shape(x), float(self.level))
        return np.asarray(self.level)[y, x].astype(np.float64)


# -- robust statistics ----------------------------------------------------------------
#: integer samples spanning more than this many units take the float path (int64 offsets would overflow)
_MAX_INT_SPAN = 1 << 62


def _int_offsets(a):
    """``(a - a.min())`` as int64 without overflow for any integer dtype, and ``a.min()`` as a Python int.

    None when the values span more than 2^62 (then the float quantiles are used).
    """
    lo, hi = int(a.min()), int(a.max())
    if hi - lo > _MAX_INT_SPAN:
        return None, lo
    if a.dtype.kind == "u":  # unsigned arithmetic cannot go below 0: exact, then fits int64
        return (a - a.dtype.type(lo)).astype(np.int64), lo
    return a.astype(np.int64) - np.int64(lo), lo


#: float samples are treated as integer data only when every value is exactly representable (|v| <= 2^53)
_MAX_EXACT_FLOAT = float(1 << 53)


def _integer_valued(a) -> bool:
    """True for integer (and bool) samples, and for float samples that all hold whole numbers.

    A float frame of counts (e.g. a uint16 frame converted with ``astype(float)``)
    is quantised like the integer frame it came from, and gets the same
    quantisation-aware quantiles, hence the same background and noise.
    """
    if a.dtype.kind in "biu":
        return True
    if a.dtype.kind != "f" or a.size == 0:
        return False
    amax = float(np.max(np.abs(a)))
    return bool(amax <= _MAX_EXACT_FLOAT and np.array_equal(a, np.rint(a)))


def _quantum(d):
    """Spacing of integer offsets `d` >= 0 (e.g. 16 for 12-bit data shifted left by 4), >= 1."""
    if d.size == 0:
        return 1
    d = d[:4096]  # the spacing of a few thousand samples is that of the frame
    g = int(np.gcd.reduce(d - d.min())) if d.size else 0
    return max(g, 1)


#: Gaussian quantile of 0.9: (Q90 - Q50) = 1.28155 sigma
_Z90 = 1.2815515655446004

#: fraction of samples at the minimum value above which a frame counts as clipped
CLIP_FRACTION = 0.2


def _quantiles(a, probs, *, integer: bool):
    """Quantiles of the 1-D sample `a`; for integer data interpolated within the quantisation step.

    Integer samples of any dtype (int8 ... uint64, negative values included)
    are binned as int64 offsets from their minimum, so no subtraction wraps
    around in the sample's own dtype.
    """
    n = a.size
    ranks = np.asarray(probs, dtype=np.float64) * n
    kth = np.minimum(ranks.astype(np.int64), n - 1)
    d = None
    if integer:
        d, lo = _int_offsets(a)
    if d is None:
        return np.partition(a, np.unique(kth))[kth].astype(np.float64), 0
    q = _quantum(d)
    span = int(d.max()) // q + 1
    if span <= 1 << 20:
        # Histogram of the quantised values: O(n), no sort.
        counts = np.bincount((d // q).astype(np.intp), minlength=span)
        cdf = np.cumsum(counts)
        idx = np.minimum(np.searchsorted(cdf, ranks, side="right"), span - 1)
        below = np.where(idx > 0, cdf[idx - 1], 0)
        at = counts[idx]
        vals = lo + q * idx.astype(np.float64)
    else:
        vd = np.partition(d, np.unique(kth))[kth]
        vals = lo + vd.astype(np.float64)
        below = np.array([np.count_nonzero(d < v) for v in vd])
        at = np.array([np.count_nonzero(d == v) for v in vd])
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(at > 0, (ranks - below) / np.maximum(at, 1), 0.5)
    return vals - 0.5 * q + q * np.clip(frac, 0.0, 1.0), q


def _robust_stats(a, *, integer: bool):
    """Median and robust sigma of the 1-D sample `a`.

    sigma = (Q75 - Q25) / (2 x 0.6745), i.e. 1.4826 x MAD for a symmetric
    distribution. For integer data the quantiles are interpolated within the
    quantisation step (the "grouped median"), which removes the bias a plain
    order statistic has when sigma is only a few steps.

    A frame clipped at its low end (at least 20% of the samples at the
    minimum value, e.g. a dark 8-bit frame whose noise is cut at 0) has a
    meaningless lower quartile; then sigma = (Q90 - Q50) / 1.2816, from the
    upper side only.
    """
    vals, _ = _quantiles(a, (0.25, 0.5, 0.75, 0.9), integer=integer)
    q25, med, q75, q90 = vals
    if np.count_nonzero(a == a.min()) >= CLIP_FRACTION * a.size:
        return float(med), float((q90 - med) / _Z90)
    return float(med), float((q75 - q25) * _IQR_TO_SIGMA)


def _is_clipped(a) -> bool:
    return a.size > 0 and np.count_nonzero(a == a.min()) >= CLIP_FRACTION * a.size


def _subsample(frame, step, mask=None):
    off = step // 2
    sub = frame[off::step, off::step]
    keep = None
    if mask is not None:
        keep = ~np.asarray(mask)[off::step, off::step]
    if np.issubdtype(sub.dtype, np.floating):
        fin = np.isfinite(sub)
        keep = fin if keep is None else keep & fin
    return sub.ravel() if keep is None else sub[keep]


def global_background(frame, *, step=None, mask=None) -> Background:
    """Global background level and noise: median and robust sigma of a strided subsample.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        The frame, any real dtype. NaN and inf pixels are ignored.
    step : int, optional
        Sample every `step`-th pixel along both axes, starting at ``step // 2``.
        Default: the stride that samples about 65536 pixels.
    mask : ndarray of bool of shape (H, W), optional
        True where a pixel must be ignored.

    Returns
    -------
    Background
        ``level`` = median, ``noise`` = (Q75 - Q25) / 1.349 = 1.4826 MAD for
        a symmetric distribution (robust against the sparse bright pixels of
        stars); for a frame clipped at its low end (>= 20% of the samples at
        the minimum value) ``noise`` = (Q90 - Q50) / 1.2816 instead. For
        integer frames of any dtype (negative values included), and float
        frames whose sampled values are all whole numbers (counts stored as
        float), the quantiles are interpolated within the quantisation step
        (which may be larger than 1, e.g. 16 for 12-bit data shifted to 16
        bits), so a noise of a few ADU is not biased by rounding and a frame
        gives the same estimate whatever dtype holds its values. ``level`` is
        NaN when no pixel is usable.

    Examples
    --------
    >>> import numpy as np
    >>> f = np.random.default_rng(1).normal(100, 10, (512, 512)).round().astype(np.uint16)
    >>> b = global_background(f)
    >>> round(b.level), round(b.noise)
    (100, 10)
    """
    frame = check_frame(frame)
    h, w = frame.shape
    if step is None:
        step = max(1, int(math.sqrt(h * w / GLOBAL_SAMPLES)))
    step = int(check_positive("step", step))
    a = _subsample(frame, step, mask)
    if a.size == 0:
        return Background(float("nan"), float("nan"), "global", 0)
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    level, noise = _robust_stats(a, integer=_integer_valued(a))
    return Background(level, noise, "global", int(a.size))


def local_background(frame, *, block_size: int = 64, step=None, mask=None, filter_size: int = 3,
                     interpolation: str = "linear", noise_map: bool = True) -> Background:
    """Local background map: block medians, median-filtered, interpolated to every pixel.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        The frame, any real dtype. NaN and inf pixels are ignored.
    block_size : int
        Side of the square blocks, pixels (default 64). Choose it several
        times larger than the stars and smaller than the gradients' scale.
    step : int, optional
        Sample every `step`-th pixel inside each block (default
        ``max(1, block_size // 16)``, i.e. about 256 samples per block).
        `block_size` must be a multiple of `step`.
    mask : ndarray of bool of shape (H, W), optional
        True where a pixel must be ignored.
    filter_size : int
        Size of the median filter applied to the grid of block values (odd;
        1 = none), which removes blocks lifted by a bright star.
    interpolation : {"linear", "cubic"}
        How the block grid is interpolated to the full frame (``cv2.warpAffine``;
        block values sit at the block centres, and the grid is extended
        linearly by one block beyond the frame so that a gradient continues
        to the edges instead of flattening). Default "linear": exact on a
        linear gradient; OpenCV's bicubic kernel (a = -0.75) is smoother but
        not exact on a gradient (about 3% of the block-to-block step).
    noise_map : bool
        Also return the per-pixel map of the block noise estimates (default
        True: the detection threshold then follows a varying background
        shot noise). Not for frames clipped at their low end (see
        :func:`global_background`), which get the upper-side scalar noise.

    Returns
    -------
    Background
        ``level``: float32 map of shape (H, W), ADU. ``noise``: median of the
        block noise estimates (robust sigma, as in :func:`global_background`).
        Blocks without usable pixels take the median of the others. The noise
        is measured on differences of horizontally adjacent pixels (divided by
        sqrt 2), which a gradient does not inflate; the optional noise map is
        the block IQR estimate scaled to that level.
    """
    frame = check_frame(frame)
    check_choice("interpolation", interpolation, ("cubic", "linear"))
    block_size = int(check_positive("block_size", block_size))
    if step is None:
        step = max(1, block_size // 16)
    step = int(check_positive("step", step))
    if block_size % step:
        raise ParameterError(f"`block_size` ({block_size}) must be a multiple of `step`, got step={step}")
    filter_size = check_odd_roi("filter_size", filter_size)
    h, w = frame.shape
    nby, nbx = -(-h // block_size), -(-w // block_size)
    bs = block_size // step
    off = step // 2
    sub = frame[off::step, off::step].astype(np.float32)
    if mask is not None:
        sub[np.asarray(mask)[off::step, off::step]] = np.nan
    full = sub.shape == (nby * bs, nbx * bs)
    if full:
        pad = sub
    else:
        pad = np.full((nby * bs, nbx * bs), np.nan, dtype=np.float32)
        pad[: sub.shape[0], : sub.shape[1]] = sub
    finite = np.isfinite(pad)
    blocks = pad.reshape(nby, bs, nbx, bs).transpose(0, 2, 1, 3).reshape(nby, nbx, bs * bs)
    n_used = int(np.count_nonzero(finite))
    if n_used == 0:
        nanmap = np.full((h, w), np.nan, dtype=np.float32)
        return Background(nanmap, float("nan"), "local", 0)
    q25 = q75 = None
    if n_used == pad.size:
        # One partition of a contiguous copy gives the quartiles and the median.
        blocks = np.ascontiguousarray(blocks)
        m = blocks.shape[2]
        kth = [(m - 1) // 4, (m - 1) // 2, m // 2, (3 * (m - 1)) // 4]
        part = np.partition(blocks, sorted(set(kth)), axis=2)
        med = 0.5 * (part[:, :, (m - 1) // 2] + part[:, :, m // 2])
        q25, q75 = part[:, :, kth[0]], part[:, :, kth[3]]
        empty = np.zeros(med.shape, bool)
    else:
        blocks = np.where(np.isfinite(blocks), blocks, np.float32(np.nan))
        empty = ~np.isfinite(blocks).any(axis=2)
        blocks[empty] = 0.0  # keep nanmedian quiet; replaced below
        med = np.nanmedian(blocks, axis=2)
        med[empty] = np.median(med[~empty])
    med = _median_filter_grid(med, filter_size)
    inter = cv2.INTER_CUBIC if interpolation == "cubic" else cv2.INTER_LINEAR
    level = _upsample(med, block_size, h, w, inter)
    sample = _subsample(frame, max(1, int(math.sqrt(h * w / GLOBAL_SAMPLES))), mask)
    clipped = _is_clipped(sample)
    if clipped:
        # Differences and block IQRs of clipped pixels understate the noise: one
        # upper-side estimate for the whole frame, no map.
        noise = _robust_stats(sample, integer=_integer_valued(sample))[1]
    else:
        noise = _difference_noise(frame, mask)
    nmap = None
    if noise_map and not clipped:
        if q25 is None:
            # (empty blocks hold zeros here, never NaN-only slices; their value is replaced)
            q25, q75 = np.nanpercentile(blocks, [25, 75], axis=2)
        sig = (q75 - q25).astype(np.float64) * _IQR_TO_SIGMA
        good_sig = ~empty & np.isfinite(sig)
        sig[~good_sig] = np.median(sig[good_sig]) if good_sig.any() else noise
        sig = _median_filter_grid(sig, filter_size)
        med_sig = float(np.median(sig))
        if med_sig > 0 and np.isfinite(med_sig):
            sig = np.maximum(sig * (noise / med_sig), 0.0)  # the level of the (unbiased) difference estimate
        else:  # blocks without spread (a near-constant frame): the difference estimate everywhere
            sig = np.full_like(sig, noise)
        nmap = _upsample(sig, block_size, h, w, cv2.INTER_LINEAR)
    grids = (np.asarray(med, np.float64), None if nmap is None else sig, int(block_size), inter)
    return Background(level, noise, "local", n_used, nmap, grids)


def _extend_linear(grid, n: int = 1):
    """The grid with `n` rings of linearly extrapolated values (replicated along axes of length 1)."""
    g = np.asarray(grid, dtype=np.float64)
    for axis in (0, 1):
        m = g.shape[axis]
        steps = np.arange(1, n + 1, dtype=np.float64).reshape((-1, 1) if axis == 0 else (1, -1))
        first, last = np.take(g, [0], axis), np.take(g, [-1], axis)
        if m >= 2:
            lo = first - (np.take(g, [1], axis) - first) * steps[::-1] if axis == 0 else \
                first - (np.take(g, [1], axis) - first) * steps[:, ::-1]
            hi = last + (last - np.take(g, [-2], axis)) * steps
        else:
            lo = np.repeat(first, n, axis=axis)
            hi = np.repeat(last, n, axis=axis)
        g = np.concatenate([lo, g, hi], axis=axis)
    return g


def _median_filter_grid(grid, size):
    """Median filter of a block grid against star-lifted blocks, exact on linear gradients.

    The grid is first extended by linear extrapolation, so that the window at
    an edge sees the same symmetric neighbourhood as in the interior (a
    "nearest" or "reflect" border biases a 2-D gradient at the edges).
    """
    if size <= 1 or min(grid.shape) < size:
        return grid
    from scipy.ndimage import median_filter

    r = size // 2
    g = median_filter(_extend_linear(grid, r), size=size, mode="nearest")
    return g[r:-r, r:-r]


def _upsample(grid, block_size, h, w, inter):
    """Block grid (values at block centres) -> (h, w) float32 map; linear extrapolation beyond the outer centres.

    One ``cv2.warpAffine`` straight to the frame shape: pixel x samples the
    grid at (x + 1/2) / block_size - 1/2, plus one for the extrapolated ring.
    """
    # One ring of linearly extrapolated blocks, so that gradients continue to the frame edge.
    g = np.ascontiguousarray(_extend_linear(grid, 1), dtype=np.float32)
    s = 1.0 / block_size
    m = np.array([[s, 0.0, 0.5 * s - 0.5 + 1.0], [0.0, s, 0.5 * s - 0.5 + 1.0]])
    return cv2.warpAffine(g, m, (w, h), flags=inter | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)


def _difference_noise(frame, mask=None, samples: int = GLOBAL_SAMPLES):
    """Robust sigma of the pixel noise from horizontal neighbour differences, / sqrt(2).

    A smooth gradient cancels in the difference of adjacent pixels, so this
    measures the noise of a frame whose background varies. Integer
    differences keep the quantisation-aware quantiles of :func:`_robust_stats`.
    """
    h, w = frame.shape
    if w < 2 or h == 0:
        return float("nan")
    step = max(1, int(math.sqrt(h * (w - 1) / samples)))
    off = step // 2
    a = frame[off::step, off : w - 1 : step]
    b = frame[off::step, off + 1 :: step][:, : a.shape[1]]
    integer = np.issubdtype(frame.dtype, np.integer)
    if integer and frame.dtype.itemsize == 8 and int(frame.max()) - int(frame.min()) > _MAX_INT_SPAN:
        integer = False  # differences of 64-bit values this far apart would wrap around in int64
    d = a.astype(np.int64) - b.astype(np.int64) if integer else a.astype(np.float64) - b
    keep = None
    if mask is not None:
        m = np.asarray(mask)
        keep = ~(m[off::step, off : w - 1 : step] | m[off::step, off + 1 :: step][:, : a.shape[1]])
    if not integer:
        fin = np.isfinite(d)
        keep = fin if keep is None else keep & fin
    d = d.ravel() if keep is None else d[keep]
    if d.size == 0:
        return float("nan")
    return _robust_stats(d, integer=integer or _integer_valued(d))[1] / math.sqrt(2.0)


def estimate_background(frame, method: str = "global", *, mask=None, **options) -> Background:
    """Background and noise by `method` (``"global"`` or ``"local"``); see those functions."""
    check_choice("background", method, ("global", "local"))
    if method == "global":
        return global_background(frame, mask=mask, **options)
    return local_background(frame, mask=mask, **options)


def threshold_level(background: Background, threshold: float):
    """Detection level in frame units: background + `threshold` x noise (scalar, or a float32 map)."""
    check_nonnegative("threshold", threshold)
    if background.noise_map is None:
        return background.level + threshold * background.noise
    g = background.grids
    if g is not None and g[1] is not None and g[3] == cv2.INTER_LINEAR:
        # Linear interpolation commutes with level + k noise: one interpolation of the grids.
        h, w = np.shape(background.level)
        return _upsample(g[0] + threshold * g[1], g[2], h, w, cv2.INTER_LINEAR)
    return cv2.scaleAdd(np.asarray(background.noise_map, np.float32), float(threshold),
                        np.asarray(background.level, np.float32))
