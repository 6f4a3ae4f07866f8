"""Calibration frames: master dark and flat from stacks, defect maps, and the correction of a frame.

A raw frame F (ADU) is corrected as

    C = (F - D) / R

with D the master dark (bias, offset and dark signal at the frame's
exposure and temperature, ADU) and R the master flat (the relative response
of each pixel: photo-response non-uniformity and vignetting, median 1).

Functions
---------
:func:`combine_stack`
    Robust per-pixel combination of a stack of frames: sigma-clipped mean
    (default), median or mean. Cosmic-ray hits in single frames of the
    stack are clipped.
:func:`master_dark`
    A :class:`MasterDark` from a stack of darks: the level map and the
    defect map of hot and telegraphic (random telegraph signal) pixels.
:func:`master_flat`
    A :class:`MasterFlat` from a stack of illuminated frames: the response
    map normalised to median 1, and the defect map of dead and low- or
    high-response pixels (their response is set to 1 and they are masked).
:func:`hot_pixel_map`
    Hot pixels of a single master dark, when its stack is not at hand.
:func:`check_calibration_frame`
    The checks a dark or flat passes before it is applied.
:func:`calibrate_frame`
    ``(F - D) / R`` with those checks.
:func:`flat_noise_scale`
    The noise of each pixel of a flat-fielded frame, relative.

Masters are written and read by :mod:`startrack.acquire.master_files`.

Units: frames and darks in ADU; flats dimensionless (median 1).
Coordinates are (x, y) = (column, row), 0-based.
"""

from __future__ import annotations

__all__ = [
    "COMBINE_METHODS",
    "MIN_STACK",
    "MasterDark",
    "MasterFlat",
    "combine_stack",
    "master_dark",
    "master_flat",
    "hot_pixel_map",
    "check_calibration_frame",
    "calibrate_frame",
    "calibration_inputs",
    "flat_noise_scale",
]

from dataclasses import dataclass, field

import numpy as np

from startrack.errors import CalibrationError, ParameterError, ShapeError
from startrack.limits import array_bytes, check_memory

#: ways of combining a stack per pixel
COMBINE_METHODS = ("clipped_mean", "median", "mean")
#: fewest frames in a stack: a robust combination needs three values per pixel to reject one
MIN_STACK = {"clipped_mean": 3, "median": 3, "mean": 2}
#: sigma of a normal distribution from its median absolute deviation
_MAD_TO_SIGMA = 1.4826
#: rows combined at once (bounds the working memory to n_frames x _BLOCK_ROWS x W floats)
_BLOCK_ROWS = 128


@dataclass(frozen=True)
class MasterDark:
    """A master dark and the defects found in its stack.

    Attributes
    ----------
    level : ndarray (H, W) float32
        Bias + dark signal per pixel, ADU (subtract it from frames of the
        same exposure, gain and temperature).
    defects : ndarray (H, W) bool
        Hot pixels (a temporal noise in the stack well above the typical
        one: their dark shot noise survives the subtraction) and telegraphic
        pixels (the second-highest value of the stack above the pixel's
        median by more than `hot_sigma` x the temporal noise: raised in at
        least two frames, which a single cosmic-ray hit is not).
    n_frames : int
        Frames in the stack.
    info : dict
        ``method``, ``clip_sigma``, ``rejected_fraction`` (share of samples
        clipped), ``temporal_noise_adu`` (typical per-frame noise),
        ``spread_adu`` (robust spatial sigma of the master), ``n_hot``,
        ``n_telegraphic``.
    """

    level: np.ndarray
    defects: np.ndarray
    n_frames: int
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class MasterFlat:
    """A master flat (relative pixel response) and its defects.

    Attributes
    ----------
    response : ndarray (H, W) float32
        Relative response, median 1 over the good pixels, > 0 and finite
        everywhere (defect pixels hold 1).
    defects : ndarray (H, W) bool
        Dead and low-response pixels (response below `low`) and
        over-responding ones (above `high`), and pixels that were non-finite.
    n_frames : int
    info : dict
        ``method``, ``clip_sigma``, ``rejected_fraction``, ``low``, ``high``,
        ``n_defects``, ``frame_medians_adu`` (illumination of each frame
        above the dark).
    """

    response: np.ndarray
    defects: np.ndarray
    n_frames: int
    info: dict = field(default_factory=dict)


