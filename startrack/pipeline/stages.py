"""The stages of the frame pipeline, each a named function.

1. :func:`prepare_frame`: a 2-D real frame (colour becomes grey; bool refused),
   with :func:`check_predicted` and :func:`check_mask` for the per-frame inputs;
2. :func:`measure_background`: background and noise, global or local
   (:mod:`startrack.acquire`), NaN/inf and masked pixels left out;
3. :func:`find_centres`: the maximum search (acquisition) or the pixels that
   hold predicted positions (tracking); with ``smear_px``, the search runs on
   the frame filtered along the expected streak
   (:func:`startrack.acquire.streaks.find_streaks`) and the ROIs grow to hold it;
4. :func:`cut_rois`: the ``(n, k, k)`` ROI batch in electrons above
   background and its mask, with the EDGE, SATURATED, HOT_PIXEL and BLENDED flags;
5. :func:`centroid_rois`: any registered estimator on the batch
   (:func:`startrack.pipeline.estimators.make_estimator`);
6. photometry (:func:`startrack.pipeline.photometry.photometry`) and the LOW_SNR flag;
7. :func:`camera_columns`: angles and unit vectors with a camera.

:func:`find_stars` runs stages 1 to 3 and :func:`measure_stars` stages 4 to 6;
:func:`startrack.pipeline.process_frame` fits the PSF width between the two
for ``sigma_psf="auto"`` and adds the camera and truth columns.

Units: positions (x, y) in pixels (column, row; 0-based, integers at pixel
centres); frame values in ADU; ROIs and fluxes in electrons above background.
"""

from __future__ import annotations

__all__ = [
    "StageClock",
    "Detections",
    "RoiBatch",
    "prepare_frame",
    "check_predicted",
    "check_mask",
    "check_frame_fits_roi",
    "bad_pixels",
    "typical",
    "measure_background",
    "find_centres",
    "cut_rois",
    "centroid_rois",
    "camera_columns",
    "find_stars",
    "measure_stars",
    "detect_stars",
]

import logging
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from startrack.acquire import (
    as_search_frame,
    default_saturation,
    estimate_background,
    extract_rois,
    find_maxima,
    hot_pixel_flags,
    saturation_flags,
    threshold_level,
    tracking_centres,
)
from startrack.acquire.calibration import calibrate_frame, flat_noise_scale
from startrack.acquire.cosmics import fill_from_neighbours, find_cosmic_rays
from startrack.acquire.quality import (
    blend_reach,
    frame_psf_sigma,
    low_snr_flags,
    neighbour_flags,
    psf_residual_flags,
    secondary_peak_flags,
)
from startrack.acquire.rois import streak_cut_flags, streak_roi_size
from startrack.acquire.streaks import DEFAULT_FILTER_SIGMA_PX, check_smear, find_streaks, roi_matched_snr
from startrack.centroid import estimate_with_flags
from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.flags import Flag
from startrack.io import to_grey
from startrack.limits import check_memory
from startrack.pipeline.estimators import make_estimator, resolve_lut, round_sigma
from startrack.pipeline.photometry import photometry
from startrack.pipeline.star_table import empty_star_table, star_table
from startrack.registry import offer_settings
from startrack.table import Table

log = logging.getLogger(__name__)


class StageClock:
    """Wall-clock time of each stage, ms (a star table's ``meta["timings_ms"]``)."""

    def __init__(self):
        self.start = time.perf_counter()
        self.ms = {}

    @contextmanager
    def stage(self, name: str):
        """Time the ``with`` block as stage `name`."""
        t0 = time.perf_counter()
        yield
        self.ms[name] = (time.perf_counter() - t0) * 1e3

    def timings(self) -> dict:
        """The stage times so far and ``total``, the time since the clock started, ms."""
        return dict(self.ms, total=(time.perf_counter() - self.start) * 1e3)


