"""The pixel-integrated Gaussian of the paper (Eq. 4) and the PSF built on it.

:func:`pixel_integrated_gaussian` and :func:`gaussian_profiles` are the one
implementation of the 1-D pixel fractions of a Gaussian (the second is the
batched form the model fits use); :class:`PixelGaussian` is the paper's PSF
(Hechenblaikner, Eq. 4 with the corrected denominators sqrt(2) sigma, erratum 2
in ``docs/paper_notes.md``), shared by the renderer, the estimators and the
theory.
"""

from __future__ import annotations

__all__ = ["pixel_integrated_gaussian", "pixel_integrated_gaussian_deriv", "gaussian_profiles", "PixelGaussian"]

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr, ndtri

from startrack._validate import check_finite, check_odd_roi
from startrack.errors import ParameterError
from startrack.psf.base import PSF, positive_number, stamp_centres

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def _signed_tail(e):
    """(s, upper): s = Phi(e) - [e > 0], formed from the tail Phi(-|e|), and upper = e > 0.

    s is the normal tail beyond |e| with the sign of -e. A difference of Phi is
    then Phi(hi) - Phi(lo) = s_hi - s_lo + ([hi > 0] - [lo > 0]): in both far
    tails it is a difference of two small numbers, so small pixel fractions
    keep full relative precision, at the cost of one ``ndtr`` per edge.
    """
    e = np.asarray(e)
    up = e > 0
    s = np.asarray(ndtr(-np.abs(e)))
    np.negative(s, out=s, where=up)
    return s, up


def _cdf_difference(lo, hi):
    """Phi(hi) - Phi(lo) for lo <= hi, exact to rounding in both far tails."""
    s_lo, up_lo = _signed_tail(lo)
    s_hi, up_hi = _signed_tail(hi)
    return s_hi - s_lo + (up_hi != up_lo)


