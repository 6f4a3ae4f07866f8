"""The paper's analytic error theory and the Cramer-Rao lower bound.

Every expression of Hechenblaikner, "Unbiased centroiding of point targets
close to the Cramer Rao limit", with the corrections of
``shared/paper/NOTES.md``, vectorised over its arguments with numpy
broadcasting.

Conventions (NOTES.md): pixel length 1, an ``Ns x Ns`` ROI centred on pixel 0
with pixel centres x_i in {-(Ns-1)/2, ..., (Ns-1)/2}, mean pixel counts
``I_ij = Np f(x_i, x0) f(y_j, y0)`` with f the pixel-integrated Gaussian
(:func:`startrack.psf.pixel_integrated_gaussian`, Eq. 4). Noise is Poisson
shot noise plus Gaussian pixel noise of standard deviation ``read_noise_e``
(the paper's sigma_eta; its sigma_p and sigma_mu mean the same). Errors are
the RMS error of the x coordinate alone, in pixels.

Units: ``n_photons`` in photoelectrons (e-), ``read_noise_e`` in e-,
``sigma_psf``, offsets and errors in pixels.

Broadcasting: array arguments broadcast against each other like numpy
arguments. ``roi`` is a single odd integer. Functions that integrate over the
offset x0 (Eqs. 25, 41, 44) do so with composite Gauss-Legendre quadrature
over x0 in [0, 1/2] (the integrands are even in x0).

Overview
--------
=========================  ==========================================
sampling_error             Eq. 17, sampling ("S-curve") error, infinite ROI
truncation_error           Eq. 22, truncation error of the continuous profile
systematic_error           Eq. 24, exact total systematic error delta_tot
f_cut                      Eq. 23, linear truncation factor F_cut
sigma_sys                  Eq. 25, RMS systematic error over x0
systematic_error_pdf       Eq. 26, PDF of the systematic error
sigma_pix, sigma_phot      Eqs. 34, 35 (36), pixel- and shot-noise errors
f_broad, sigma_res         Eqs. 41, 44
centroid_error             Eqs. 38, 40, 43: total error, no/full/linear correction
error_budget               every term above at once (a dict)
snr, detection_threshold   Eq. 29 and Sec. 3.1
fisher_matrix              per-pixel Fisher information (Winick 1986)
crlb, optimum_sigma        Cramer-Rao bound and the sigma_psf minimising crlb/sigma_psf
=========================  ==========================================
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
]

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.special import erf

from startrack._validate import check_choice, check_finite, check_nonnegative, check_odd_roi, check_positive
from startrack.errors import ParameterError
from startrack.psf.models import pixel_integrated_gaussian, pixel_integrated_gaussian_deriv

_SQRT2 = np.sqrt(2.0)
_SQRT_2_OVER_PI = np.sqrt(2.0 / np.pi)

CORRECTIONS = ("none", "full", "linear")
LIKELIHOODS = ("gaussian_approx", "exact")


# ---------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------
def _sigma(sigma_psf):
    check_positive("sigma_psf", sigma_psf)
    return np.asarray(sigma_psf, dtype=float)


def _roi(roi):
    if np.ndim(roi) != 0:
        raise ParameterError(f"`roi` must be a single odd integer >= 1, got {roi!r}")
    return check_odd_roi("roi", roi, minimum=1)


def _photons(n_photons):
    check_nonnegative("n_photons", n_photons)
    return np.asarray(n_photons, dtype=float)


def _noise(read_noise_e):
    check_nonnegative("read_noise_e", read_noise_e)
    return np.asarray(read_noise_e, dtype=float)


def _offset(name, x0):
    check_finite(name, x0)
    return np.asarray(x0, dtype=float)


def _out(a):
    """0-d arrays become Python floats; others stay arrays."""
    a = np.asarray(a, dtype=float)
    return float(a) if a.ndim == 0 else a


def _erf_half(sg, ns):
    """E = erf(Ns / (2 sqrt(2) sg)): fraction of a 1-D Gaussian inside the ROI (centred)."""
    return erf(ns / (2.0 * _SQRT2 * sg))


@lru_cache(maxsize=16)
def _gl_half(n_panels: int = 8, n_per_panel: int = 16):
    """Composite Gauss-Legendre nodes and weights on [0, 1/2]; weights sum to 1/2."""
    t, w = np.polynomial.legendre.leggauss(n_per_panel)
    edges = np.linspace(0.0, 0.5, n_panels + 1)
    a, b = edges[:-1, None], edges[1:, None]
    nodes = (0.5 * (b - a) * t[None, :] + 0.5 * (a + b)).ravel()
    weights = (0.5 * (b - a) * w[None, :]).ravel()
    nodes.flags.writeable = False
    weights.flags.writeable = False
    return nodes, weights


def _uniform_mean_even(fun, sg):
    """Mean over x0 uniform in [-1/2, 1/2] of an even function fun(x0, sg).

    fun gets x0 of shape (q,) broadcast as (..., q) against sg[..., None].
    """
    nodes, weights = _gl_half()
    vals = fun(nodes, sg[..., None])
    return 2.0 * np.sum(vals * weights, axis=-1)


# ---------------------------------------------------------------------------
# systematic errors (Sec. 2)
# ---------------------------------------------------------------------------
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
        in px (Eq. 17 with pixel length 1 and sigma = sigma_g, NOTES.md typo 5).

    Examples
    --------
    >>> round(sampling_error(0.25, 0.3), 5)
    -0.05387
    """
    x0 = _offset("x0", x0)
    sg = _sigma(sigma_psf)
    n_terms = int(n_terms)
    if n_terms < 1:
        raise ParameterError(f"`n_terms` must be an integer >= 1, got {n_terms!r}")
    n = np.arange(1, n_terms + 1, dtype=float)
    x0b, sgb = np.broadcast_arrays(x0, sg)
    terms = ((-1.0) ** n) * np.sin(2 * np.pi * n * x0b[..., None]) * np.exp(-2 * np.pi**2 * n**2 * sgb[..., None] ** 2) / n
    return _out(terms.sum(axis=-1) / np.pi)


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
        (Eq. 22 with the limits and sign of NOTES.md typo 3). Valid for
        sg >> 1 px, where sampling errors vanish.
    """
    x0 = _offset("x0", x0)
    sg = _sigma(sigma_psf)
    a = _roi(roi) / 2.0
    num = np.exp(-((a - x0) ** 2) / (2 * sg**2)) - np.exp(-((a + x0) ** 2) / (2 * sg**2))
    den = erf((a - x0) / (_SQRT2 * sg)) + erf((a + x0) / (_SQRT2 * sg))
    return _out(-_SQRT_2_OVER_PI * sg * num / den)


def _moments(x0, sg, ns, deriv=False):
    """S0 = sum_i f_i, S1 = sum_i x_i f_i (and their x0-derivatives) over an Ns-pixel ROI.

    x0 and sg broadcast; the pixel axis is appended last and summed.
    """
    xi = np.arange(ns, dtype=float) - ns // 2
    x0e = np.asarray(x0, dtype=float)[..., None]
    sge = np.asarray(sg, dtype=float)[..., None]
    f = pixel_integrated_gaussian(xi, x0e, sge)
    s0 = f.sum(axis=-1)
    s1 = (f * xi).sum(axis=-1)
    if not deriv:
        return s0, s1
    df = pixel_integrated_gaussian_deriv(xi, x0e, sge)
    return s0, s1, df.sum(axis=-1), (df * xi).sum(axis=-1)


def _delta_tot(x0, sg, ns):
    s0, s1 = _moments(x0, sg, ns)
    with np.errstate(invalid="ignore", divide="ignore"):
        return s1 / s0 - x0


def _flu_slope(x0, sg, ns):
    """d f_lu / d x0 = d (S1/S0) / d x0 (dimensionless)."""
    s0, s1, d0, d1 = _moments(x0, sg, ns, deriv=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (d1 * s0 - s1 * d0) / (s0 * s0)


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
    x0 = _offset("x0", x0)
    sg = _sigma(sigma_psf)
    return _out(_delta_tot(x0, sg, _roi(roi)))


def systematic_error_slope(x0, sigma_psf, roi):
    """Derivative d f_lu / d x0 = 1 + d delta_tot / d x0 of Eq. 27 (dimensionless).

    The LUT of Eq. 27 is invertible on [-1/2, 1/2] where this is > 0 everywhere.
    """
    x0 = _offset("x0", x0)
    sg = _sigma(sigma_psf)
    return _out(_flu_slope(x0, sg, _roi(roi)))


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
        total systematic error (the paper's Sec. 2.2 and NOTES.md).

    Returns
    -------
    float or ndarray
        F_cut = -sqrt(2/pi) (Ns / (2 sg)) exp(-Ns^2/(8 sg^2)) / erf(Ns/(2 sqrt(2) sg))
        [x (1 + 1/(12 sg^2))], dimensionless and negative (exponent as in
        NOTES.md typo 4).

    Examples
    --------
    >>> round(f_cut(0.85, 3) / 2, 3), round(f_cut(0.85, 3, second_order=False) / 2, 3)
    (-0.179, -0.161)
    """
    sg = _sigma(sigma_psf)
    ns = np.asarray(roi)
    if ns.ndim == 0:
        ns = float(_roi(roi))
    else:
        for r in np.unique(ns):
            check_odd_roi("roi", r, minimum=1)
        ns = ns.astype(float)
    val = -_SQRT_2_OVER_PI * (ns / (2 * sg)) * np.exp(-(ns**2) / (8 * sg**2)) / _erf_half(sg, ns)
    if second_order:
        val = val * (1.0 + 1.0 / (12.0 * sg**2))
    return _out(val)