@dataclass
class Detections:
    """What stages 1 to 3 found on a frame: the ROI centres and what the later stages need.

    Attributes
    ----------
    frame : ndarray (H, W)
        The frame as the stages use it (grey, real-valued), ADU; never written.
    meta : dict
        The star table's meta so far.
    empty : bool
        True when there is nothing to measure (an empty frame, no usable
        pixel, or no ROI centre): the star table has no rows.
    bad : ndarray of bool (H, W) or None
        NaN/inf and masked pixels.
    background : Background or None
    saturation : float or None
        Saturation level, ADU.
    x, y : ndarray of int64 (n,)
        ROI centre pixels.
    pred_index : ndarray of int64 (n,) or None
        Tracking: the row of the prediction each ROI belongs to.
    noise_e, read_noise_e : float
        Background noise and the noise offered to the estimators, e- RMS.
    smear : ndarray of float64 (n, 2) or None
        With ``smear_px``: each ROI's streak vector (dx, dy), px.
    streak_snr : ndarray of float64 (n,) or None
        With ``smear_px`` in acquisition: the matched-filter SNR of each detection.
    roi_size : int
        ROI side the later stages cut (0: ``settings.roi``; larger for streaks).
    raw : ndarray (H, W) or None
        With a dark or flat: the frame before correction (`frame` is the
        corrected one), for the saturation test.
    defects, cosmics : ndarray of bool (H, W) or None
        Known defect pixels (``defect_map``) and rejected cosmic-ray pixels;
        both are in `bad` too.
    """

    frame: np.ndarray
    meta: dict
    empty: bool = True
    bad: np.ndarray | None = None
    background: object = None
    saturation: float | None = None
    x: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    pred_index: np.ndarray | None = None
    noise_e: float = float("nan")
    read_noise_e: float = float("nan")
    smear: np.ndarray | None = None
    streak_snr: np.ndarray | None = None
    roi_size: int = 0
    raw: np.ndarray | None = None
    defects: np.ndarray | None = None
    cosmics: np.ndarray | None = None


@dataclass
class RoiBatch:
    """The ROIs of stage 4.

    Attributes
    ----------
    rois_e : ndarray of float64 (n, k, k)
        Electrons above background.
    mask : ndarray of bool (n, k, k)
        Pixels outside the frame, NaN/inf or masked.
    kept : ndarray of bool (n, k, k)
        Pixels that count: not in `mask` and finite.
    flags : ndarray of int64 (n,)
        EDGE, SATURATED, HOT_PIXEL, BLENDED bits.
    """

    rois_e: np.ndarray
    mask: np.ndarray
    kept: np.ndarray
    flags: np.ndarray


# -- stage 1: the frame and the per-frame inputs ------------------------------------------------
def prepare_frame(frame):
    """A 2-D real frame and the dtype it came with.

    RGB(A) images become grey by :func:`startrack.io.to_grey` (mean of R, G,
    B). Every integer dtype (int8 ... uint64, negative values included) and
    float16/32/64 is accepted as it is. Never a copy of a 2-D real frame.

    Raises
    ------
    FrameError
        Not 2-D or RGB/RGBA, or not real-valued; a bool frame (a mask, not an
        image: pass it as ``mask=``, or ``frame.astype(np.uint8)`` for a
        0/1 image).
    """
    arr = np.asarray(frame)
    orig_dtype = arr.dtype
    if arr.dtype == np.bool_:
        raise FrameError(
            "`frame` has dtype bool (a mask, not an image): pass a mask as `mask=`, or convert a 0/1 image "
            "explicitly with frame.astype(np.uint8)"
        )
    if arr.ndim == 3 and arr.shape[2] in (1, 3, 4):
        arr = to_grey(arr)
    if arr.ndim != 2:
        raise FrameError(
            f"`frame` must be 2-D, or an RGB/RGBA image (H, W, 3|4) that becomes grey; got shape {arr.shape}"
        )
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise FrameError(f"`frame` must hold real numbers (integer or float), got dtype {arr.dtype}")
    return arr, orig_dtype


