"""Systematic errors of the centre of gravity, paper Sec. 2 (Eqs. 17-27).

Sampling (Eq. 17) and truncation (Eq. 22) errors, the exact total systematic
error delta_tot (Eq. 24) and its slope (Eq. 27), the linear truncation factor
F_cut (Eq. 23), the RMS over x0 (Eq. 25), the PDF of the error (Eq. 26) and
the smallest sigma_psf for which delta_tot is monotonic. Conventions and
units as in :mod:`startrack.theory`.
"""

from __future__ import annotations

__all__ = [
    "sampling_error",
    "truncation_error",
    "systematic_error",
    "systematic_error_slope",
    "f_cut",
    "sigma_sys",
    "systematic_error_pdf",
    "min_monotonic_sigma",
]

import numpy as np
from scipy.special import erf

from startrack._validate import check_finite, check_odd_roi
from startrack.errors import ParameterError
from startrack.theory._common import (
    SQRT2,
    as_offset,
    as_roi,
    as_sigma,
    delta_tot,
    erf_half,
    flu_slope,
    to_output,
    uniform_mean_even,
)

_SQRT_2_OVER_PI = np.sqrt(2.0 / np.pi)


def sampling_error(x0, sigma_psf, n_terms: int = 10):
    """Sampling error of the CoG on an unbounded ROI, paper Eq. 17.

    Parameters
    ----------
    x0 : array_like
        Spot centre as offset from the centre pixel, in px.
    sigma_psf : array_like
        PSF radius sigma_g in px, > 0 (broadcast against `x0`).
    n_terms : int
        Number of Fourier terms kept (>= 1). The paper keeps only the first;
        the series converges like exp(-2 pi^2 n^2 sigma^2).

    Returns
    -------
    float or ndarray
        delta_samp = (1/pi) sum_{n>=1} (-1)^n sin(2 pi n x0) exp(-2 pi^2 n^2 sigma^2) / n,
        in px (Eq. 17 with pixel length 1 and sigma = sigma_g, erratum 5 in
        ``docs/paper_notes.md``).

    Examples
    --------
    >>> round(sampling_error(0.25, 0.3), 5)
    -0.05387
    """
    x0 = as_offset("x0", x0)
    sg = as_sigma(sigma_psf)
    n_terms = int(n_terms)
    if n_terms < 1:
        raise ParameterError(f"`n_terms` must be an integer >= 1, got {n_terms!r}")
    n = np.arange(1, n_terms + 1, dtype=float)
    x0b, sgb = np.broadcast_arrays(x0, sg)
    terms = (
        ((-1.0) ** n) * np.sin(2 * np.pi * n * x0b[..., None]) * np.exp(-2 * np.pi**2 * n**2 * sgb[..., None] ** 2) / n
    )
    return to_output(terms.sum(axis=-1) / np.pi)


def truncation_error(x0, sigma_psf, roi):
    """Truncation error of the continuous Gaussian cut to the ROI, paper Eq. 22.

    Parameters
    ----------
    x0 : array_like
        Spot centre offset from the ROI centre, in px.
    sigma_psf : array_like
        PSF radius in px, > 0.
    roi : int
        ROI size Ns (odd, >= 1).

    Returns
    -------
    float or ndarray
        X_c - x0 = -sqrt(2/pi) sg [exp(-(Ns/2 - x0)^2/(2 sg^2)) - exp(-(Ns/2 + x0)^2/(2 sg^2))]
        / [erf((Ns/2 - x0)/(sqrt 2 sg)) + erf((Ns/2 + x0)/(sqrt 2 sg))], in px
        (Eq. 22 with the integration limits and sign of Eq. 21 corrected,
        erratum 3 in ``docs/paper_notes.md``). Valid for sg >> 1 px, where
        sampling errors vanish.
    """
    x0 = as_offset("x0", x0)
    sg = as_sigma(sigma_psf)
    a = as_roi(roi) / 2.0
    num = np.exp(-((a - x0) ** 2) / (2 * sg**2)) - np.exp(-((a + x0) ** 2) / (2 * sg**2))
    den = erf((a - x0) / (SQRT2 * sg)) + erf((a + x0) / (SQRT2 * sg))
    return to_output(-_SQRT_2_OVER_PI * sg * num / den)


