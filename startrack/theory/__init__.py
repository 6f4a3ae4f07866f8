"""The paper's analytic error theory and the Cramer-Rao lower bound.

Every expression of Hechenblaikner, "Unbiased centroiding of point targets
close to the Cramer Rao limit", with the corrections listed as errata in
``docs/paper_notes.md``, vectorised over its arguments with numpy
broadcasting.

Conventions (``docs/paper_notes.md``, "Conventions"): pixel length 1, an
``Ns x Ns`` ROI centred on pixel 0 with pixel centres x_i in
{-(Ns-1)/2, ..., (Ns-1)/2}, mean pixel counts ``I_ij = Np f(x_i, x0) f(y_j, y0)``
with f the pixel-integrated Gaussian (:func:`startrack.psf.pixel_integrated_gaussian`,
Eq. 4). Noise is Poisson shot noise plus Gaussian pixel noise of standard
deviation ``read_noise_e`` (the paper's sigma_eta; its sigma_p and sigma_mu
mean the same). Errors are the RMS error of the x coordinate alone, in pixels.

Units: ``n_photons`` in photoelectrons (e-), ``read_noise_e`` in e-,
``sigma_psf``, offsets and errors in pixels.

Broadcasting: array arguments broadcast against each other like numpy
arguments. ``roi`` is a single odd integer. Functions that integrate over the
offset x0 (Eqs. 25, 41, 44) do so with composite Gauss-Legendre quadrature
over x0 in [0, 1/2] (the integrands are even in x0).

Overview
--------
=========================  ==========================================  ==============
sampling_error             Eq. 17, sampling ("S-curve") error,          ``systematic``
                           infinite ROI
truncation_error           Eq. 22, truncation error of the continuous   ``systematic``
                           profile
systematic_error           Eq. 24, exact total systematic error         ``systematic``
                           delta_tot (its slope: Eq. 27)
f_cut                      Eq. 23, linear truncation factor F_cut       ``systematic``
sigma_sys                  Eq. 25, RMS systematic error over x0         ``systematic``
systematic_error_pdf       Eq. 26, PDF of the systematic error          ``systematic``
min_monotonic_sigma        Sec. 2.3, where delta_tot is monotonic       ``systematic``
sigma_pix, sigma_phot      Eqs. 34, 35 (36), pixel- and shot-noise      ``noise``
                           errors
light_fraction             light inside the ROI (Eqs. 29, 34-35)        ``noise``
f_broad, sigma_res         Eqs. 41, 44                                  ``noise``
centroid_error             Eqs. 38, 40, 43: total error, no/full/       ``noise``
                           linear correction
error_budget               every term at once (a dict)                  ``noise``
snr, detection_threshold   Eq. 29 and Sec. 3.1                          ``detection``
fisher_matrix              per-pixel Fisher information (Winick 1986)   ``fisher``
crlb                       Cramer-Rao bound on x                        ``fisher``
optimum_sigma, Optimum     the sigma_psf minimising crlb/sigma_psf      ``optimum``
smeared_spot               mean and derivatives of a streaked spot      ``smear``
smeared_crlb               CRLB along / across a streak                 ``smear``
=========================  ==========================================  ==============
"""

from __future__ import annotations

from startrack.theory.detection import detection_threshold, snr
from startrack.theory.fisher import crlb, fisher_matrix, poisson_gaussian_information_ratio
from startrack.theory.noise import (
    centroid_error,
    error_budget,
    f_broad,
    light_fraction,
    sigma_phot,
    sigma_pix,
    sigma_res,
)
from startrack.theory.optimum import Optimum, optimum_sigma
from startrack.theory.smear import check_smear_px, smeared_crlb, smeared_spot, streak_directions
from startrack.theory.systematic import (
    f_cut,
    min_monotonic_sigma,
    sampling_error,
    sigma_sys,
    systematic_error,
    systematic_error_pdf,
    systematic_error_slope,
    truncation_error,
)

__all__ = [
    "sampling_error",
    "truncation_error",
    "systematic_error",
    "systematic_error_slope",
    "f_cut",
    "sigma_sys",
    "systematic_error_pdf",
    "min_monotonic_sigma",
    "sigma_pix",
    "sigma_phot",
    "f_broad",
    "sigma_res",
    "centroid_error",
    "error_budget",
    "snr",
    "light_fraction",
    "detection_threshold",
    "fisher_matrix",
    "poisson_gaussian_information_ratio",
    "crlb",
    "optimum_sigma",
    "Optimum",
    "smeared_spot",
    "smeared_crlb",
    "check_smear_px",
    "streak_directions",
]