def sigma_sys(sigma_psf, roi):
    """RMS systematic error over x0 uniform in [-1/2, 1/2], paper Eq. 25.

    Returns
    -------
    float or ndarray
        sigma_sys = sqrt(int_{-1/2}^{1/2} delta_tot(x0)^2 dx0), in px, with the
        exact delta_tot of :func:`systematic_error` (Eq. 24).
    """
    sg = _sigma(sigma_psf)
    ns = _roi(roi)
    return _out(np.sqrt(_uniform_mean_even(lambda x, s: _delta_tot(x, s, ns) ** 2, sg)))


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
    sg = _sigma(sigma_psf)
    ns = _roi(roi)
    x = np.linspace(-0.5, 0.5, int(n_grid))
    d = _delta_tot(x, sg, ns)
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
    return _out(out.reshape(yv.shape))


def min_monotonic_sigma(roi: int = 3, *, xtol: float = 1e-4):
    """Smallest sigma_psf (px) for which delta_tot is strictly decreasing on [-1/2, 1/2].

    The paper's condition for Eq. 26 (Sec. 2.3: sigma_g >= 0.43; NOTES.md:
    about 0.425 for a 3x3 ROI). Below it the sampling error makes delta_tot
    oscillate (it turns back up near x0 = +-1/2) and the PDF of Eq. 26
    bifurcates. Found by bisection on the maximum of d delta_tot/d x0 =
    f_lu' - 1 over a fine x0 grid on [0, 1/2] (delta_tot is odd). Returns
    about 0.4234 for ``roi=3``.

    Note that f_lu = x0 + delta_tot itself can stay increasing below this
    threshold (it does for the 3x3 ROI down to sigma_psf = 0.2), so a LUT may
    still be formally invertible there; its slope, and hence F_broad, then
    varies strongly.
    """
    ns = _roi(roi)
    x = np.linspace(0.0, 0.5, 2001)

    def ok(s):
        return bool(np.all(_flu_slope(x, s, ns) < 1.0))

    lo, hi = 0.15, 1.5
    if ok(lo):
        return lo
    if not ok(hi):
        raise ParameterError(f"delta_tot is not monotonic for sigma_psf up to {hi} with `roi`={ns}")
    while hi - lo > xtol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