def check_predicted(mode: str, predicted):
    """The predicted (x, y) positions for tracking (a Table gives its x, y); ParameterError without them.

    Positions given in another mode (which would ignore them) raise ParameterError too.
    """
    if mode != "tracking":
        if predicted is not None:
            raise ParameterError(
                f"`predicted` positions are used only in mode='tracking' (no maximum search); mode={mode!r} would "
                "ignore them: pass mode='tracking', or drop `predicted`"
            )
        return predicted
    if predicted is None:
        raise ParameterError("`predicted` positions are required in mode='tracking', got None")
    if isinstance(predicted, Table):
        predicted = predicted.xy()
    return predicted


def check_frame_fits_roi(frame, roi: int):
    """FrameError unless the frame is at least ``roi x roi``."""
    h, w = frame.shape
    if h < roi or w < roi:
        raise FrameError(f"`frame` of shape {frame.shape} is smaller than the {roi}x{roi} ROI (`roi`={roi})")


def check_mask(mask, shape):
    """The user's mask as bool (True: ignore the pixel), or None; ShapeError unless it has the frame's shape."""
    if mask is None:
        return None
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != shape:
        raise ShapeError(f"`mask` must have the frame's shape {shape}, got {mask.shape}")
    return mask


def bad_pixels(frame, mask):
    """Pixels to leave out: NaN/inf of a float frame, or `mask`; None when there are none."""
    bad = None
    if np.issubdtype(frame.dtype, np.floating):
        fin = np.isfinite(frame)
        if not fin.all():
            bad = ~fin
    if mask is not None:
        bad = mask if bad is None else (bad | mask)
    return bad


def typical(value) -> float:
    """A scalar, or the median of a map on a 16-px grid (cheap; for the table's meta)."""
    if np.ndim(value) == 0:
        return float(value)
    return float(np.median(np.asarray(value)[8::16, 8::16]))


# -- stages 2 and 3: background, ROI centres ------------------------------------------------------
def measure_background(frame, settings, bad):
    """Background level and noise (:func:`startrack.acquire.estimate_background`), `bad` pixels left out."""
    return estimate_background(frame, settings.background, mask=bad, **(settings.background_options or {}))


def find_centres(frame, background, bad, level, settings, predicted, fill=None):
    """ROI centre pixels: maxima above `level` (acquisition) or the pixels holding `predicted` (tracking).

    For the search, bad pixels take the background level (in a copy; the
    frame is never written), and `fill` pixels (known defects, cosmic-ray
    hits) the mean of their other neighbours, so that a star whose brightest
    pixel is one keeps a maximum beside it.

    Returns
    -------
    x, y : ndarray of int64 (n,)
    pred_index : ndarray of int64 (n,) or None
        Tracking: ``arange(n)``, the row of each prediction.
    """
    if settings.mode == "tracking":
        x, y = tracking_centres(predicted)
        return x, y, np.arange(len(x))
    search = frame
    if bad is not None:
        search = as_search_frame(frame, copy=True)
        level_bg = background.level
        search[bad] = level_bg if np.ndim(level_bg) == 0 else np.asarray(level_bg)[bad]
        if fill is not None and fill.any():
            search = fill_from_neighbours(search, fill)
    peaks = find_maxima(search, level, radius=settings.search_radius, edge_margin=settings.edge_margin)
    return peaks.x, peaks.y, None


