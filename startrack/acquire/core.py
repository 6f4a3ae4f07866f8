"""Acquisition and tracking: background, noise, maximum search and ROI extraction.

This is stage 2 of the pipeline (``ARCHITECTURE.md``): from a detector frame to
the batch of ``(n, k, k)`` regions of interest (ROIs) that the centroid
estimators take, and stage 4's tracking variant (ROIs around predicted
positions, no search).

Coordinates are (x, y) = (column, row), 0-based, integer values at pixel
centres. Frame values stay in the frame's units (ADU) here; the pipeline
turns ROIs into electrons above background.

Functions
---------
:func:`global_background`
    Median and robust sigma of a strided subsample (a few hundred
    microseconds on a 2048 x 2048 frame).
:func:`local_background`
    Block medians on a subsample, median-filtered against bright stars and
    interpolated (bilinearly by default) to a full-frame map, with a noise
    map, for frames with gradients.
:func:`find_maxima`
    Local maxima above a threshold (``cv2.dilate`` semantics), one per
    plateau, edge margin.
:func:`extract_rois`
    The ``(n, k, k)`` batch around integer centre pixels, vectorised, with
    the mask of pixels outside the frame and the EDGE flag.
:func:`tracking_centres`
    The pixel that contains each predicted position.
:func:`roi_offsets`
    Chebyshev distance between the ROI centre pixel and the pixel holding the
    true centre (the "wrong ROI" of the paper's Fig. 6d).
"""

from __future__ import annotations

__all__ = [
    "Background",
    "Peaks",
    "global_background",
    "local_background",
    "estimate_background",
    "threshold_level",
    "find_maxima",
    "extract_rois",
    "tracking_centres",
    "roi_offsets",
    "hot_pixel_flags",
    "saturation_flags",
    "blend_flags",
    "default_saturation",
]

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_choice, check_nonnegative, check_odd_roi, check_positive
from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.flags import Flag

#: A Gaussian's sigma from its interquartile range: IQR = 2 * 0.67449 sigma.
_IQR_TO_SIGMA = 1.0 / (2.0 * 0.6744897501960817)

#: number of pixels the global estimate samples (a strided subsample)
GLOBAL_SAMPLES = 65536

#: dtypes that OpenCV's morphology and comparison work on directly
_NATIVE_SEARCH_DTYPES = (np.uint8, np.uint16, np.int16, np.float32)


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


@dataclass(frozen=True)
class Peaks:
    """Local maxima of a frame: integer pixel positions (x, y) and their values.

    Attributes
    ----------
    x, y : ndarray of int64, shape (n,)
        Column and row of each maximum pixel.
    value : ndarray of float64, shape (n,)
        Frame value at the maximum (frame units, from the frame as given).
    """

    x: np.ndarray
    y: np.ndarray
    value: np.ndarray

    def __len__(self):
        return len(self.x)


def _empty_peaks():
    e = np.zeros(0, dtype=np.int64)
    return Peaks(e, e.copy(), np.zeros(0))


def _check_frame(frame, name="frame"):
    arr = np.asarray(frame)
    if arr.ndim != 2:
        raise ShapeError(f"`{name}` must be a 2-D array (rows, columns), got {arr.ndim}-D shape {arr.shape}")
    return arr


def default_saturation(dtype):
    """Saturation level of a frame of `dtype`: its maximum for integers, None (no flag) for floats."""
    dtype = np.dtype(dtype)
    if np.issubdtype(dtype, np.integer):
        return float(np.iinfo(dtype).max)
    return None


# -- robust statistics ----------------------------------------------------------------
def _quantum(a):
    """Spacing of integer data (e.g. 16 for 12-bit data shifted left by 4), >= 1."""
    if a.size == 0:
        return 1
    a = a[:4096]  # the spacing of a few thousand samples is that of the frame
    d = (a - a.min()).astype(np.int64)
    g = int(np.gcd.reduce(d)) if d.size else 0
    return max(g, 1)