# -- checks ---------------------------------------------------------------------------------------
def _fraction(name: str, value, *, open_low: bool = True) -> float:
    """`value` as a float in (0, 1) (or [0, 1) with ``open_low=False``); ParameterError otherwise."""
    try:
        v = float(value)
        ok = not isinstance(value, (bool, str)) and (0.0 < v < 1.0 if open_low else 0.0 <= v < 1.0)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`{name}` must be a fraction in {'(0' if open_low else '[0'}, 1), got {value!r}")
    return v


def _sigma(name: str, value) -> float:
    try:
        v = float(value)
        ok = not isinstance(value, (bool, str)) and np.isfinite(v) and v > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`{name}` must be a finite number > 0 (sigmas), got {value!r}")
    return v


def _as_stack(frames, name: str, method: str):
    """The stack as a list of 2-D real arrays of one shape and dtype; errors name the offending frame."""
    if isinstance(frames, np.ndarray):
        if frames.ndim == 2:
            raise ShapeError(f"`{name}` is a single 2-D frame of shape {frames.shape}; a stack needs "
                             f"{MIN_STACK[method]} or more frames (an (n, H, W) array or a list of frames)")
        if frames.ndim != 3:
            raise ShapeError(f"`{name}` must be an (n, H, W) array or a list of 2-D frames, got shape {frames.shape}")
        stack = list(frames)
    else:
        try:
            stack = [np.asarray(f) for f in frames]
        except TypeError:
            raise ParameterError(f"`{name}` must be a list of 2-D frames or an (n, H, W) array, "
                                 f"got {type(frames).__name__}") from None
    need = MIN_STACK[method]
    if len(stack) < need:
        raise ParameterError(
            f"`{name}` holds {len(stack)} frame(s); method={method!r} needs at least {need} to reject outliers "
            f"(cosmic-ray hits, noise) pixel by pixel")
    first = stack[0]
    for i, f in enumerate(stack):
        if f.ndim != 2:
            raise ShapeError(f"`{name}[{i}]` must be a 2-D frame, got shape {f.shape}")
        if f.dtype.kind not in "iuf":
            raise ParameterError(f"`{name}[{i}]` must hold real numbers (integer or float), got dtype {f.dtype}")
        if f.shape != first.shape:
            raise ShapeError(f"`{name}[{i}]` has shape {f.shape}, `{name}[0]` has {first.shape}: "
                             "every frame of a stack must have the same shape")
        if f.dtype != first.dtype:
            raise ParameterError(f"`{name}[{i}]` has dtype {f.dtype}, `{name}[0]` has {first.dtype}: "
                                 "a stack mixes frames of different formats (bit depth)")
        if f.size == 0:
            raise ShapeError(f"`{name}[{i}]` has no pixels (shape {f.shape})")
    if first.dtype.kind == "f":
        for i, f in enumerate(stack):
            if not np.isfinite(f).all():
                raise CalibrationError(f"`{name}[{i}]` holds NaN or inf pixels; a calibration frame must be finite")
    check_memory(f"combining `{name}` of {len(stack)} frames of shape {first.shape}",
                 array_bytes(len(stack), _BLOCK_ROWS, first.shape[1], itemsize=4) * 4
                 + array_bytes(*first.shape, itemsize=4) * 3,
                 hint="combine fewer or smaller frames")
    return stack


def _combine_block(block, method, clip_sigma, noise_floor):
    """Per-pixel combination of an (n, h, w) float32 block.

    Returns (combined, median, standard deviation of the kept values (ddof 1), second-largest, n_rejected).
    """
    med = np.median(block, axis=0)
    sig = _MAD_TO_SIGMA * np.median(np.abs(block - med), axis=0)
    n = block.shape[0]
    second = np.partition(block, n - 2, axis=0)[n - 2] if n >= 2 else med
    if method == "median":
        return med, med, block.std(axis=0, ddof=1), second, 0
    if method == "mean":
        return block.mean(axis=0), med, block.std(axis=0, ddof=1), second, 0
    # hits (cosmic rays, telegraph jumps) only ever add charge: the clipping is one-sided, from above
    keep = block - med <= clip_sigma * np.maximum(sig, noise_floor)
    for _ in range(3):
        # re-centre on the mean of the kept values and re-scale on their standard deviation (the median and MAD
        # of a few values are themselves noisy: a noisy pixel must not lose its own tails), clip again
        cnt = keep.sum(axis=0)
        out = np.where(keep, block, 0).sum(axis=0) / np.maximum(cnt, 1)
        out = np.where(cnt > 0, out, med)
        std = np.sqrt(np.where(keep, (block - out) ** 2, 0).sum(axis=0) / np.maximum(cnt - 1, 1))
        keep = block - out <= clip_sigma * np.maximum(std, noise_floor)
    cnt = keep.sum(axis=0)
    out = np.where(cnt > 0, np.where(keep, block, 0).sum(axis=0) / np.maximum(cnt, 1), med)
    std = np.sqrt(np.where(keep, (block - out) ** 2, 0).sum(axis=0) / np.maximum(cnt - 1, 1))
    return out.astype(np.float32), med, std, second, int(keep.size - cnt.sum())