def find_stars(frame, settings, *, predicted=None, mask=None, clock=None) -> Detections:
    """Stages 1 to 3: checks, background and noise, ROI centres.

    Parameters
    ----------
    frame : ndarray (H, W) or (H, W, 3|4)
        The frame, ADU.
    settings : PipelineSettings
    predicted : ndarray (n, 2) or Table, optional
        Predicted (x, y) for tracking, px.
    mask : ndarray of bool (H, W), optional
        True where a pixel must be ignored.
    clock : StageClock, optional
        Records the ``background`` and ``search`` times.

    Returns
    -------
    Detections
        ``empty`` when the frame has no pixels, no usable pixel, or no ROI
        centre (then ``meta`` holds what was measured so far).
    """
    clock = StageClock() if clock is None else clock
    frame, orig_dtype = prepare_frame(frame)
    meta = settings.frame_meta(frame.shape)
    predicted = check_predicted(settings.mode, predicted)
    if frame.size == 0:  # an empty table, with the measurements of a frame without usable pixels
        nan = float("nan")
        meta.update({"noise_adu": nan, "noise_e": nan, "n_bad_pixels": 0, "background_adu": nan})
        return Detections(frame, meta)
    check_frame_fits_roi(frame, settings.roi)
    mask = check_mask(mask, frame.shape)
    saturation = default_saturation(orig_dtype) if settings.saturation is None else settings.saturation
    meta["saturation_adu"] = saturation
    raw, defects = None, settings.defect_map
    if settings.dark is not None or settings.flat is not None:
        with clock.stage("calibration"):
            raw, frame = frame, calibrate_frame(frame, dark=settings.dark, flat=settings.flat, content=False)

    with clock.stage("background"):
        bad = bad_pixels(frame, mask)
        if defects is not None:
            bad = defects if bad is None else (bad | defects)
        bg = measure_background(frame, settings, bad)
    noise_e = bg.noise * settings.gain_e_per_adu
    meta.update({"noise_adu": float(bg.noise), "noise_e": float(noise_e),
                 "n_bad_pixels": int(np.count_nonzero(bad)) if bad is not None else 0})
    meta["background_adu"] = typical(bg.level)
    if not np.isfinite(bg.noise) or not np.all(np.isfinite(meta["background_adu"])):
        log.info("frame has no usable pixels: empty star table")
        return Detections(frame, meta)
    cosmics = None
    if settings.cosmic_rays is not None:
        with clock.stage("cosmic_rays"):
            cosmics = _cosmic_rays(frame, bg, bad, settings, meta)
        bad = cosmics if bad is None else (bad | cosmics)
    read_noise_e = settings.read_noise_e if settings.read_noise_e is not None else float(noise_e)
    meta["read_noise_e"] = read_noise_e
    meta["sigma_psf"] = settings.sigma_psf

    with clock.stage("search"):
        level = threshold_level(bg, settings.threshold)
        if settings.flat is not None:  # the division raises the noise where the response is low: k sigmas everywhere
            scale = flat_noise_scale(settings.flat, meta["background_adu"] * settings.gain_e_per_adu, noise_e)
            level = level + np.float32(settings.threshold * bg.noise) * (scale - np.float32(1))
        meta["threshold_adu"] = typical(level)
        streaks = None
        if settings.smear_px is not None:
            streaks = _find_streak_centres(frame, bg, bad, settings, predicted, meta)
            x, y, pred_index = streaks[:3]
        else:
            fill = defects if cosmics is None else (cosmics if defects is None else defects | cosmics)
            x, y, pred_index = find_centres(frame, bg, bad, level, settings, predicted, fill=fill)
    meta["n_candidates"] = int(len(x))
    found = Detections(frame, meta, empty=len(x) == 0, bad=bad, background=bg, saturation=saturation, x=x, y=y,
                       pred_index=pred_index, noise_e=noise_e, read_noise_e=read_noise_e, raw=raw, defects=defects,
                       cosmics=cosmics)
    if streaks is not None:
        found.smear, found.streak_snr = streaks[3], streaks[4]
        found.roi_size = streak_roi_size(settings.roi, found.smear, _filter_sigma(settings))
        # the ROI stage holds a few (n, k, k) float64 batches of these ROIs
        check_memory(f"{len(x)} streak ROIs of side {found.roi_size} px (`smear_px`={settings.smear_px!r})",
                     4 * 8 * len(x) * found.roi_size**2, hint="a shorter streak (`smear_px`) or a higher `threshold`")
    return found


def _cosmic_rays(frame, bg, bad, settings, meta):
    """The pixels rejected as cosmic-ray hits (:func:`startrack.acquire.cosmics.find_cosmic_rays`); counts in meta."""
    sigma = None if isinstance(settings.sigma_psf, str) else settings.sigma_psf
    options = {"gain_e_per_adu": settings.gain_e_per_adu, "sigma_psf": sigma, "mask": bad}
    hits = find_cosmic_rays(frame, bg.level, float(bg.noise), method=settings.cosmic_rays, **options)
    meta.update({"n_cosmic_pixels": hits.info["n_pixels"], "n_cosmic_hits": hits.info["n_hits"]})
    return hits.mask