#: Gaussian quantile of 0.9: (Q90 - Q50) = 1.28155 sigma
_Z90 = 1.2815515655446004

#: fraction of samples at the minimum value above which a frame counts as clipped
CLIP_FRACTION = 0.2


def _quantiles(a, probs, *, integer: bool):
    """Quantiles of the 1-D sample `a`; for integer data interpolated within the quantisation step."""
    n = a.size
    ranks = np.asarray(probs, dtype=np.float64) * n
    kth = np.minimum(ranks.astype(np.int64), n - 1)
    if not integer:
        return np.partition(a, np.unique(kth))[kth].astype(np.float64), 0
    q = _quantum(a)
    lo = int(a.min())
    span = (int(a.max()) - lo) // q + 1
    if span <= 1 << 20:
        # Histogram of the quantised values: O(n), no sort.
        counts = np.bincount(((a - lo) // q).astype(np.intp), minlength=span)
        cdf = np.cumsum(counts)
        idx = np.minimum(np.searchsorted(cdf, ranks, side="right"), span - 1)
        below = np.where(idx > 0, cdf[idx - 1], 0)
        at = counts[idx]
        vals = lo + q * idx.astype(np.float64)
    else:
        vals = np.partition(a, np.unique(kth))[kth].astype(np.float64)
        below = np.array([np.count_nonzero(a < v) for v in vals])
        at = np.array([np.count_nonzero(a == v) for v in vals])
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
        the minimum value) ``noise`` = (Q90 - Q50) / 1.2816 instead. For integer frames the quantiles are interpolated within the
        quantisation step (which may be larger than 1, e.g. 16 for 12-bit data
        shifted to 16 bits), so a noise of a few ADU is not biased by
        rounding. ``level`` is NaN when no pixel is usable.

    Examples
    --------
    >>> import numpy as np
    >>> f = np.random.default_rng(1).normal(100, 10, (512, 512)).round().astype(np.uint16)
    >>> b = global_background(f)
    >>> round(b.level), round(b.noise)
    (100, 10)
    """
    frame = _check_frame(frame)
    h, w = frame.shape
    if step is None:
        step = max(1, int(math.sqrt(h * w / GLOBAL_SAMPLES)))
    step = int(check_positive("step", step))
    a = _subsample(frame, step, mask)
    if a.size == 0:
        return Background(float("nan"), float("nan"), "global", 0)
    integer = np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    level, noise = _robust_stats(a, integer=bool(integer))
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
    frame = _check_frame(frame)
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
        noise = _robust_stats(sample, integer=np.issubdtype(sample.dtype, np.integer))[1]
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
        sig = np.maximum(sig * (noise / np.median(sig)), 0.0)  # the level of the (unbiased) difference estimate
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
    d = a.astype(np.int64) - b if integer else a.astype(np.float64) - b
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
    return _robust_stats(d, integer=integer)[1] / math.sqrt(2.0)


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


# -- maximum search ---------------------------------------------------------------------
def _as_search_frame(frame):
    """The frame in a dtype OpenCV compares and dilates fast (a view when already so)."""
    if frame.dtype in _NATIVE_SEARCH_DTYPES:
        return frame
    return frame.astype(np.float32)


def _above_mask(frame, level):
    """uint8 mask (255 where frame > level), computed in the frame's dtype."""
    if np.ndim(level) == 0:
        level = float(level)
        if not np.isfinite(level):
            return None
        if np.issubdtype(frame.dtype, np.integer):
            info = np.iinfo(frame.dtype)
            thr = math.floor(level)  # integer v > level  <=>  v > floor(level)
            if thr >= info.max:
                return None
            thr = max(thr, info.min - 1)
            if thr < info.min:
                return np.full(frame.shape, 255, np.uint8)
            return cv2.compare(frame, float(thr), cv2.CMP_GT)
        return cv2.compare(frame, level, cv2.CMP_GT)
    level = np.asarray(level)
    if level.shape != frame.shape:
        raise ShapeError(f"`level` map must have the frame's shape {frame.shape}, got {level.shape}")
    # Compare in float32 (uint8/uint16/int16 values are exact in float32).
    f32 = frame if frame.dtype == np.float32 else frame.astype(np.float32)
    return cv2.compare(f32, np.ascontiguousarray(level, dtype=np.float32), cv2.CMP_GT)


def find_maxima(frame, level, *, radius: int = 2, edge_margin: int = 0, method: str = "auto",
                max_gather: int = 200_000) -> Peaks:
    """Local maxima of `frame` above `level`, one per plateau.

    A pixel is a maximum when its value exceeds `level` and no pixel within
    Chebyshev distance `radius` is larger: the test ``frame == dilate(frame,
    ones(2 radius + 1))`` on the pixels above the level. Maxima that tie
    within `radius` of each other (a plateau: a saturated core, equal integer
    values) are merged into one, the member nearest the group's mean
    position. Surviving maxima are therefore more than `radius` apart.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        Frame values (any real dtype; NaN/inf must already be replaced).
        uint8, uint16, int16 and float32 are searched in place; other dtypes
        through a float32 copy (values equal in float32 then count as a
        plateau).
    level : float or ndarray of shape (H, W)
        Detection level in frame units (e.g. :func:`threshold_level`).
    radius : int
        Half-size of the maximum filter, pixels (>= 1; default 2, a 5 x 5
        window, so that noise in the wings of bright stars does not make
        secondary maxima).
    edge_margin : int
        Drop maxima closer than this to the frame border, pixels (default 0).
    method : {"auto", "gather", "dilate"}
        "dilate" runs ``cv2.dilate`` over the whole frame; "gather" compares
        only the candidate pixels above the level with their neighbours
        (faster when they are few); "auto" gathers when there are at most
        `max_gather` candidates. Both give the same maxima.

    Returns
    -------
    Peaks
        Integer positions and values, in no particular order; empty when
        nothing is above the level.
    """
    frame = _check_frame(frame)
    check_choice("method", method, ("auto", "gather", "dilate"))
    radius = int(check_positive("radius", radius))
    edge_margin = int(check_nonnegative("edge_margin", edge_margin))
    if frame.size == 0:
        return _empty_peaks()
    sf = _as_search_frame(frame)
    above = _above_mask(sf, level)
    if above is None:
        return _empty_peaks()
    pts = cv2.findNonZero(above)
    if pts is None:
        return _empty_peaks()
    pts = pts.reshape(-1, 2)
    cx = pts[:, 0].astype(np.int64)
    cy = pts[:, 1].astype(np.int64)
    vals = sf[cy, cx]
    h, w = sf.shape
    if method == "dilate" or (method == "auto" and len(cx) > max_gather):
        kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
        dil = cv2.dilate(sf, kernel, borderType=cv2.BORDER_REPLICATE)
        is_max = vals >= dil[cy, cx]
    else:
        # Neighbourhood maxima of the candidates only; out-of-frame neighbours are
        # clipped onto in-window frame pixels, which leaves the maximum unchanged.
        offs = np.arange(-radius, radius + 1)
        rows = np.clip(cy[:, None] + offs, 0, h - 1)
        cols = np.clip(cx[:, None] + offs, 0, w - 1)
        nb = sf[rows[:, :, None], cols[:, None, :]].reshape(len(cx), -1)
        is_max = vals >= nb.max(axis=1)
    cx, cy, vals = cx[is_max], cy[is_max], vals[is_max]
    if len(cx) > 1:
        cx, cy, vals = _merge_plateaus(cx, cy, vals, radius)
    if edge_margin:
        keep = (cx >= edge_margin) & (cy >= edge_margin) & (cx < w - edge_margin) & (cy < h - edge_margin)
        cx, cy = cx[keep], cy[keep]
    return Peaks(cx, cy, frame[cy, cx].astype(np.float64))


def _merge_plateaus(cx, cy, vals, radius):
    """Merge maxima within `radius` of each other (they are equal-valued) into one each.

    Groups are the connected components of the "within `radius`" graph, found
    by min-label propagation over the pairs (vectorised; a few rounds, as
    plateau groups are small); each group keeps the member nearest its mean
    position.
    """
    xy = np.stack([cx, cy], axis=1)
    pairs = cKDTree(xy).query_pairs(radius, p=np.inf, output_type="ndarray")
    if len(pairs) == 0:
        return cx, cy, vals
    n = len(cx)
    lab = np.arange(n)
    i, j = pairs[:, 0], pairs[:, 1]
    while True:
        m = np.minimum(lab[i], lab[j])
        new = lab.copy()
        np.minimum.at(new, i, m)
        np.minimum.at(new, j, m)
        new = new[new]  # pointer jumping
        if np.array_equal(new, lab):
            break
        lab = new
    _, lab = np.unique(lab, return_inverse=True)
    ncomp = lab.max() + 1
    cnt = np.bincount(lab, minlength=ncomp)
    mx = np.bincount(lab, weights=cx, minlength=ncomp) / cnt
    my = np.bincount(lab, weights=cy, minlength=ncomp) / cnt
    d2 = (cx - mx[lab]) ** 2 + (cy - my[lab]) ** 2
    order = np.lexsort((np.arange(n), d2, lab))  # by group, then distance to the group mean
    first = np.ones(n, bool)
    first[1:] = lab[order][1:] != lab[order][:-1]
    keep = np.sort(order[first])
    return cx[keep], cy[keep], vals[keep]


# -- ROIs ----------------------------------------------------------------------------------
def extract_rois(frame, x, y, size: int):
    """The ``(n, k, k)`` batch of ROIs centred on integer pixels, vectorised.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        The frame (any dtype; the ROIs keep it).
    x, y : array_like of int, shape (n,)
        Centre pixel of each ROI: column and row.
    size : int
        ROI side k, odd >= 1.

    Returns
    -------
    rois : ndarray of shape (n, k, k)
        ``rois[m, j, i] = frame[y[m] - k//2 + j, x[m] - k//2 + i]``; pixels
        outside the frame hold the nearest edge pixel's value and are marked
        in `outside`.
    outside : ndarray of bool of shape (n, k, k)
        True where the ROI pixel lies outside the frame (to be masked).
    origin : ndarray of int64 of shape (n, 2)
        (x, y) of each ROI's top-left pixel.
    flags : ndarray of int64 of shape (n,)
        EDGE where the ROI is cut by the frame edge.

    Notes
    -----
    One fancy-indexing gather with broadcast row and column indices (no
    Python loop over stars and no padded copy of the frame).
    """
    frame = _check_frame(frame)
    size = check_odd_roi("roi", size)
    x = np.asarray(x, dtype=np.int64).ravel()
    y = np.asarray(y, dtype=np.int64).ravel()
    if x.shape != y.shape:
        raise ShapeError(f"`x` and `y` must have equal length, got {x.shape} and {y.shape}")
    h, w = frame.shape
    half = size // 2
    offs = np.arange(-half, half + 1)
    rows = y[:, None] + offs
    cols = x[:, None] + offs
    rin = (rows >= 0) & (rows < h)
    cin = (cols >= 0) & (cols < w)
    n = len(x)
    if n and (h == 0 or w == 0):
        raise FrameError(f"`frame` is empty (shape {frame.shape}); cannot cut ROIs")
    rois = frame[np.clip(rows, 0, max(h - 1, 0))[:, :, None], np.clip(cols, 0, max(w - 1, 0))[:, None, :]]
    outside = ~(rin[:, :, None] & cin[:, None, :])
    flags = np.where(outside.reshape(n, size * size).any(axis=1), int(Flag.EDGE), 0).astype(np.int64)
    origin = np.stack([x - half, y - half], axis=1)
    return rois, outside, origin, flags


def tracking_centres(predicted):
    """The pixel that contains each predicted position: ``floor(p + 1/2)`` per axis.

    Parameters
    ----------
    predicted : array_like of shape (n, 2)
        Predicted (x, y) positions, pixels.

    Returns
    -------
    x, y : ndarray of int64, shape (n,)
        Centre pixels for :func:`extract_rois`.
    """
    p = np.asarray(predicted, dtype=float)
    if p.ndim == 1 and p.size == 0:
        p = p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"`predicted` must have shape (n, 2) of (x, y) positions, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError("`predicted` must be finite (no NaN or inf)")
    c = np.floor(p + 0.5).astype(np.int64)
    return c[:, 0], c[:, 1]


def roi_offsets(x_centre, y_centre, x_true, y_true):
    """ROI offset: Chebyshev distance between the ROI centre pixel and the pixel holding the true centre.

    0 when the maximum search picked the right pixel; 1, 2, ... for the
    "wrong ROI" of the paper's Fig. 6d (pixels; int64 array).
    """
    tx = np.floor(np.asarray(x_true, dtype=float) + 0.5)
    ty = np.floor(np.asarray(y_true, dtype=float) + 0.5)
    d = np.maximum(np.abs(np.asarray(x_centre) - tx), np.abs(np.asarray(y_centre) - ty))
    return d.astype(np.int64)


# -- flags ------------------------------------------------------------------------------------
def saturation_flags(rois, saturation, outside=None):
    """SATURATED where any in-frame ROI pixel is at or above `saturation` (frame units; None: never)."""
    rois = np.asarray(rois)
    n = rois.shape[0]
    if saturation is None or n == 0:
        return np.zeros(n, dtype=np.int64)
    sat = rois >= saturation
    if outside is not None:
        sat &= ~outside
    return np.where(sat.reshape(n, -1).any(axis=1), int(Flag.SATURATED), 0).astype(np.int64)


def hot_pixel_flags(rois_e, fraction: float = 0.05):
    """HOT_PIXEL where the ROI centre is a lone spike.

    A maximum is called a hot pixel when every one of its 8 neighbours (above
    background) is below `fraction` times the centre value. A pixel-integrated
    Gaussian puts at least 13% of its centre pixel into its brightest
    neighbour for sigma_psf >= 0.4 px (23% at 0.5 px), so the default 0.05
    only flags PSFs narrower than about 0.33 px, or spikes. At SNR below
    about 10 noise can trip the test on a real star; the flag never removes
    a star.

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k)
        ROIs above background (masked pixels as NaN or 0), k >= 3.
    fraction : float
        See above.
    """
    r = np.asarray(rois_e, dtype=float)
    n, k = r.shape[0], r.shape[-1]
    if n == 0 or k < 3:
        return np.zeros(n, dtype=np.int64)
    c = k // 2
    centre = r[:, c, c]
    nb = r[:, c - 1 : c + 2, c - 1 : c + 2].reshape(n, 9).copy()
    nb[:, 4] = -np.inf
    nb = np.where(np.isnan(nb), -np.inf, nb)
    with np.errstate(invalid="ignore"):
        hot = (centre > 0) & (nb.max(axis=1) < fraction * centre)
    return np.where(hot, int(Flag.HOT_PIXEL), 0).astype(np.int64)


def blend_flags(x, y, size: int):
    """BLENDED for centres with another centre inside their ``size x size`` ROI (Chebyshev <= k // 2)."""
    x = np.asarray(x)
    y = np.asarray(y)
    out = np.zeros(len(x), dtype=np.int64)
    if len(x) < 2 or size < 3:
        return out
    pairs = cKDTree(np.stack([x, y], axis=1)).query_pairs(size // 2, p=np.inf, output_type="ndarray")
    if len(pairs):
        out[np.unique(pairs.ravel())] = int(Flag.BLENDED)
    return out
