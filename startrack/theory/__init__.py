"""The paper's analytic results (systematic, pixel and shot-noise errors, SNR) and the Cramer-Rao bound."""

from __future__ import annotations

from .core import sampling_error, truncation_error, systematic_error, systematic_error_slope, f_cut, sigma_sys, systematic_error_pdf, min_monotonic_sigma, sigma_pix, sigma_phot, f_broad, sigma_res, centroid_error, error_budget, snr, light_fraction, detection_threshold, fisher_matrix, poisson_gaussian_information_ratio, crlb, optimum_sigma, Optimum  # noqa: F401

__all__ = ['sampling_error', 'truncation_error', 'systematic_error', 'systematic_error_slope', 'f_cut', 'sigma_sys', 'systematic_error_pdf', 'min_monotonic_sigma', 'sigma_pix', 'sigma_phot', 'f_broad', 'sigma_res', 'centroid_error', 'error_budget', 'snr', 'light_fraction', 'detection_threshold', 'fisher_matrix', 'poisson_gaussian_information_ratio', 'crlb', 'optimum_sigma', 'Optimum']