def _find_streak_centres(frame, bg, bad, settings, predicted, meta):
    """With ``smear_px``: matched-filter detections (acquisition) or the predicted pixels (tracking).

    Returns x, y, pred_index, the (n, 2) streak vectors and the filtered SNR
    (None in tracking); records the streak search in `meta`.
    """
    sigma = None if isinstance(settings.sigma_psf, str) else settings.sigma_psf
    if settings.mode == "tracking":
        smear = check_smear(settings.smear_px, frame.shape)
        x, y = tracking_centres(predicted)
        meta["smear_px"] = smear
        return x, y, np.arange(len(x)), np.tile(np.asarray(smear, float), (len(x), 1)), None
    found = find_streaks(frame, bg.level, settings.threshold, smear_px=settings.smear_px, sigma_psf=sigma, bad=bad,
                         noise_map=bg.noise_map, radius=settings.search_radius, edge_margin=settings.edge_margin)
    auto = isinstance(settings.smear_px, str)
    meta.update({"streak_threshold": found.threshold, "n_streak_filters": found.n_filters,
                 "smear_px": _median_smear(found.smear) if auto else settings.smear_px})
    return found.x, found.y, None, found.smear, found.snr


def _filter_sigma(settings):
    """The PSF radius the streak stages assume before "auto" is fitted: as set, else the filter's default, px."""
    return DEFAULT_FILTER_SIGMA_PX if settings.sigma_psf is None or isinstance(settings.sigma_psf, str) \
        else settings.sigma_psf


def _median_smear(smear):
    """The frame's streak vector from the detections' (sign-folded to dx >= 0): their median, px (None if none)."""
    if len(smear) == 0:
        return None
    s = np.where((smear[:, :1] < 0) | ((smear[:, :1] == 0) & (smear[:, 1:] < 0)), -smear, smear)
    return (float(np.median(s[:, 0])), float(np.median(s[:, 1])))


# -- stages 4 and 5: ROIs and centroids -----------------------------------------------------------
def cut_rois(found: Detections, settings, sigma_psf=None) -> RoiBatch:
    """The ROI batch around the centres, in electrons above background, with its flags.

    EDGE (cut by the frame edge), SATURATED (a pixel at or above the
    saturation level), HOT_PIXEL (a lone spike) and BLENDED: in acquisition,
    another centre or a second significant local maximum within the blend
    reach (:func:`startrack.acquire.quality.blend_reach` of the ROI and
    `sigma_psf`, px); in both modes, a single PSF of radius `sigma_psf` (or,
    when None, of the frame's radius measured on its bright isolated stars,
    :func:`startrack.acquire.quality.frame_psf_sigma`) that does not fit the
    ROI. Pixels off the frame and bad pixels go
    into the batch's mask; the centroid stage flags MASKED from it.
    """
    cx, cy, roi, bg, bad = found.x, found.y, found.roi_size or settings.roi, found.background, found.bad
    rois_adu, outside, _, flags = extract_rois(found.frame, cx, cy, roi)
    if np.ndim(bg.level) == 0:
        rois_e = rois_adu.astype(np.float64)
        rois_e -= bg.level
    else:
        rois_e = rois_adu.astype(np.float64) - extract_rois(bg.level, cx, cy, roi)[0]
    if settings.gain_e_per_adu != 1.0:
        rois_e *= settings.gain_e_per_adu
    roi_mask = outside
    if bad is not None:
        roi_mask = roi_mask | extract_rois(bad, cx, cy, roi)[0]
    flags = flags | saturation_flags(rois_adu if found.raw is None else extract_rois(found.raw, cx, cy, roi)[0],
                                     found.saturation, outside)
    for known, bit in ((found.defects, Flag.DEFECT), (found.cosmics, Flag.COSMIC_RAY)):
        if known is not None:
            flags = flags | np.where(extract_rois(known, cx, cy, roi)[0].any(axis=(1, 2)), int(bit), 0)
    kept = ~roi_mask & np.isfinite(rois_e)
    rois_k = np.where(kept, rois_e, np.nan) if not kept.all() else rois_e
    flags = flags | hot_pixel_flags(rois_k, settings.hot_fraction)
    if found.smear is not None:  # streaks: the static-PSF shape and second-maximum tests do not apply
        wing = 2.0 * float(np.max(_filter_sigma(settings) if sigma_psf is None else sigma_psf))
        flags = flags | streak_cut_flags(cx, cy, found.smear, found.frame.shape, roi, margin_px=wing)
        if settings.mode == "acquisition":
            flags = flags | neighbour_flags(cx, cy, blend_reach(roi, sigma_psf))
        return RoiBatch(rois_e, roi_mask, kept, flags)
    if settings.mode == "acquisition":
        flags = flags | _second_source_flags(found, settings, sigma_psf)
    if not settings.psf_check:
        return RoiBatch(rois_e, roi_mask, kept, flags)
    k_fit = max(roi, FIT_WINDOW)
    win, usable = (rois_e, kept) if k_fit == roi else _window_e(found, settings, k_fit)
    # the model error is calibrated on stars with no other centre nearby (twice the blend reach)
    alone = (flags == 0) & (neighbour_flags(found.x, found.y, 2 * blend_reach(roi, sigma_psf)) == 0)
    # without a known radius, the shape and fit tests use the frame's own, from its bright isolated stars
    test_sigma = sigma_psf if sigma_psf is not None else frame_psf_sigma(win, usable, found.noise_e, alone)
    if test_sigma is not None:  # a saturated core does not follow the PSF: SATURATED says enough
        fit = psf_residual_flags(win, usable, test_sigma, found.noise_e, calibrate=alone, chi2_size=roi)[0]
        flags = flags | np.where((flags & int(Flag.SATURATED)) == 0, fit, 0)
    return RoiBatch(rois_e, roi_mask, kept, flags)