def _combine(stack, method, clip_sigma, scales=None, offset=None):
    """Combine `stack` (list of 2-D arrays) block by block: (combined, median, sigma, second-largest, info)."""
    h, w = stack[0].shape
    # the typical temporal noise, from a strided sample, keeps the clipping sane where a pixel's own MAD is 0:
    # the root of the mean per-pixel variance (unbiased), the top 1 % (hot pixels, hits) left out
    sample = np.stack([_prepared(f[::7, ::7], None if offset is None else offset[::7, ::7],
                                 None if scales is None else scales[i]) for i, f in enumerate(stack)])
    var = np.sort(sample.reshape(len(stack), -1).var(axis=0, ddof=1))
    floor = float(np.sqrt(var[: max(1, int(0.99 * var.size))].mean()))
    outs = [np.empty((h, w), np.float32) for _ in range(4)]
    rejected = 0
    for r0 in range(0, h, _BLOCK_ROWS):
        r1 = min(h, r0 + _BLOCK_ROWS)
        block = np.stack([_prepared(f[r0:r1], None if offset is None else offset[r0:r1],
                                    None if scales is None else scales[i]) for i, f in enumerate(stack)])
        *maps, nrej = _combine_block(block, method, clip_sigma, floor)
        for o, m in zip(outs, maps):
            o[r0:r1] = m
        rejected += nrej
    info = {"method": method, "clip_sigma": float(clip_sigma) if method == "clipped_mean" else None,
            "rejected_fraction": rejected / (len(stack) * h * w), "temporal_noise_adu": floor}
    return (*outs, info)


def _prepared(a, offset, scale):
    a = a.astype(np.float32)
    if offset is not None:
        a = a - offset
    if scale is not None:
        a = a / np.float32(scale)
    return a


def combine_stack(frames, method: str = "clipped_mean", *, clip_sigma: float = 4.0):
    """Combine a stack of frames pixel by pixel, robustly.

    Parameters
    ----------
    frames : sequence of ndarray (H, W), or ndarray (n, H, W)
        Frames of one shape and dtype (ADU).
    method : {"clipped_mean", "median", "mean"}
        ``clipped_mean`` (default): the mean of the values at most
        `clip_sigma` sigmas (the pixel's 1.4826 x MAD across the stack,
        floored at the frame's typical temporal noise) above the pixel's
        median, then three times again at most `clip_sigma` standard
        deviations of the kept values above their mean (one-sided: hits only
        add charge); it rejects cosmic-ray hits and keeps
        nearly the mean's noise (the median's variance is about pi/2 times
        larger). ``median`` and ``mean`` as named.
    clip_sigma : float
        Clipping limit, sigmas (> 0; default 4: a hit deposits hundreds of
        sigmas, a Gaussian sample passes with probability 0.99994).

    Returns
    -------
    combined : ndarray (H, W) float32
    info : dict
        ``method``, ``clip_sigma``, ``rejected_fraction``, ``temporal_noise_adu``, ``n_frames``.

    Raises
    ------
    ParameterError
        Fewer than :data:`MIN_STACK` frames (a single frame included), a
        non-real dtype, mixed dtypes, an unknown method, a bad `clip_sigma`.
    ShapeError
        Frames that are not 2-D or of different shapes.
    CalibrationError
        NaN or inf pixels.
    """
    method = _method(method)
    clip_sigma = _sigma("clip_sigma", clip_sigma)
    stack = _as_stack(frames, "frames", method)
    out, _, _, _, info = _combine(stack, method, clip_sigma)
    info["n_frames"] = len(stack)
    return out, info