# ---------------------------------------------------------------------------
# random errors (Sec. 4.1)
# ---------------------------------------------------------------------------
def light_fraction(sigma_psf, roi):
    """Fraction of the light inside a centred Ns x Ns ROI, erf^2(Ns/(2 sqrt(2) sg)).

    This is N'_p / N_p of Eq. 29 and I_tot / N_p of Eqs. 34-35 (spot at x0 = y0 = 0).
    """
    sg = _sigma(sigma_psf)
    return _out(_erf_half(sg, _roi(roi)) ** 2)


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
    np_ = _photons(n_photons)
    sg = _sigma(sigma_psf)
    ns = _roi(roi)
    s = _noise(read_noise_e)
    itot = np_ * _erf_half(sg, ns) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        val = s * np.sqrt(ns**2 * (ns**2 - 1) / 12.0) / itot
    return _out(np.where(s == 0, 0.0, val))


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
        (I_tot^2 = Np^2 E^4, NOTES.md typo 6).
        ``"integral"``: Eq. 36, the continuum approximation in the form of
        NOTES.md typo 7, sigma_phot^2 = sg^2 / (Np E^2) [1 - Ns exp(-Ns^2/(8 sg^2)) / (sqrt(2 pi) sg E)];
        about 10% off Eq. 35 at sg = 0.6.

    Returns
    -------
    float or ndarray
        sigma_phot in px (inf for Np = 0).
    """
    check_choice("method", method, ("sum", "integral"))
    np_ = _photons(n_photons)
    sg = _sigma(sigma_psf)
    ns = _roi(roi)
    e = _erf_half(sg, ns)
    if method == "sum":
        xi = np.arange(ns, dtype=float) - ns // 2
        fx = pixel_integrated_gaussian(xi, 0.0, sg[..., None])
        num = (xi**2 * fx).sum(axis=-1) * fx.sum(axis=-1)  # sum over i and j (separable)
        var_np = num / e**4
    else:
        var_np = sg**2 / e**2 * (1.0 - ns * np.exp(-(ns**2) / (8 * sg**2)) / (np.sqrt(2 * np.pi) * sg * e))
    with np.errstate(divide="ignore"):
        return _out(np.sqrt(var_np / np_))


def f_broad(sigma_psf, roi):
    """Broadening factor of the fully corrected (LUT) estimator, paper Eq. 41.

    Returns
    -------
    float or ndarray
        F_broad = int_{-1/2}^{1/2} (d f_lu/d x0)^-2 dx0, dimensionless, >= 1;
        f_lu(x0) = x0 + delta_tot(x0) (Eq. 27). inf where f_lu is not
        strictly increasing (sigma_psf below :func:`min_monotonic_sigma`).
    """
    sg = _sigma(sigma_psf)
    ns = _roi(roi)

    def integrand(x, s):
        sl = _flu_slope(x, s, ns)
        with np.errstate(divide="ignore"):
            return np.where(sl > 0, 1.0 / sl**2, np.inf)

    return _out(_uniform_mean_even(integrand, sg))


def sigma_res(sigma_psf, roi, *, second_order: bool = True):
    """Residual systematic error of the linear correction, paper Eq. 44 (px).

    sigma_res^2 = int_{-1/2}^{1/2} (f_lu(x0)/(1 + F_cut) - x0)^2 dx0, with F_cut
    of :func:`f_cut` (with the second-order factor by default).
    """
    sg = _sigma(sigma_psf)
    ns = _roi(roi)
    fc = np.asarray(f_cut(sg, ns, second_order=second_order))

    def integrand(x, s):
        s0, s1 = _moments(x, s, ns)
        return (s1 / s0 / (1.0 + fc[..., None]) - x) ** 2

    return _out(np.sqrt(_uniform_mean_even(integrand, sg)))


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
        (tracking case, ROI centred on the true pixel). NOTES.md: agrees with
        Monte Carlo to about 1% at Np >= 1e4, 2-5% low at Np <= 1e3.

    Examples
    --------
    >>> round(centroid_error(1e4, 0.6, 3, 10.0, "full"), 4)
    0.0081
    """
    check_choice("correction", correction, CORRECTIONS)
    np_ = _photons(n_photons)
    sg = _sigma(sigma_psf)
    ns = _roi(roi)
    s = _noise(read_noise_e)
    rand2 = np.asarray(sigma_pix(np_, sg, ns, s)) ** 2 + np.asarray(sigma_phot(np_, sg, ns, method=phot_method)) ** 2
    if correction == "none":
        var = np.asarray(sigma_sys(sg, ns)) ** 2 + rand2
    elif correction == "full":
        var = np.asarray(f_broad(sg, ns)) * rand2
    else:
        fc = np.asarray(f_cut(sg, ns, second_order=True))
        var = np.asarray(sigma_res(sg, ns)) ** 2 + rand2 / (1.0 + fc) ** 2
    return _out(np.sqrt(var))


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