#: smallest window, px, on which the ROI stage fits a single PSF for BLENDED (a 3 x 3 ROI sees too little wing)
FIT_WINDOW = 5


def _window_e(found: Detections, settings, size: int):
    """``size x size`` windows on the ROI centres in electrons above background (0 where not usable), and usable."""
    cx, cy, bg = found.x, found.y, found.background
    win, outside, _, _ = extract_rois(found.frame, cx, cy, size)
    win = win.astype(np.float64)
    win -= bg.level if np.ndim(bg.level) == 0 else extract_rois(bg.level, cx, cy, size)[0]
    win *= settings.gain_e_per_adu
    usable = ~outside
    if found.bad is not None:
        usable &= ~extract_rois(found.bad, cx, cy, size)[0]
    usable &= np.isfinite(win)
    return np.where(usable, win, 0.0), usable


def _second_source_flags(found: Detections, settings, sigma_psf):
    """BLENDED: another centre, or a second significant maximum above the detection level, within the blend reach."""
    reach = blend_reach(settings.roi, sigma_psf)
    flags = neighbour_flags(found.x, found.y, reach)
    win, usable = _window_e(found, settings, 2 * reach + 3)
    level_e = settings.threshold * float(found.background.noise) * settings.gain_e_per_adu
    return flags | secondary_peak_flags(win, usable, level_e, found.noise_e)


def centroid_rois(estimator, batch: RoiBatch):
    """Offsets (n, 2) of each star from its ROI centre, px, and the estimator's flag bits (n,) int64 (MASKED ...)."""
    mask = batch.mask if batch.mask.any() else None
    off, eflags = estimate_with_flags(estimator, batch.rois_e, mask)
    return np.asarray(off, dtype=np.float64), np.asarray(eflags, dtype=np.int64)


