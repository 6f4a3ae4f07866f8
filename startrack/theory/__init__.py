"""The paper's analytic results (systematic, pixel and shot-noise errors, SNR) and the Cramer-Rao bound."""

from __future__ import annotations

from .core import (
    Optimum,
    centroid_error,
    crlb,
    detection_threshold,
    error_budget,
    f_broad,
    f_cut,
    fisher_matrix,
    light_fraction,
    min_monotonic_sigma,
    optimum_sigma,
    poisson_gaussian_information_ratio,
    sampling_error,
    sigma_phot,
    sigma_pix,
    sigma_res,
    sigma_sys,
    snr,
    systematic_error,
    systematic_error_pdf,
    systematic_error_slope,
    truncation_error,
)

__all__ = ['sampling_error', 'truncation_error', 'systematic_error', 'systematic_error_slope', 'f_cut', 'sigma_sys', 'systematic_error_pdf', 'min_monotonic_sigma', 'sigma_pix', 'sigma_phot', 'f_broad', 'sigma_res', 'centroid_error', 'error_budget', 'snr', 'light_fraction', 'detection_threshold', 'fisher_matrix', 'poisson_gaussian_information_ratio', 'crlb', 'optimum_sigma', 'Optimum']