# ---------------------------------------------------------------------------
# SNR and detection (Sec. 3.1)
# ---------------------------------------------------------------------------
def snr(n_photons, sigma_psf, roi, read_noise_e):
    """Signal-to-noise ratio within the ROI, paper Eq. 29.

    SNR = N'_p / sqrt(Ns^2 sigma_eta^2 + N'_p), N'_p = Np erf^2(Ns/(2 sqrt 2 sg)).
    Dimensionless; 0 when there is no signal.

    Examples
    --------
    >>> round(snr(500, 0.85, 3, 10.0)), round(snr(5e4, 0.85, 9, 10.0))
    (12, 207)
    """
    np_ = _photons(n_photons)
    sg = _sigma(sigma_psf)
    ns = _roi(roi)
    s = _noise(read_noise_e)
    npp = np_ * _erf_half(sg, ns) ** 2
    den = np.sqrt(ns**2 * s**2 + npp)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _out(np.where(npp > 0, npp / den, 0.0))


def detection_threshold(sigma_psf, read_noise_e, *, factor: float = 20.0):
    """Lowest detectable total signal (e-), paper Sec. 3.1 after Liebe.

    I_det = factor sigma_eta / erf^2(1/(sqrt 2 sg)), factor 20 as in the paper;
    erf^2(1/(sqrt 2 sg)) is the fraction of the light within +-sg of the centre
    on both axes (the sigma_mu of the text is sigma_eta, NOTES.md). About
    430 e- at sg = 1 px, sigma_eta = 10 e-.
    """
    sg = _sigma(sigma_psf)
    s = _noise(read_noise_e)
    check_positive("factor", factor)
    return _out(factor * s / erf(1.0 / (_SQRT2 * sg)) ** 2)