def systematic_error(x0, sigma_psf, roi):
    """Total systematic error of the CoG, exact, paper Eq. 24.

    Parameters
    ----------
    x0 : array_like
        True spot centre as offset from the ROI centre pixel, in px (any
        value; the ROI is fixed).
    sigma_psf : array_like
        PSF radius sigma_g in px, > 0 (broadcast against `x0`).
    roi : int
        ROI size Ns (odd, >= 1).

    Returns
    -------
    float or ndarray
        delta_tot(x0) = sum_i x_i f(x_i, x0) / sum_i f(x_i, x0) - x0, in px,
        with f the pixel-integrated Gaussian of :class:`startrack.psf.PixelGaussian`
        (Eq. 4). This is exactly the noise-free CoG of a PixelGaussian stamp
        minus x0 (the y profile cancels). NaN only where no light reaches the
        ROI at double precision (|x0| many sigma outside it).

    Examples
    --------
    >>> round(systematic_error(0.3, 0.85, 3), 3)
    -0.11
    """
    x0 = as_offset("x0", x0)
    sg = as_sigma(sigma_psf)
    return to_output(delta_tot(x0, sg, as_roi(roi)))


def systematic_error_slope(x0, sigma_psf, roi):
    """Derivative d f_lu / d x0 = 1 + d delta_tot / d x0 of Eq. 27 (dimensionless).

    The LUT of Eq. 27 is invertible on [-1/2, 1/2] where this is > 0 everywhere.
    """
    x0 = as_offset("x0", x0)
    sg = as_sigma(sigma_psf)
    return to_output(flu_slope(x0, sg, as_roi(roi)))


def f_cut(sigma_psf, roi, second_order: bool = True):
    """Linear truncation factor F_cut, paper Eq. 23 (delta_cut = x0 F_cut).

    Parameters
    ----------
    sigma_psf : array_like
        PSF radius in px, > 0.
    roi : int or array_like of int
        ROI size Ns (odd, >= 1). This closed form also broadcasts over `roi`.
    second_order : bool
        Multiply by [1 + 1/(12 sg^2)], the first-order term in 1/sg^2 of the
        total systematic error that the paper gives below Eq. 23 (Sec. 2.2;
        ``docs/paper_notes.md``, "Conventions").

    Returns
    -------
    float or ndarray
        F_cut = -sqrt(2/pi) (Ns / (2 sg)) exp(-Ns^2/(8 sg^2)) / erf(Ns/(2 sqrt(2) sg))
        [x (1 + 1/(12 sg^2))], dimensionless and negative (the exponent
        -Ns^2/(8 sg^2) of erratum 4 in ``docs/paper_notes.md``).

    Examples
    --------
    >>> round(f_cut(0.85, 3) / 2, 3), round(f_cut(0.85, 3, second_order=False) / 2, 3)
    (-0.179, -0.161)
    """
    sg = as_sigma(sigma_psf)
    ns = np.asarray(roi)
    if ns.ndim == 0:
        ns = float(as_roi(roi))
    else:
        for r in np.unique(ns):
            check_odd_roi("roi", r, minimum=1)
        ns = ns.astype(float)
    val = -_SQRT_2_OVER_PI * (ns / (2 * sg)) * np.exp(-(ns**2) / (8 * sg**2)) / erf_half(sg, ns)
    if second_order:
        val = val * (1.0 + 1.0 / (12.0 * sg**2))
    return to_output(val)


