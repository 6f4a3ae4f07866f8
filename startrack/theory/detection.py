"""Signal-to-noise ratio and the detection threshold, paper Sec. 3.1 (Eq. 29).

Conventions and units as in :mod:`startrack.theory`.
"""

from __future__ import annotations

__all__ = ["snr", "detection_threshold"]

import numpy as np
from scipy.special import erf

from startrack._validate import check_positive
from startrack.theory._common import SQRT2, as_noise, as_photons, as_roi, as_sigma, erf_half, to_output


def snr(n_photons, sigma_psf, roi, read_noise_e):
    """Signal-to-noise ratio within the ROI, paper Eq. 29.

    SNR = N'_p / sqrt(Ns^2 sigma_eta^2 + N'_p), N'_p = Np erf^2(Ns/(2 sqrt 2 sg)).
    Dimensionless; 0 when there is no signal.

    Examples
    --------
    >>> round(snr(500, 0.85, 3, 10.0)), round(snr(5e4, 0.85, 9, 10.0))
    (12, 207)
    """
    np_ = as_photons(n_photons)
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)
    s = as_noise(read_noise_e)
    npp = np_ * erf_half(sg, ns) ** 2
    den = np.sqrt(ns**2 * s**2 + npp)
    with np.errstate(divide="ignore", invalid="ignore"):
        return to_output(np.where(npp > 0, npp / den, 0.0))


def detection_threshold(sigma_psf, read_noise_e, *, factor: float = 20.0):
    """Lowest detectable total signal (e-), paper Sec. 3.1 after Liebe.

    I_det = factor sigma_eta / erf^2(1/(sqrt 2 sg)), factor 20 as in the paper;
    erf^2(1/(sqrt 2 sg)) is the fraction of the light within +-sg of the centre
    on both axes (the sigma_mu of the text is sigma_eta: ``docs/paper_notes.md``,
    "Conventions"). About 430 e- at sg = 1 px, sigma_eta = 10 e-.
    """
    sg = as_sigma(sigma_psf)
    s = as_noise(read_noise_e)
    check_positive("factor", factor)
    return to_output(factor * s / erf(1.0 / (SQRT2 * sg)) ** 2)