# ---------------------------------------------------------------------------
# Fisher information and the Cramer-Rao bound (Winick 1986)
# ---------------------------------------------------------------------------
def _pg_ratio_single(mu, s, n_grid_per_unit=None):
    """J(mu) (mu + s^2) for the Poisson(mu) * N(0, s^2) likelihood (one mu, s > 0).

    J(mu) = int (dp/dmu)^2 / p dz with p(z) = sum_n Pois(n; mu) phi((z - n)/s)/s
    and dp/dmu = sum_n [Pois(n-1; mu) - Pois(n; mu)] phi((z - n)/s)/s.
    The z integral is a Riemann sum on a grid of step h = 1/u (u = ceil(4/s)
    sub-steps per electron), spectrally accurate because p is smooth on the
    scale s >> h; the Poisson sum runs to mu + 12 sqrt(mu) + 30.
    """
    from scipy.signal import fftconvolve
    from scipy.special import gammaln

    u = int(min(64, max(1, np.ceil(4.0 / s)))) if n_grid_per_unit is None else int(n_grid_per_unit)
    nmax = int(np.ceil(mu + 12.0 * np.sqrt(mu) + 30.0))
    n = np.arange(nmax + 1, dtype=float)
    if mu > 0:
        pois = np.exp(n * np.log(mu) - mu - gammaln(n + 1.0))
    else:
        pois = (n == 0).astype(float)
    dpois = -pois.copy()
    dpois[1:] += pois[:-1]
    h = 1.0 / u
    half = int(np.ceil(10.0 * s / h))
    kz = np.arange(-half, half + 1) * h
    kern = np.exp(-0.5 * (kz / s) ** 2) / (np.sqrt(2 * np.pi) * s)
    up = np.zeros(nmax * u + 1)
    dup = np.zeros(nmax * u + 1)
    up[::u] = pois
    dup[::u] = dpois
    p = fftconvolve(up, kern)
    dp = fftconvolve(dup, kern)
    keep = p > 1e-280
    j = h * np.sum(dp[keep] ** 2 / p[keep])
    return j * (mu + s * s)


def poisson_gaussian_information_ratio(mu, read_noise_e):
    """Ratio of the exact Poisson-Gaussian Fisher information to the approximation.

    Parameters
    ----------
    mu : array_like
        Mean pixel signals (e-), >= 0.
    read_noise_e : float
        Gaussian pixel noise (e-), >= 0.

    Returns
    -------
    float or ndarray
        R(mu) = J(mu) (mu + s^2), where J is the Fisher information about mu of
        one sample of Poisson(mu) + N(0, s^2) and 1/(mu + s^2) the information of
        the Gaussian approximation used by Winick (1986). R = 1 for s = 0;
        R -> s^2 (exp(1/s^2) - 1) as mu -> 0. Evaluated exactly (numerical
        summation and integration) on a grid in log(mu + s^2) and interpolated;
        the relative interpolation error is below 1e-5.
    """
    mu = np.asarray(mu, dtype=float)
    check_nonnegative("mu", mu)
    s = float(_noise(read_noise_e))
    if s < 1.0 / 16.0:  # the mixture is practically pure Poisson: J = 1/mu
        return _out(np.ones_like(mu))
    # Above mu_cap = 1e3 + 100 s^2 the ratio is 1 to better than 1e-8 (R - 1 falls
    # faster than 1/(mu + s^2)); the table stops there.
    mu_cap = 1e3 + 100.0 * s * s
    mmax = min(float(mu.max()) if mu.size else 0.0, mu_cap)
    t_lo, t_hi = np.log(s * s), np.log(mmax + s * s)
    if t_hi - t_lo < 1e-12:
        return _out(np.where(mu > mu_cap, 1.0, _pg_ratio_single(0.0, s)))
    m_nodes = int(np.clip(np.ceil((t_hi - t_lo) * 12), 8, 200))
    t = np.linspace(t_lo, t_hi, m_nodes)
    mus = np.maximum(np.exp(t) - s * s, 0.0)
    mus[0] = 0.0
    r = np.array([_pg_ratio_single(m, s) for m in mus])  # per node: a 1-D convolution each
    from scipy.interpolate import CubicSpline

    inside = CubicSpline(t, r)(np.log(np.minimum(mu, mmax) + s * s))
    return _out(np.where(mu > mu_cap, 1.0, inside))