def pixel_integrated_gaussian(x, x0, sigma):
    """Fraction of a unit 1-D Gaussian falling in the pixel centred at `x`.

    Parameters
    ----------
    x : array_like
        Pixel-centre coordinates, in pixels.
    x0 : array_like
        Centre of the Gaussian, in pixels (broadcast against `x`).
    sigma : float or array_like
        Gaussian standard deviation sigma_g, in pixels, > 0.

    Returns
    -------
    ndarray
        f(x, x0) = 1/2 [erf((x - x0 + 1/2)/(sqrt(2) sigma)) -
        erf((x - x0 - 1/2)/(sqrt(2) sigma))], paper Eq. 4 with pixel length 1
        and the corrected denominator (erratum 2 in ``docs/paper_notes.md``).
        Computed from the tail on the far side so that small values keep full
        relative precision.
    """
    x = np.asarray(x, dtype=float)
    x0 = np.asarray(x0, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    return _cdf_difference((x - x0 - 0.5) / sigma, (x - x0 + 0.5) / sigma)


def pixel_integrated_gaussian_deriv(x, x0, sigma):
    """Derivative of :func:`pixel_integrated_gaussian` with respect to `x0`, per pixel.

    d f / d x0 = -[phi((x - x0 + 1/2)/sigma) - phi((x - x0 - 1/2)/sigma)] / sigma,
    with phi the standard normal density. Units: 1/px.
    """
    x = np.asarray(x, dtype=float)
    x0 = np.asarray(x0, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    lo = (x - x0 - 0.5) / sigma
    hi = (x - x0 + 0.5) / sigma
    return -(np.exp(-0.5 * hi * hi) - np.exp(-0.5 * lo * lo)) * _INV_SQRT_2PI / sigma


def gaussian_profiles(x0, k: int, sigma, *, deriv: bool = True):
    """Pixel-integrated Gaussian profiles along one axis of a k-pixel ROI, for many centres (paper Eq. 4).

    The batched form of :func:`pixel_integrated_gaussian` used by the model
    fits: the k + 1 pixel edges are evaluated once each (one ``ndtr`` per
    edge, not two per pixel), with the same tail precision.

    Parameters
    ----------
    x0 : ndarray of shape (n,)
        Centres as offsets from the ROI centre pixel, in pixels.
    k : int
        ROI size (pixels along the axis).
    sigma : float
        Gaussian standard deviation, in pixels.
    deriv : bool
        Also return the derivative with respect to x0.

    Returns
    -------
    f : ndarray of shape (n, k)
        Fraction of a unit 1-D Gaussian in each pixel.
    df : ndarray of shape (n, k), only if `deriv`
        d f / d x0 = -[phi(e_hi) - phi(e_lo)] / sigma, in 1/px.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    edges = np.arange(k + 1, dtype=np.float64) - (k // 2 + 0.5)
    # edge-major, (k + 1, n), so that every elementwise pass runs over long rows
    e = (edges[:, None] - x0[None, :]) * (1.0 / sigma)
    sgn, up = _signed_tail(e)
    f = sgn[1:] - sgn[:-1]
    f += up[1:] != up[:-1]
    f = f.T.copy()
    if not deriv:
        return f
    np.multiply(e, e, out=e)
    e *= -0.5
    np.exp(e, out=e)
    df = e[:-1] - e[1:]
    df *= _INV_SQRT_2PI / sigma
    return f, df.T.copy()


@dataclass(frozen=True)
class PixelGaussian(PSF):
    """Gaussian PSF of standard deviation `sigma` integrated over unit pixels.

    Parameters
    ----------
    sigma : float
        PSF radius sigma_g in pixels, a single finite number > 0 (the
        paper's sigma_g; FWHM = 2.3548 sigma). A pair is refused
        (ParameterError): this PSF is round.

    Notes
    -----
    The 2-D pixel values are separable, ``I_ij = Np f(x_i, x0) f(y_j, y0)``
    (paper Eq. 31), with f the pixel-integrated Gaussian of Eq. 4 (corrected
    denominators sqrt(2) sigma).

    Examples
    --------
    >>> psf = PixelGaussian(0.6)
    >>> s = psf.stamp([0.0], [0.0], 3)
    >>> s.shape
    (1, 3, 3)
    >>> round(float(s.sum()), 4)   # light inside a 3x3 ROI
    0.9753
    """

    sigma: float

    def __post_init__(self):
        if np.ndim(self.sigma) == 1 and np.size(self.sigma) == 2:
            raise ParameterError(
                f"`sigma` must be a single number > 0 (px), got the pair {self.sigma!r}: PixelGaussian is round; "
                "an elliptical PSF is a (sigma_x, sigma_y) `sigma_psf` of the estimators and the pipeline"
            )
        object.__setattr__(self, "sigma", positive_number("sigma", self.sigma, "px"))

    # -- 1-D -------------------------------------------------------------
    def profile_1d(self, x0, size: int) -> np.ndarray:
        """Pixel fractions along one axis: shape (n, size) for centres `x0` (n,)."""
        size = check_odd_roi("size", size)
        x0 = np.atleast_1d(np.asarray(x0, dtype=float))
        check_finite("x0", x0)
        xi = np.arange(size) - size // 2
        return pixel_integrated_gaussian(xi[None, :], x0.ravel()[:, None], self.sigma)

    def profile_1d_deriv(self, x0, size: int) -> np.ndarray:
        """d profile_1d / d x0, shape (n, size), in 1/px."""
        size = check_odd_roi("size", size)
        x0 = np.atleast_1d(np.asarray(x0, dtype=float))
        check_finite("x0", x0)
        xi = np.arange(size) - size // 2
        return pixel_integrated_gaussian_deriv(xi[None, :], x0.ravel()[:, None], self.sigma)

    # -- 2-D -------------------------------------------------------------
    def stamp(self, x0, y0, size: int) -> np.ndarray:
        x0, y0 = stamp_centres(x0, y0)
        fx = self.profile_1d(x0, size)
        fy = self.profile_1d(y0, size)
        return fy[:, :, None] * fx[:, None, :]

    def stamp_deriv(self, x0, y0, size: int):
        """Stamp and its derivatives with respect to x0 and y0.

        Returns
        -------
        (f, dfdx0, dfdy0) : three ndarrays of shape (n, size, size)
        """
        x0, y0 = stamp_centres(x0, y0)
        fx = self.profile_1d(x0, size)
        fy = self.profile_1d(y0, size)
        dfx = self.profile_1d_deriv(x0, size)
        dfy = self.profile_1d_deriv(y0, size)
        f = fy[:, :, None] * fx[:, None, :]
        return f, fy[:, :, None] * dfx[:, None, :], dfy[:, :, None] * fx[:, None, :]

    def box_fraction(self, size: int, x0=0.0, y0=0.0) -> np.ndarray:
        """Fraction of the light inside a centred ``size x size`` box (array over centres)."""
        return self.stamp(x0, y0, size).sum(axis=(1, 2))

    def stamp_size(self, fraction: float = 1e-6) -> int:
        # Light outside a half-width h along one axis ~ 2 Q(h / sigma); two axes.
        h = float(-ndtri(fraction / 4.0)) * self.sigma + 1.0
        k = 2 * int(np.ceil(h)) + 1
        return max(k, 3)

    def describe(self) -> dict:
        return {"type": "PixelGaussian", "sigma": self.sigma}