def sigma_sys(sigma_psf, roi):
    """RMS systematic error over x0 uniform in [-1/2, 1/2], paper Eq. 25.

    Returns
    -------
    float or ndarray
        sigma_sys = sqrt(int_{-1/2}^{1/2} delta_tot(x0)^2 dx0), in px, with the
        exact delta_tot of :func:`systematic_error` (Eq. 24).
    """
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)
    return to_output(np.sqrt(uniform_mean_even(lambda x, s: delta_tot(x, s, ns) ** 2, sg)))


def systematic_error_pdf(y, sigma_psf, roi, *, n_grid: int = 4001):
    """PDF of the systematic error Y = delta_tot(X0) with X0 uniform in [-1/2, 1/2], Eq. 26.

    Parameters
    ----------
    y : array_like
        Error values, in px.
    sigma_psf : float
        PSF radius in px, > 0 (a single value).
    roi : int
        ROI size Ns.
    n_grid : int
        Nodes of the x0 grid on which delta_tot is tabulated.

    Returns
    -------
    float or ndarray
        PDF_Y(y) in 1/px: sum over the solutions x0 of delta_tot(x0) = y of
        1/|delta_tot'(x0)| (Eq. 26 where delta_tot is monotonic, which it is
        for sigma_psf >= :func:`min_monotonic_sigma`; the same formula gives
        the bifurcated PDF below). Zero outside [delta_tot(1/2), delta_tot(-1/2)].
        Computed from the piecewise-linear interpolant of delta_tot, so it
        integrates to 1 over y exactly.
    """
    yv = np.asarray(y, dtype=float)
    check_finite("y", yv)
    if np.ndim(sigma_psf) != 0:
        raise ParameterError(f"`sigma_psf` must be a single number here, got shape {np.shape(sigma_psf)}")
    sg = as_sigma(sigma_psf)
    ns = as_roi(roi)
    x = np.linspace(-0.5, 0.5, int(n_grid))
    d = delta_tot(x, sg, ns)
    lo = np.minimum(d[:-1], d[1:])
    hi = np.maximum(d[:-1], d[1:])
    dens = np.diff(x) / np.maximum(hi - lo, 1e-300)
    flat = yv.ravel()
    out = np.empty(flat.shape)
    # chunk over y to bound memory at ~ 4e6 elements
    step = max(1, 4_000_000 // x.size)
    for i in range(0, flat.size, step):  # loop only over memory chunks
        yy = flat[i : i + step, None]
        inside = (yy >= lo) & (yy < hi)
        out[i : i + step] = (inside * dens).sum(axis=1)
    return to_output(out.reshape(yv.shape))


def min_monotonic_sigma(roi: int = 3, *, xtol: float = 1e-4):
    """Smallest sigma_psf (px) for which delta_tot is strictly decreasing on [-1/2, 1/2].

    The paper's condition for Eq. 26 (Sec. 2.3 states sigma_g >= 0.43; the
    threshold grows with the ROI size, ``docs/paper_notes.md``, "Findings").
    Below it the sampling error makes delta_tot
    oscillate (it turns back up near x0 = +-1/2) and the PDF of Eq. 26
    bifurcates. Found by bisection on the maximum of d delta_tot/d x0 =
    f_lu' - 1 over a fine x0 grid on [0, 1/2] (delta_tot is odd). Returns
    about 0.4234 for ``roi=3``.

    Note that f_lu = x0 + delta_tot itself can stay increasing below this
    threshold (it does for the 3x3 ROI down to sigma_psf = 0.2), so a LUT may
    still be formally invertible there; its slope, and hence F_broad, then
    varies strongly.
    """
    ns = as_roi(roi)
    x = np.linspace(0.0, 0.5, 2001)

    def ok(s):
        return bool(np.all(flu_slope(x, s, ns) < 1.0))

    lo, hi = 0.15, 1.5
    if ok(lo):
        return lo
    if not ok(hi):
        raise ParameterError(f"delta_tot is not monotonic for sigma_psf up to {hi} with `roi`={ns}")
    while hi - lo > xtol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi
