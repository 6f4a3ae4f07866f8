"""Point-spread functions integrated over square pixels.

Every PSF here is immutable and answers one question: what fraction of a
star's light falls into each pixel of a ``k x k`` stamp, for any sub-pixel
centre, for many centres at once. Pixels have length 1; pixel centres are at
integer coordinates; a stamp's centre pixel is index ``k // 2`` and the
centre ``(x0, y0)`` is given as the offset from it, in pixels.

`PixelGaussian` is the paper's model (Hechenblaikner, Eq. 4 with the
corrected denominators sqrt(2) sigma, see ``shared/paper/NOTES.md``) and the
PSF shared by the renderer, the estimators and the theory.
"""

from __future__ import annotations

__all__ = ["PSF", "PixelGaussian", "pixel_integrated_gaussian", "pixel_integrated_gaussian_deriv"]

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from .errors import check_finite, check_odd_roi, check_positive

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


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
        and the corrected denominator. Computed from the tail on the far side
        so that small values keep full relative precision.
    """
    x = np.asarray(x, dtype=float)
    x0 = np.asarray(x0, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    lo = (x - x0 - 0.5) / sigma
    hi = (x - x0 + 0.5) / sigma
    right = lo > 0  # both edges right of the centre: use the upper tail
    return np.where(right, ndtr(-lo) - ndtr(-hi), ndtr(hi) - ndtr(lo))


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


def _centres(x0, y0):
    x0 = np.atleast_1d(np.asarray(x0, dtype=float))
    y0 = np.atleast_1d(np.asarray(y0, dtype=float))
    check_finite("x0", x0)
    check_finite("y0", y0)
    x0, y0 = np.broadcast_arrays(x0, y0)
    return x0.ravel(), y0.ravel()


class PSF:
    """Interface of a pixel-integrated PSF.

    Subclasses implement :meth:`stamp` and :meth:`describe`; they are immutable.
    """

    def stamp(self, x0, y0, size: int) -> np.ndarray:
        """Fractions of the total flux per pixel of a ``size x size`` stamp.

        Parameters
        ----------
        x0, y0 : array_like of shape (n,)
            Star centres as offsets from the stamp's centre pixel, in pixels.
        size : int
            Odd stamp size k.

        Returns
        -------
        ndarray of shape (n, k, k)
            ``out[m, j, i]`` is the fraction of star m's light in the pixel at
            row j, column i (y, x index order of an image).
        """
        raise NotImplementedError

    def describe(self) -> dict:
        """JSON-serialisable description: ``{"type": ..., parameters...}``."""
        raise NotImplementedError

    def stamp_size(self, fraction: float = 1e-6) -> int:
        """Odd stamp size that leaves at most about `fraction` of the light outside."""
        raise NotImplementedError


@dataclass(frozen=True)
class PixelGaussian(PSF):
    """Gaussian PSF of standard deviation `sigma` integrated over unit pixels.

    Parameters
    ----------
    sigma : float
        PSF radius sigma_g in pixels, > 0 (the paper's sigma_g; FWHM =
        2.3548 sigma).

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
        check_positive("sigma", self.sigma)
        object.__setattr__(self, "sigma", float(self.sigma))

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
        x0, y0 = _centres(x0, y0)
        fx = self.profile_1d(x0, size)
        fy = self.profile_1d(y0, size)
        return fy[:, :, None] * fx[:, None, :]

    def stamp_deriv(self, x0, y0, size: int):
        """Stamp and its derivatives with respect to x0 and y0.

        Returns
        -------
        (f, dfdx0, dfdy0) : three ndarrays of shape (n, size, size)
        """
        x0, y0 = _centres(x0, y0)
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
        from scipy.special import ndtri

        h = float(-ndtri(fraction / 4.0)) * self.sigma + 1.0
        k = 2 * int(np.ceil(h)) + 1
        return max(k, 3)

    def describe(self) -> dict:
        return {"type": "PixelGaussian", "sigma": self.sigma}