def fisher_matrix(mu, dmu, read_noise_e, *, background_e=0.0, likelihood: str = "gaussian_approx"):
    """Fisher information matrix of independent pixels with shot and pixel noise.

    Parameters
    ----------
    mu : array_like of shape (..., m)
        Mean signal per pixel above background (e-), >= 0, over the last axis m.
    dmu : array_like of shape (..., p, m)
        Derivatives of `mu` with respect to p parameters (e.g. x0, y0 in px,
        flux...), per pixel.
    read_noise_e : float or array_like
        Gaussian pixel noise (e-), >= 0; broadcasts against the leading axes.
    background_e : float or array_like
        Known mean background per pixel (e-), >= 0, adds shot noise.
    likelihood : {"gaussian_approx", "exact"}
        ``"gaussian_approx"``: Winick (1986), F_kl = sum_pix dmu_k dmu_l / (mu + b + s^2).
        ``"exact"``: the Poisson(mu + b) convolved with N(0, s^2) likelihood,
        F_kl = sum_pix dmu_k dmu_l R(mu + b) / (mu + b + s^2) with R from
        :func:`poisson_gaussian_information_ratio` (scalar `read_noise_e` only).

    Returns
    -------
    ndarray of shape (..., p, p)
        The Fisher matrix in the units of 1/(parameter units)^2. For the
        position (x0, y0) the Cramer-Rao bound on x is ``inv(F)[..., 0, 0]``
        (px^2); this is how a per-star bound for a fitted ROI is obtained
        (pass the model stamp and its derivatives, e.g. from
        :meth:`startrack.psf.PixelGaussian.stamp_deriv`, flattened).
    """
    check_choice("likelihood", likelihood, LIKELIHOODS)
    mu = np.asarray(mu, dtype=float)
    dmu = np.asarray(dmu, dtype=float)
    s = _noise(read_noise_e)
    b = np.asarray(background_e, dtype=float)
    check_nonnegative("background_e", b)
    lam = mu + b[..., None] if b.ndim else mu + b
    var = lam + (s[..., None] ** 2 if s.ndim else s**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(var > 0, 1.0 / var, 0.0)
    if likelihood == "exact":
        if s.ndim:
            raise ParameterError("`read_noise_e` must be a single number with likelihood='exact'")
        w = w * poisson_gaussian_information_ratio(np.maximum(lam, 0.0), float(s))
    return np.einsum("...km,...lm,...m->...kl", dmu, dmu, w)


def _n_quad_for(sigma) -> int:
    """Nodes per half-axis giving ~1e-8 relative accuracy of the periodic average."""
    return int(np.clip(np.ceil(3.5 / float(sigma)), 4, 64))


def _periodic_nodes(n_quad: int):
    """Midpoint (periodic trapezoid) nodes on (0, 1/2) for an even, 1-periodic integrand."""
    k = np.arange(n_quad)
    return (k + 0.5) / (2.0 * n_quad)


def _crlb_var_x(npv, sg, s, x0, y0, likelihood):
    """[F^-1]_xx on an unbounded pixel grid; npv, sg, s: (S,), x0: (S, q), y0: (S, r) -> (S, q, r)."""
    xmax = float(np.max(np.abs(x0))) if x0.size else 0.0
    ymax = float(np.max(np.abs(y0))) if y0.size else 0.0
    half = int(np.ceil(max(xmax, ymax) + 0.5 + 8.5 * float(np.max(sg)))) + 1
    pix = np.arange(-half, half + 1, dtype=float)
    sgc = sg[:, None, None]
    fx = pixel_integrated_gaussian(pix, x0[..., None], sgc)  # (S, q, P)
    dfx = pixel_integrated_gaussian_deriv(pix, x0[..., None], sgc)
    fy = pixel_integrated_gaussian(pix, y0[..., None], sgc)  # (S, r, P)
    dfy = pixel_integrated_gaussian_deriv(pix, y0[..., None], sgc)
    npc = npv[:, None, None, None, None]
    # mu over (S, q, r, Py, Px)
    mu = npc * fy[:, None, :, :, None] * fx[:, :, None, None, :]
    var = mu + (s**2)[:, None, None, None, None]
    if likelihood == "exact":
        ratio = np.empty_like(mu)
        for i, si in enumerate(s):  # per distinct noise level: one table each
            ratio[i] = poisson_gaussian_information_ratio(mu[i], float(si))
        w = ratio / var
    else:
        w = 1.0 / var
    ax = fy[:, None, :, :, None] * dfx[:, :, None, None, :]
    ay = dfy[:, None, :, :, None] * fx[:, :, None, None, :]
    n2 = npv[:, None, None] ** 2
    fxx = n2 * np.sum(ax * ax * w, axis=(-2, -1))
    fyy = n2 * np.sum(ay * ay * w, axis=(-2, -1))
    fxy = n2 * np.sum(ax * ay * w, axis=(-2, -1))
    det = fxx * fyy - fxy**2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(det > 0, fyy / det, np.inf)


def crlb(
    n_photons,
    sigma_psf,
    read_noise_e,
    *,
    average: bool = True,
    likelihood: str = "gaussian_approx",
    x0=0.0,
    y0=0.0,
    n_quad=None,
):
    """Cramer-Rao lower bound on the x position of a pixelated Gaussian spot (px).

    Parameters
    ----------
    n_photons : array_like
        Total photoelectrons Np (e-), >= 0; known (not a fitted parameter).
    sigma_psf : array_like
        PSF radius in px, > 0.
    read_noise_e : array_like
        Gaussian pixel noise sigma_eta (e-), >= 0.
    average : bool
        True (the paper's convention, NOTES.md): the variance bound averaged
        over x0, y0 uniform in [-1/2, 1/2]; False: at the given `x0`, `y0`.
    likelihood : {"gaussian_approx", "exact"}
        ``"gaussian_approx"``: Winick (1986), per-pixel information
        (d mu/d x0)^2 / (mu + sigma_eta^2). ``"exact"``: the Poisson
        convolved with Gaussian likelihood (see :func:`fisher_matrix`); under
        0.5% different at sigma_eta = 10 e-.
    x0, y0 : array_like
        Spot offsets from a pixel centre (px) used when ``average=False``;
        they broadcast with the other arguments.
    n_quad : int or None
        Nodes per axis on (0, 1/2) for the average. The bound is 1-periodic and
        even in x0 and y0 on the unbounded grid, so the midpoint rule is the
        periodic trapezoid rule and converges exponentially in n_quad sigma_psf.
        None: ceil(3.5 / sigma_psf) clipped to [4, 64], better than 1e-6 relative
        at sigma_psf = 0.2 and 1e-9 from 0.3 up.

    Returns
    -------
    float or ndarray
        sqrt of the (averaged) variance bound [F^-1]_xx, in px, one axis.
        F is the 2x2 Fisher matrix of (x0, y0) summed over an unbounded pixel
        grid (truncated 8.5 sigma beyond the spot, where the neglected terms
        are below 1e-13 of the total). The x-y cross term, which vanishes only at
        x0 = 0 or y0 = 0, is kept. Infinite for Np = 0.

    Notes
    -----
    mu_ij = Np f(x_i, x0) f(y_j, y0); d mu/d x0 from Eq. 4. The bound does not
    depend on an ROI. With ``average=True`` it reproduces Table 2's header:
    min over sigma_psf of crlb/sigma_psf = 0.055 at 0.49 (Np = 1e3) and 0.013 at
    0.69 (Np = 1e4) for sigma_eta = 10 e-.

    Examples
    --------
    >>> round(crlb(1e4, 0.69, 10.0) / 0.69, 3)
    0.013
    """
    check_choice("likelihood", likelihood, LIKELIHOODS)
    npv = _photons(n_photons)
    sg = _sigma(sigma_psf)
    s = _noise(read_noise_e)
    if average:
        shape = np.broadcast_shapes(npv.shape, sg.shape, s.shape)
        nb, sb, ssb = (np.broadcast_to(a, shape).ravel() for a in (npv, sg, s))
        out = np.empty(nb.size)
        order = np.argsort(sb, kind="stable")
        i = 0
        while i < nb.size:  # loop over groups of similar sigma (own grid and node count) only
            s_lo = sb[order[i]]
            nq = _n_quad_for(s_lo) if n_quad is None else int(n_quad)
            nodes = _periodic_nodes(nq)
            side = 2 * int(np.ceil(1.0 + 8.5 * 1.25 * s_lo)) + 3
            max_items = max(1, int(3e6 // (nodes.size**2 * side**2)))  # bound memory per group
            j = i + 1
            while j < nb.size and j - i < max_items and sb[order[j]] <= 1.25 * s_lo and (
                n_quad is not None or _n_quad_for(sb[order[j]]) == nq
            ):
                j += 1
            idx = order[i:j]
            q = np.broadcast_to(nodes, (idx.size, nodes.size))
            v = _crlb_var_x(nb[idx], sb[idx], ssb[idx], q, q, likelihood)
            out[idx] = v.mean(axis=(1, 2))
            i = j
        return _out(np.sqrt(out).reshape(shape))
    x0 = _offset("x0", x0)
    y0 = _offset("y0", y0)
    shape = np.broadcast_shapes(npv.shape, sg.shape, s.shape, x0.shape, y0.shape)
    nb, sb, ssb, xb, yb = (np.broadcast_to(a, shape).ravel() for a in (npv, sg, s, x0, y0))
    # the unbounded grid makes the bound 1-periodic: reduce the offsets to [-1/2, 1/2]
    xb, yb = xb - np.round(xb), yb - np.round(yb)
    out = np.empty(nb.size)
    order = np.argsort(sb)
    side = 2 * int(np.ceil(8.5 * sb.max() + 1.0)) + 5 if nb.size else 1  # |offsets| <= 1/2 now
    chunk = max(1, int(2e6 // side**2))
    for i in range(0, nb.size, chunk):  # loop over memory chunks only
        idx = order[i : i + chunk]
        v = _crlb_var_x(nb[idx], sb[idx], ssb[idx], xb[idx, None], yb[idx, None], likelihood)
        out[idx] = v[:, 0, 0]
    return _out(np.sqrt(out).reshape(shape))


@dataclass(frozen=True)
class Optimum:
    """Result of :func:`optimum_sigma`.

    Attributes
    ----------
    sigma_psf : float
        PSF radius (px) minimising crlb / sigma_psf.
    crlb_px : float
        The bound there, px.
    crlb_normalised : float
        crlb / sigma_psf there (dimensionless; the paper's sigma_n,x in the CR limit).
    """

    sigma_psf: float
    crlb_px: float
    crlb_normalised: float

    def as_dict(self) -> dict:
        return {"sigma_psf": self.sigma_psf, "crlb_px": self.crlb_px, "crlb_normalised": self.crlb_normalised}


def optimum_sigma(
    n_photons,
    read_noise_e,
    *,
    likelihood: str = "gaussian_approx",
    average: bool = True,
    bounds=(0.2, 2.5),
    xtol: float = 1e-4,
):
    """PSF radius minimising the normalised bound crlb/sigma_psf (Table 2 header).

    Parameters
    ----------
    n_photons : float
        Total photoelectrons (e-), > 0.
    read_noise_e : float
        Pixel noise (e-), >= 0.
    likelihood, average
        As for :func:`crlb`.
    bounds : (float, float)
        Search interval for sigma_psf (px).
    xtol : float
        Tolerance on sigma_psf (px).

    Returns
    -------
    Optimum
        sigma_psf, crlb_px and crlb_normalised at the minimum. A coarse scan of
        the interval (vectorised) brackets the global minimum, then bounded
        Brent refines it.

    Examples
    --------
    >>> opt = optimum_sigma(1e3, 10.0)
    >>> round(opt.crlb_normalised, 3), round(opt.sigma_psf, 2)
    (0.055, 0.49)
    """
    from scipy.optimize import minimize_scalar

    for name, v in (("n_photons", n_photons), ("read_noise_e", read_noise_e)):
        if np.ndim(v) != 0:
            raise ParameterError(f"`{name}` must be a single number, got shape {np.shape(v)}")
    check_positive("n_photons", n_photons)
    _noise(read_noise_e)
    lo, hi = float(bounds[0]), float(bounds[1])
    check_positive("bounds", [lo, hi])
    if not hi > lo:
        raise ParameterError(f"`bounds` must be (low, high) with low < high, got {bounds!r}")

    def norm(sg):
        return np.asarray(crlb(n_photons, sg, read_noise_e, average=average, likelihood=likelihood)) / sg

    grid = np.linspace(lo, hi, 24)
    vals = norm(grid)
    k = int(np.argmin(vals))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    res = minimize_scalar(lambda v: float(norm(v)), bounds=(a, b), method="bounded", options={"xatol": xtol})
    sg = float(res.x)
    val = float(res.fun)
    return Optimum(sg, val * sg, val)