def _method(method):
    if not isinstance(method, str) or method not in COMBINE_METHODS:
        raise ParameterError(f"`method` must be one of {list(COMBINE_METHODS)}, got {method!r}")
    return method


def _robust_spread(a, mask=None):
    """Median and robust sigma (1.4826 MAD) of a map, from a strided subsample of its good pixels."""
    step = max(1, int(np.sqrt(a.size / 262144)))
    s = a[::step, ::step]
    if mask is not None:
        s = s[~mask[::step, ::step]]
    s = s[np.isfinite(s)]
    med = float(np.median(s))
    return med, float(_MAD_TO_SIGMA * np.median(np.abs(s - med)))


def master_dark(frames, *, method: str = "clipped_mean", clip_sigma: float = 4.0, hot_sigma: float = 5.0,
                noise_factor: float = 2.0, gain_e_per_adu=None) -> MasterDark:
    """A master dark and its hot and telegraphic pixels from a stack of dark frames.

    Subtracting the master removes every stable dark signal (offset, bias
    structure, dark-signal non-uniformity, the mean of hot pixels), but not
    its shot noise: the pixels to mask are those whose noise stays high.

    Parameters
    ----------
    frames : sequence of ndarray (H, W), or ndarray (n, H, W)
        Dark frames (shutter closed, or a star-free sky is not a dark), of
        the exposure, gain and temperature of the frames they will correct,
        ADU.
    method, clip_sigma :
        See :func:`combine_stack`.
    hot_sigma : float
        A pixel is telegraphic when its second-highest value exceeds its
        median by more than `hot_sigma` x the typical temporal noise (raised
        in two frames or more, which one cosmic-ray hit is not; default 5).
    noise_factor : float
        A pixel is hot (noisy) when its temporal standard deviation in the
        stack (after clipping) exceeds `noise_factor` x the typical one
        (default 2: its dark shot noise at least sqrt(3) x the read noise),
        or the limit a Gaussian pixel passes with probability 1e-6 for the
        stack's size, whichever is larger (2.1 for 12 frames, 3.7 for 3).
        A pixel is hot also when its level says so: a dark signal above the
        median by more than ``(f^2 - 1) x noise^2 x gain`` ADU has a shot
        noise of more than f x the typical noise (f the factor above), which
        a few frames may fail to show. A hot pixel fainter than that adds
        less noise after subtraction than the read noise and is left in.
    gain_e_per_adu : float, optional
        Electrons per ADU for the level test (default None: no level test).
        It is not estimated from the stack: the noisiest bright pixels of a
        stack are mostly telegraphic, whose variance is not shot noise.

    Returns
    -------
    MasterDark

    Raises
    ------
    See :func:`combine_stack`; ParameterError for a bad `hot_sigma`.
    """
    method = _method(method)
    clip_sigma = _sigma("clip_sigma", clip_sigma)
    hot_sigma = _sigma("hot_sigma", hot_sigma)
    noise_factor = _sigma("noise_factor", noise_factor)
    stack = _as_stack(frames, "frames", method)
    level, med, std, second, info = _combine(stack, method, clip_sigma)
    from scipy.stats import chi2

    n = len(stack)
    factor = max(noise_factor, float(np.sqrt(chi2.isf(1e-6, n - 1) / (n - 1))))
    centre, spread = _robust_spread(level)
    noise = max(info["temporal_noise_adu"], 1e-12)
    noisy = std > factor * noise
    gain = None if gain_e_per_adu is None else _sigma("gain_e_per_adu", gain_e_per_adu)
    hot = noisy
    if gain is not None:
        hot = hot | (level - centre > (factor**2 - 1) * noise**2 * gain)
    telegraph = (second - med > hot_sigma * noise) & ~hot
    info.update({"spread_adu": spread, "median_adu": centre, "hot_sigma": hot_sigma, "noise_factor": factor,
                 "gain_e_per_adu": gain, "n_hot": int(hot.sum()), "n_telegraphic": int(telegraph.sum())})
    return MasterDark(level, hot | telegraph, len(stack), info)


def master_flat(frames, *, dark=None, method: str = "clipped_mean", clip_sigma: float = 4.0, low: float = 0.5,
                high: float = 1.5) -> MasterFlat:
    """A master flat (relative response, median 1) and its dead and deviant pixels from illuminated frames.

    Each frame has the dark subtracted and is divided by its own median
    (so frames of different illumination combine), then the stack is
    combined (:func:`combine_stack`) and normalised to median 1 over its good
    pixels.

    Parameters
    ----------
    frames : sequence of ndarray (H, W), or ndarray (n, H, W)
        Flat-field frames (uniform illumination, well above the noise and
        below saturation), ADU.
    dark : MasterDark or ndarray (H, W), optional
        Master dark for the flat frames' exposure (bias and dark), ADU.
        Without it, the flats should be bright enough that the bias is
        negligible.
    method, clip_sigma :
        See :func:`combine_stack`.
    low, high : float
        Pixels with a response below `low` (a fraction in (0, 1), default
        0.5: dead and low-response pixels and columns) or above `high`
        (> 1, default 1.5) are defects: their response is set to 1 and they
        are to be masked.

    Returns
    -------
    MasterFlat

    Raises
    ------
    ParameterError
        As :func:`combine_stack`; `low` not in (0, 1); `high` not > 1.
    CalibrationError
        A frame whose median is not above the dark (no illumination).
    ShapeError
        A dark of another shape.
    """
    method = _method(method)
    clip_sigma = _sigma("clip_sigma", clip_sigma)
    low = _fraction("low", low)
    try:
        high_ok = not isinstance(high, (bool, str)) and np.isfinite(float(high)) and float(high) > 1.0
    except (TypeError, ValueError):
        high_ok = False
    if not high_ok:
        raise ParameterError(f"`high` must be a finite number > 1 (relative response), got {high!r}")
    high = float(high)
    stack = _as_stack(frames, "frames", method)
    offset = None
    if dark is not None:
        offset = check_calibration_frame("dark", dark.level if isinstance(dark, MasterDark) else dark,
                                         stack[0].shape, stack[0].dtype, kind="dark").astype(np.float32)
    medians = []
    for i, f in enumerate(stack):
        s = _prepared(f[::4, ::4], None if offset is None else offset[::4, ::4], None)
        m = float(np.median(s))
        if not m > 0:
            raise CalibrationError(f"flat frame `frames[{i}]` has median {m:.4g} ADU above the dark: a flat needs "
                                   "illumination well above the noise")
        medians.append(m)
    resp, _, _, _, info = _combine(stack, method, clip_sigma, scales=medians, offset=offset)
    bad = ~np.isfinite(resp)
    centre, _ = _robust_spread(resp, bad)
    with np.errstate(invalid="ignore"):  # the median again without the dead and deviant pixels
        deviant = bad | (resp < low * centre) | (resp > high * centre)
    centre, _ = _robust_spread(resp, deviant)
    resp = resp / np.float32(centre)
    with np.errstate(invalid="ignore"):
        bad |= (resp < low) | (resp > high)
    resp[bad] = 1.0
    info.update({"low": low, "high": high, "n_defects": int(bad.sum()), "frame_medians_adu": medians})
    return MasterFlat(resp.astype(np.float32), bad, len(stack), info)


def hot_pixel_map(dark, *, hot_sigma: float = 5.0) -> np.ndarray:
    """Hot pixels of one master dark: level above its median by more than `hot_sigma` robust sigmas.

    Use :func:`master_dark`'s ``defects`` when the stack is at hand (it also
    finds telegraphic pixels); this is for a master read back from a file.

    Parameters
    ----------
    dark : ndarray (H, W) or MasterDark
        Master dark, ADU (finite).
    hot_sigma : float
        Threshold in robust sigmas of the map (1.4826 MAD; default 5).

    Returns
    -------
    ndarray (H, W) bool
    """
    hot_sigma = _sigma("hot_sigma", hot_sigma)
    level = dark.level if isinstance(dark, MasterDark) else np.asarray(dark)
    if level.ndim != 2 or level.dtype.kind not in "iuf":
        raise ParameterError(f"`dark` must be a 2-D real map, got shape {level.shape} dtype {level.dtype}")
    level = level.astype(np.float32)
    if not np.isfinite(level).all():
        raise CalibrationError("`dark` holds NaN or inf pixels; a master dark must be finite")
    centre, spread = _robust_spread(level)
    if spread == 0:  # a quantised master with most pixels equal: the spacing of its values is the noise floor
        vals = np.unique(level[::7, ::7])
        spread = float(np.min(np.diff(vals))) if vals.size > 1 else 1.0
    return level - centre > hot_sigma * spread


