"""Acquisition: background and noise, maximum search, ROIs on maxima or on predicted positions, ROI flags."""

from __future__ import annotations

from .core import (
    Background,
    Peaks,
    blend_flags,
    default_saturation,
    estimate_background,
    extract_rois,
    find_maxima,
    global_background,
    hot_pixel_flags,
    local_background,
    roi_offsets,
    saturation_flags,
    threshold_level,
    tracking_centres,
)

__all__ = ['Background', 'Peaks', 'global_background', 'local_background', 'estimate_background', 'threshold_level', 'find_maxima', 'extract_rois', 'tracking_centres', 'roi_offsets', 'hot_pixel_flags', 'saturation_flags', 'blend_flags', 'default_saturation']
