"""Random errors of the centre of gravity and the total error, paper Sec. 4.1 (Eqs. 34-44).

The light fraction inside the ROI, the pixel-noise (Eq. 34) and shot-noise
(Eqs. 35, 36) errors, the broadening of the LUT-corrected estimator (Eq. 41),
the residual of the linear correction (Eq. 44), the total error without, with
full and with linear correction (Eqs. 38, 40, 43) and every term at once
(:func:`error_budget`). Conventions and units as in :mod:`startrack.theory`.
"""

from __future__ import annotations

__all__ = [
    "light_fraction",
    "sigma_pix",
    "sigma_phot",
    "f_broad",
    "sigma_res",
    "centroid_error",
    "error_budget",
]

import numpy as np

from startrack._validate import check_choice
from startrack.errors import ParameterError
from startrack.psf import pixel_integrated_gaussian
from startrack.theory._common import (
    as_noise,
    as_photons,
    as_roi,
    as_sigma,
    cog_moments,
    erf_half,
    flu_slope,
    to_output,
    uniform_mean_even,
)
from startrack.theory.detection import detection_threshold, snr
from startrack.theory.fisher import crlb
from startrack.theory.systematic import f_cut, sigma_sys

#: the corrections :func:`centroid_error` knows: plain CoG, LUT (Eq. 28), linear (Eq. 42)
CORRECTIONS = ("none", "full", "linear")


def light_fraction(sigma_psf, roi):
    """Fraction of the light inside a centred Ns x Ns ROI, erf^2(Ns/(2 sqrt(2) sg)).

    This is N'_p / N_p of Eq. 29 and I_tot / N_p of Eqs. 34-35 (spot at x0 = y0 = 0).
    """
    sg = as_sigma(sigma_psf)
    return to_output(erf_half(sg, as_roi(roi)) ** 2)


def sigma_pix(n_photons, sigma_psf, roi, read_noise_e):
    """CoG error from pixel noise, paper Eq. 34.

    Parameters
    ----------
    n_photons : array_like
        Total photoelectrons Np of the spot (e-), >= 0.
    sigma_psf : array_like
        PSF radius in px, > 0.
    roi : int
        ROI size Ns.
    read_noise_e : array_like
        Pixel noise sigma_eta per pixel (e-), >= 0.

    Returns
    -------
    float or ndarray
        sigma_pix = sigma_eta sqrt(Ns^2 (Ns^2 - 1)/12) / (Np erf^2(Ns/(2 sqrt 2 sg))),
        in px (inf for Np = 0 with noise).
    """
    np_ = as_photons(n_photons)
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)
    s = as_noise(read_noise_e)
    itot = np_ * erf_half(sg, ns) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        val = s * np.sqrt(ns**2 * (ns**2 - 1) / 12.0) / itot
    return to_output(np.where(s == 0, 0.0, val))


def sigma_phot(n_photons, sigma_psf, roi, *, method: str = "sum"):
    """CoG error from photon shot noise, paper Eq. 35 (or Eq. 36).

    Parameters
    ----------
    n_photons : array_like
        Total photoelectrons Np (e-), >= 0.
    sigma_psf : array_like
        PSF radius in px, > 0.
    roi : int
        ROI size Ns.
    method : {"sum", "integral"}
        ``"sum"``: Eq. 35, the discrete sum over the pixel values at x0 = y0 = 0,
        sigma_phot^2 = sum_ij x_i^2 f(x_i, 0) f(y_j, 0) / (Np E^4), E = erf(Ns/(2 sqrt 2 sg))
        (I_tot^2 = Np^2 E^4, erratum 6 in ``docs/paper_notes.md``).
        ``"integral"``: Eq. 36, the continuum approximation, integrated exactly
        (erratum 7 in ``docs/paper_notes.md``):
        sigma_phot^2 = sg^2 / (Np E^2) [1 - Ns exp(-Ns^2/(8 sg^2)) / (sqrt(2 pi) sg E)];
        about 10% off Eq. 35 at sg = 0.6.

    Returns
    -------
    float or ndarray
        sigma_phot in px (inf for Np = 0).
    """
    check_choice("method", method, ("sum", "integral"))
    np_ = as_photons(n_photons)
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)
    e = erf_half(sg, ns)
    if method == "sum":
        xi = np.arange(ns, dtype=float) - ns // 2
        fx = pixel_integrated_gaussian(xi, 0.0, sg[..., None])
        num = (xi**2 * fx).sum(axis=-1) * fx.sum(axis=-1)  # sum over i and j (separable)
        var_np = num / e**4
    else:
        var_np = sg**2 / e**2 * (1.0 - ns * np.exp(-(ns**2) / (8 * sg**2)) / (np.sqrt(2 * np.pi) * sg * e))
    with np.errstate(divide="ignore"):
        return to_output(np.sqrt(var_np / np_))


def f_broad(sigma_psf, roi):
    """Broadening factor of the fully corrected (LUT) estimator, paper Eq. 41.

    Returns
    -------
    float or ndarray
        F_broad = int_{-1/2}^{1/2} (d f_lu/d x0)^-2 dx0, dimensionless, >= 1;
        f_lu(x0) = x0 + delta_tot(x0) (Eq. 27). inf where f_lu is not
        strictly increasing (sigma_psf below :func:`min_monotonic_sigma`).
    """
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)

    def integrand(x, s):
        sl = flu_slope(x, s, ns)
        with np.errstate(divide="ignore"):
            return np.where(sl > 0, 1.0 / sl**2, np.inf)

    return to_output(uniform_mean_even(integrand, sg))


