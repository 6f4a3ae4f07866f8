"""Acquisition: background and noise, maximum search, ROIs on maxima or on predicted positions, ROI flags.

Modules: :mod:`~startrack.acquire.background` (background level and noise,
detection level), :mod:`~startrack.acquire.peaks` (local maxima),
:mod:`~startrack.acquire.rois` (ROI batches, tracking centres, ROI offsets),
:mod:`~startrack.acquire.quality` (SATURATED, HOT_PIXEL and BLENDED flags).
"""

from __future__ import annotations

from startrack.acquire.background import (
    Background,
    estimate_background,
    global_background,
    local_background,
    threshold_level,
)
from startrack.acquire.peaks import NATIVE_SEARCH_DTYPES, Peaks, as_search_frame, find_maxima
from startrack.acquire.quality import blend_flags, default_saturation, hot_pixel_flags, saturation_flags
from startrack.acquire.rois import extract_rois, roi_offsets, tracking_centres

__all__ = ['Background', 'Peaks', 'global_background', 'local_background', 'estimate_background', 'threshold_level',
           'find_maxima', 'extract_rois', 'tracking_centres', 'roi_offsets', 'hot_pixel_flags', 'saturation_flags',
           'blend_flags', 'default_saturation', 'NATIVE_SEARCH_DTYPES', 'as_search_frame']
