"""Calibration lookup tables (LUTs) that remove the systematic error of a centroid estimator (paper Eqs. 27-28)."""

from __future__ import annotations

from .core import (
    LUT_FORMAT_VERSION,
    Lut,
    LutFamily,
    blind_lut,
    blind_lut_rms_theory,
    blind_stars_needed,
    find_lut,
    isotonic_increasing,
    load_lut,
    load_lut_family,
    measured_lut,
    model_lut,
    phase_histogram,
    pool_axes,
    shipped_luts,
    uniformity_chi2,
)

__all__ = ['LUT_FORMAT_VERSION', 'Lut', 'LutFamily', 'model_lut', 'measured_lut', 'blind_lut', 'find_lut', 'load_lut', 'load_lut_family', 'shipped_luts', 'pool_axes', 'isotonic_increasing', 'phase_histogram', 'uniformity_chi2', 'blind_lut_rms_theory', 'blind_stars_needed']