def check_calibration_frame(name: str, value, shape, dtype=None, *, kind: str, content: bool = True) -> np.ndarray:
    """A dark or flat checked against the frame it corrects; the array (not copied).

    Parameters
    ----------
    name : str
        The parameter named in messages (``dark``, ``flat``).
    value : ndarray
        The dark (ADU) or flat (relative response).
    shape : tuple
        The frame's (H, W).
    dtype : numpy dtype, optional
        The frame's dtype: an integer dark must have it (a raw dark of
        another bit depth does not belong to the frame); floats go with any.
    kind : {"dark", "flat"}
    content : bool
        Also check the values (finite; a flat > 0). False checks only shape
        and dtype, for a map whose values were checked once already.

    Raises
    ------
    ShapeError
        Another shape.
    ParameterError
        Not real numbers; an integer dark of another dtype than the frame; an
        integer flat (a flat is a response around 1, float).
    CalibrationError
        NaN or inf pixels; a flat with a value <= 0 (dead pixels belong in a
        defect map, their response replaced by 1: :func:`master_flat` does it).
    """
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf":
        raise ParameterError(f"`{name}` must hold real numbers, got dtype {arr.dtype}")
    if arr.shape != tuple(shape):
        raise ShapeError(f"`{name}` has shape {arr.shape}, the frame has {tuple(shape)}: a {kind} must be "
                         "made for the frame's sensor and binning")
    if kind == "dark" and arr.dtype.kind in "iu" and dtype is not None and np.dtype(dtype) != arr.dtype:
        raise ParameterError(f"`{name}` has dtype {arr.dtype}, the frame has {np.dtype(dtype)}: an integer dark must "
                             "come from the same readout (bit depth); a float master dark goes with any frame")
    if kind == "flat" and arr.dtype.kind != "f":
        raise ParameterError(f"`{name}` has dtype {arr.dtype}: a flat is a relative response around 1 (float); "
                             "make one with master_flat")
    if not content:
        return arr
    if arr.dtype.kind == "f":
        fin = np.isfinite(arr)
        if not fin.all():
            n = int(arr.size - np.count_nonzero(fin))
            raise CalibrationError(f"`{name}` holds {n} NaN or inf pixel(s); a {kind} must be finite "
                                   "(mask bad pixels with a defect map instead)")
    if kind == "flat":
        lo = float(arr.min())
        if not lo > 0:
            n = int(np.count_nonzero(arr <= 0))
            raise CalibrationError(f"`{name}` has {n} pixel(s) with a response <= 0 (minimum {lo:.4g}); dividing "
                                   "by them is undefined: set dead pixels to 1 and mask them (master_flat does)")
    return arr


def calibrate_frame(frame, *, dark=None, flat=None, content: bool = True) -> np.ndarray:
    """The corrected frame ``(frame - dark) / flat``, ADU (a new array; the inputs are not modified).

    Parameters
    ----------
    frame : ndarray (H, W)
        Raw frame, ADU, any real dtype.
    dark : ndarray (H, W) or MasterDark, optional
        Master dark (bias + dark signal), ADU.
    flat : ndarray (H, W) or MasterFlat, optional
        Relative response, > 0 and finite.
    content : bool
        Check the values of `dark` and `flat` (False: only shape and dtype,
        for maps checked once already, e.g. by :func:`calibration_inputs`).

    Returns
    -------
    ndarray (H, W)
        float32 for frames of up to 16-bit integers and float32, float64
        otherwise. Without dark and flat, the frame itself.

    Raises
    ------
    ShapeError, ParameterError, CalibrationError
        See :func:`check_calibration_frame`.
    """
    arr = np.asarray(frame)
    if dark is None and flat is None:
        return arr
    if arr.ndim != 2:
        raise ShapeError(f"`frame` must be 2-D (H, W), got shape {arr.shape}")
    out_dtype = np.float32 if (arr.dtype.kind in "iu" and arr.dtype.itemsize <= 2) or arr.dtype == np.float32 \
        else np.float64
    out = arr.astype(out_dtype)
    if dark is not None:
        d = check_calibration_frame("dark", dark.level if isinstance(dark, MasterDark) else dark, arr.shape,
                                    arr.dtype, kind="dark", content=content)
        out -= d.astype(out_dtype, copy=False)
    if flat is not None:
        f = check_calibration_frame("flat", flat.response if isinstance(flat, MasterFlat) else flat, arr.shape,
                                    kind="flat", content=content)
        out /= f.astype(out_dtype, copy=False)
    return out


