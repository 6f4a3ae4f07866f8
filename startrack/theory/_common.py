"""Shared pieces of the theory modules: argument checks, the x0 quadrature and the noise-free CoG.

Private to :mod:`startrack.theory`; the conventions (pixel length 1, ROI
centred on pixel 0, x errors in px) are those of the package docstring.
"""

from __future__ import annotations

__all__ = [
    "SQRT2",
    "as_sigma",
    "as_roi",
    "as_photons",
    "as_noise",
    "as_offset",
    "to_output",
    "erf_half",
    "uniform_mean_even",
    "cog_moments",
    "delta_tot",
    "flu_slope",
]

from functools import lru_cache

import numpy as np
from scipy.special import erf

from startrack._validate import check_finite, check_nonnegative, check_odd_roi, check_positive
from startrack.errors import ParameterError
from startrack.psf import pixel_integrated_gaussian, pixel_integrated_gaussian_deriv

SQRT2 = np.sqrt(2.0)


# ---------------------------------------------------------------------------
# argument checks: validate, then return float arrays (broadcasting is left to numpy)
# ---------------------------------------------------------------------------
def as_sigma(sigma_psf):
    """`sigma_psf` (px) checked > 0, as a float array."""
    check_positive("sigma_psf", sigma_psf)
    return np.asarray(sigma_psf, dtype=float)


def as_roi(roi):
    """`roi` checked to be a single odd integer >= 1, as an int."""
    if np.ndim(roi) != 0:
        raise ParameterError(f"`roi` must be a single odd integer >= 1, got {roi!r}")
    return check_odd_roi("roi", roi, minimum=1)


def as_photons(n_photons):
    """`n_photons` (e-) checked >= 0, as a float array."""
    check_nonnegative("n_photons", n_photons)
    return np.asarray(n_photons, dtype=float)


def as_noise(read_noise_e):
    """`read_noise_e` (e-) checked >= 0, as a float array."""
    check_nonnegative("read_noise_e", read_noise_e)
    return np.asarray(read_noise_e, dtype=float)


def as_offset(name, x0):
    """An offset `x0` (px) checked finite, as a float array; `name` is used in the error message."""
    check_finite(name, x0)
    return np.asarray(x0, dtype=float)


def to_output(a):
    """0-d arrays become Python floats; others stay arrays."""
    a = np.asarray(a, dtype=float)
    return float(a) if a.ndim == 0 else a


def erf_half(sg, ns):
    """E = erf(Ns / (2 sqrt(2) sg)): fraction of a 1-D Gaussian inside the ROI (centred)."""
    return erf(ns / (2.0 * SQRT2 * sg))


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


def uniform_mean_even(fun, sg):
    """Mean over x0 uniform in [-1/2, 1/2] of an even function fun(x0, sg).

    fun gets x0 of shape (q,) broadcast as (..., q) against sg[..., None].
    """
    nodes, weights = _gl_half()
    vals = fun(nodes, sg[..., None])
    return 2.0 * np.sum(vals * weights, axis=-1)


# ---------------------------------------------------------------------------
# the noise-free CoG of a pixel-integrated Gaussian (paper Eqs. 24 and 27)
# ---------------------------------------------------------------------------
def cog_moments(x0, sg, ns, deriv=False):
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


def delta_tot(x0, sg, ns):
    """delta_tot(x0) = S1 / S0 - x0, the exact systematic error of Eq. 24 (px); NaN where S0 = 0."""
    s0, s1 = cog_moments(x0, sg, ns)
    with np.errstate(invalid="ignore", divide="ignore"):
        return s1 / s0 - x0


def flu_slope(x0, sg, ns):
    """d f_lu / d x0 = d (S1/S0) / d x0 (dimensionless), f_lu = x0 + delta_tot of Eq. 27."""
    s0, s1, d0, d1 = cog_moments(x0, sg, ns, deriv=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (d1 * s0 - s1 * d0) / (s0 * s0)
