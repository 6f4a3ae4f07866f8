"""Acquisition: background and noise, maximum search, ROIs on maxima or on predicted positions, ROI flags.

Modules: :mod:`~startrack.acquire.background` (background level and noise,
detection level), :mod:`~startrack.acquire.peaks` (local maxima),
:mod:`~startrack.acquire.rois` (ROI batches, tracking centres, ROI offsets),
:mod:`~startrack.acquire.quality` (SATURATED, HOT_PIXEL and BLENDED flags),
:mod:`~startrack.acquire.streaks` (the matched filter for streaked stars),
:mod:`~startrack.acquire.calibration` (master dark and flat, hot-pixel maps,
dark subtraction and flat division), :mod:`~startrack.acquire.cosmics`
(single-frame cosmic-ray rejection).
"""

from __future__ import annotations

from startrack.acquire.background import (
    Background,
    estimate_background,
    global_background,
    local_background,
    threshold_level,
)
from startrack.acquire.calibration import calibrate_frame, hot_pixel_map, master_dark, master_flat
from startrack.acquire.cosmics import find_cosmic_rays
from startrack.acquire.peaks import NATIVE_SEARCH_DTYPES, Peaks, as_search_frame, find_maxima
from startrack.acquire.quality import blend_flags, default_saturation, hot_pixel_flags, saturation_flags
from startrack.acquire.rois import extract_rois, roi_offsets, tracking_centres
from startrack.acquire.streaks import find_streaks

__all__ = ['Background', 'Peaks', 'global_background', 'local_background', 'estimate_background', 'threshold_level',
           'find_maxima', 'extract_rois', 'tracking_centres', 'roi_offsets', 'hot_pixel_flags', 'saturation_flags',
           'blend_flags', 'default_saturation', 'NATIVE_SEARCH_DTYPES', 'as_search_frame', 'find_streaks',
           'find_cosmic_rays', 'master_dark', 'master_flat', 'calibrate_frame', 'hot_pixel_map']