def _as_map(name, value, kind):
    """A dark or flat array (from a master or an array), its defects, checked on its own (shape, dtype, values)."""
    master = MasterDark if kind == "dark" else MasterFlat
    if isinstance(value, master):
        arr, defects = (value.level if kind == "dark" else value.response), value.defects
    else:
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.dtype.kind not in "iuf":
            raise ParameterError(f"`{name}` must be None, a 2-D array of real numbers or a {master.__name__}, "
                                 f"got {type(value).__name__}")
        defects = None
    if arr.ndim != 2 or arr.size == 0:
        raise ShapeError(f"`{name}` must be a 2-D (H, W) map with pixels, got shape {arr.shape}")
    return check_calibration_frame(name, arr, arr.shape, kind=kind), defects


def calibration_inputs(dark=None, flat=None, defect_map=None):
    """The pipeline's calibration settings checked once: (dark, flat, defects), arrays or None.

    Parameters
    ----------
    dark : ndarray (H, W), MasterDark or None
        Master dark, ADU; a MasterDark adds its hot and telegraphic pixels to the defects.
    flat : ndarray (H, W), MasterFlat or None
        Relative response (float, > 0, finite); a MasterFlat adds its dead and deviant pixels.
    defect_map : ndarray (H, W) bool or None
        Known defect pixels (hot, dead, masked columns), True = defect.

    Returns
    -------
    dark, flat : ndarray or None
    defects : ndarray (H, W) bool or None
        The union of `defect_map` and the masters' defects (None when empty of inputs).

    Raises
    ------
    ParameterError, ShapeError, CalibrationError
        As :func:`check_calibration_frame`; a defect map that is not bool;
        maps of different shapes.
    """
    maps, defects = {}, []
    if dark is not None:
        maps["dark"], d = _as_map("dark", dark, "dark")
        defects.append(d)
    if flat is not None:
        maps["flat"], d = _as_map("flat", flat, "flat")
        defects.append(d)
    if defect_map is not None:
        dm = np.asarray(defect_map)
        if dm.dtype != np.bool_:
            raise ParameterError(f"`defect_map` must be a bool (H, W) mask (True = defect pixel), got dtype {dm.dtype}")
        if dm.ndim != 2:
            raise ShapeError(f"`defect_map` must be a 2-D (H, W) mask, got shape {dm.shape}")
        maps["defect_map"] = dm
        defects.append(dm)
    shapes = {k: v.shape for k, v in maps.items()}
    if len(set(shapes.values())) > 1:
        raise ShapeError(f"the calibration maps have different shapes: {shapes}; they must all be the frame's")
    defects = [d for d in defects if d is not None]
    union = None
    if defects:
        union = defects[0].copy()
        for d in defects[1:]:
            union |= d
    return maps.get("dark"), maps.get("flat"), union


def flat_noise_scale(flat, background_e: float, noise_e: float) -> np.ndarray:
    """The noise of each pixel of a flat-fielded frame over the noise at response 1 (float32 map).

    Dividing by a response r scales a pixel's noise by 1 / r: its sky
    (``background_e x r`` electrons collected) and read noise R, with
    ``R^2 = noise_e^2 - background_e`` (the measured noise less the sky's
    shot noise; 0 if negative), give
    ``sqrt((background_e r + R^2) / (background_e + R^2)) / r``. A detection
    threshold of k x noise x this map keeps k sigmas on every pixel (a
    vignetted corner is noisier after the division).

    Parameters
    ----------
    flat : ndarray (H, W)
        Relative response, > 0.
    background_e : float
        Background of the corrected frame, e- per pixel (after the dark).
    noise_e : float
        Its measured noise, e- RMS (> 0).
    """
    r = np.asarray(flat, np.float32)
    b = max(float(background_e), 0.0)
    read2 = max(float(noise_e) ** 2 - b, 0.0)
    total = b + read2
    if not total > 0:
        return np.ones_like(r)
    return np.sqrt(np.float32(b / total) * r + np.float32(read2 / total)) / r