def sigma_res(sigma_psf, roi, *, second_order: bool = True):
    """Residual systematic error of the linear correction, paper Eq. 44 (px).

    sigma_res^2 = int_{-1/2}^{1/2} (f_lu(x0)/(1 + F_cut) - x0)^2 dx0, with F_cut
    of :func:`f_cut` (with the second-order factor by default).
    """
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)
    fc = np.asarray(f_cut(sg, ns, second_order=second_order))

    def integrand(x, s):
        s0, s1 = cog_moments(x, s, ns)
        return (s1 / s0 / (1.0 + fc[..., None]) - x) ** 2

    return to_output(np.sqrt(uniform_mean_even(integrand, sg)))


def centroid_error(n_photons, sigma_psf, roi, read_noise_e, correction: str = "none", *, phot_method: str = "sum"):
    """Total RMS x error of the CoG, paper Eqs. 38, 40 and 43-44.

    Parameters
    ----------
    n_photons : array_like
        Total photoelectrons Np (e-), >= 0.
    sigma_psf : array_like
        PSF radius in px, > 0.
    roi : int
        ROI size Ns (odd).
    read_noise_e : array_like
        Pixel noise sigma_eta (e-), >= 0.
    correction : {"none", "full", "linear"}
        ``"none"``: plain CoG, sigma_x^2 = sigma_sys^2 + sigma_pix^2 + sigma_phot^2 (Eq. 38).
        ``"full"``: CoG corrected by the LUT (Eq. 28),
        sigma_x^2 = F_broad (sigma_pix^2 + sigma_phot^2) (Eqs. 40-41).
        ``"linear"``: X_c / (1 + F_cut) with the second-order factor (Eq. 42),
        sigma_x^2 = sigma_res^2 + (sigma_pix^2 + sigma_phot^2) / (1 + F_cut)^2 (Eqs. 43-44).
    phot_method : {"sum", "integral"}
        Eq. 35 or Eq. 36 for sigma_phot.

    Returns
    -------
    float or ndarray
        RMS error of x over x0, y0 uniform in [-1/2, 1/2] and noise, in px
        (tracking case, ROI centred on the true pixel). It agrees with Monte
        Carlo to about 1% at Np >= 1e4 and runs a few percent low at
        Np <= 1e3, where the noise of the CoG's denominator, which the
        analytic expressions neglect, matters (``docs/paper_notes.md``,
        "Findings").

    Examples
    --------
    >>> round(centroid_error(1e4, 0.6, 3, 10.0, "full"), 4)
    0.0081
    """
    check_choice("correction", correction, CORRECTIONS)
    np_ = as_photons(n_photons)
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)
    s = as_noise(read_noise_e)
    rand2 = np.asarray(sigma_pix(np_, sg, ns, s)) ** 2 + np.asarray(sigma_phot(np_, sg, ns, method=phot_method)) ** 2
    if correction == "none":
        var = np.asarray(sigma_sys(sg, ns)) ** 2 + rand2
    elif correction == "full":
        var = np.asarray(f_broad(sg, ns)) * rand2
    else:
        fc = np.asarray(f_cut(sg, ns, second_order=True))
        var = np.asarray(sigma_res(sg, ns)) ** 2 + rand2 / (1.0 + fc) ** 2
    return to_output(np.sqrt(var))


def error_budget(n_photons, sigma_psf, roi, read_noise_e, *, likelihood: str = "gaussian_approx") -> dict:
    """Every analytic term for one configuration, as a dict of floats (px unless stated).

    Keys: snr, light_fraction, f_cut, f_cut_zeroth_order, sigma_sys, sigma_pix,
    sigma_phot, sigma_phot_integral, f_broad, sigma_res, error_none,
    error_full, error_linear, crlb, crlb_normalised, detection_threshold_e.
    Scalar inputs only.
    """
    for name, v in (("n_photons", n_photons), ("sigma_psf", sigma_psf), ("read_noise_e", read_noise_e)):
        if np.ndim(v) != 0:
            raise ParameterError(f"`{name}` must be a single number for error_budget, got shape {np.shape(v)}")
    args = (n_photons, sigma_psf, roi, read_noise_e)
    cr = crlb(n_photons, sigma_psf, read_noise_e, likelihood=likelihood)
    return {
        "snr": snr(*args),
        "light_fraction": light_fraction(sigma_psf, roi),
        "f_cut": f_cut(sigma_psf, roi),
        "f_cut_zeroth_order": f_cut(sigma_psf, roi, second_order=False),
        "sigma_sys": sigma_sys(sigma_psf, roi),
        "sigma_pix": sigma_pix(*args),
        "sigma_phot": sigma_phot(n_photons, sigma_psf, roi),
        "sigma_phot_integral": sigma_phot(n_photons, sigma_psf, roi, method="integral"),
        "f_broad": f_broad(sigma_psf, roi),
        "sigma_res": sigma_res(sigma_psf, roi),
        "error_none": centroid_error(*args, "none"),
        "error_full": centroid_error(*args, "full"),
        "error_linear": centroid_error(*args, "linear"),
        "crlb": cr,
        "crlb_normalised": cr / float(sigma_psf),
        "detection_threshold_e": detection_threshold(sigma_psf, read_noise_e),
    }