def measure_stars(found: Detections, settings, sigma_psf, clock=None) -> dict:
    """Stages 4 to 6: ROIs and flags, centroids, photometry; the star table's columns (unsorted).

    Parameters
    ----------
    found : Detections
        From :func:`find_stars` (not empty).
    settings : PipelineSettings
    sigma_psf : float, (float, float) or None
        The PSF radius for the estimator and the flux, px (already resolved:
        not "auto").
    clock : StageClock, optional
        Records the ``rois``, ``centroid`` and ``photometry`` times.

    Returns
    -------
    dict
        The columns of :data:`~startrack.pipeline.STAR_COLUMNS`, and
        ``pred_index`` in tracking.
    """
    clock = StageClock() if clock is None else clock
    with clock.stage("rois"):
        batch = cut_rois(found, settings, sigma_psf)
    roi = found.roi_size or settings.roi
    with clock.stage("centroid"):
        lut = resolve_lut(settings.lut, round_sigma(sigma_psf))
        extra = settings.estimator_settings
        smear = found.meta.get("smear_px")
        if found.smear is not None and smear is not None and isinstance(settings.estimator, str):
            # estimators that model the streak get its vector (the user's estimator_settings win)
            extra = {**offer_settings(settings.estimator, {"smear_px": tuple(smear)}), **(extra or {})}
        est = make_estimator(settings.estimator, sigma_psf=sigma_psf, roi=roi,
                             read_noise_e=found.read_noise_e, lut=lut, extra=extra)
        off, eflags = centroid_rois(est, batch)
        flags = batch.flags | eflags
        x = found.x + off[:, 0]
        y = found.y + off[:, 1]
    with clock.stage("photometry"):
        phot = photometry(batch.rois_e, batch.kept, off, flags, found.noise_e, sigma_psf, roi)
        significance = phot["core_snr"] if found.smear is None else _streak_snr(found, batch, sigma_psf)
        flags = flags | low_snr_flags(significance, settings.min_snr)
    cols = {
        "x": x,
        "y": y,
        "flux_e": phot["flux_e"],
        "peak": phot["peak"],
        "snr": phot["snr"],
        "roi_sum_e": phot["roi_sum_e"],
        "roi_x": found.x.astype(np.int64),
        "roi_y": found.y.astype(np.int64),
        "flags": flags.astype(np.int64),
    }
    if found.pred_index is not None:
        cols["pred_index"] = found.pred_index
    if found.smear is not None:
        cols.update(smear_dx=found.smear[:, 0].copy(), smear_dy=found.smear[:, 1].copy(),
                    streak_snr=_streak_snr(found, batch, sigma_psf))
    return cols


def _streak_snr(found: Detections, batch: RoiBatch, sigma_psf):
    """Matched-filter SNR of each streak: the search's (acquisition) or measured on its ROI (tracking)."""
    if found.streak_snr is not None:
        return found.streak_snr
    sigma = None if isinstance(sigma_psf, str) else sigma_psf
    return roi_matched_snr(batch.rois_e, batch.kept, tuple(found.smear[0]) if len(found.smear) else (0.0, 0.0),
                           sigma, found.noise_e)


# -- stage 7: angles ----------------------------------------------------------------------------
def camera_columns(camera, x, y) -> dict:
    """Angles ``phi_x``, ``phi_y`` (rad) and unit vectors ``ux``, ``uy``, ``uz`` of pixels (none without a camera)."""
    if camera is None:
        return {}
    xy = np.stack([x, y], axis=1)
    phi = camera.pixels_to_angles(xy)
    u = camera.pixels_to_vectors(xy)
    return {"phi_x": phi[:, 0], "phi_y": phi[:, 1], "ux": u[:, 0], "uy": u[:, 1], "uz": u[:, 2]}


def detect_stars(frame, settings) -> Table:
    """The star table of a frame without camera, truth or fitted PSF width: :func:`find_stars`, :func:`measure_stars`.

    `settings.sigma_psf` must not be "auto" (ParameterError); this is what
    :func:`startrack.pipeline.estimate_sigma` detects its stars with.
    """
    if isinstance(settings.sigma_psf, str):
        raise ParameterError("`sigma_psf`='auto' needs the frame's PSF fit: use process_frame")
    found = find_stars(frame, settings)
    if found.empty:
        return empty_star_table(settings, None, found.meta)
    return star_table(measure_stars(found, settings, settings.sigma_psf), found.meta)
