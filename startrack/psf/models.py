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

__all__ = [
    "PSF", "PixelGaussian", "Airy", "ImagePSF",
    "pixel_integrated_gaussian", "pixel_integrated_gaussian_deriv", "gaussian_profiles",
]

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from startrack._validate import check_finite, check_odd_roi, check_positive

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def _signed_tail(e):
    """(T, upper) with T = Phi(-|e|), the normal tail beyond |e|, and upper = e > 0.

    Phi(e) = T where e <= 0 and 1 - T where e > 0; differences of Phi are then
    formed from tails so that small pixel fractions keep full relative precision.
    """
    return ndtr(-np.abs(e)), e > 0


def _cdf_difference(lo, hi):
    """Phi(hi) - Phi(lo) for lo <= hi, from the tails (exact to rounding in both far tails)."""
    t_lo, up_lo = _signed_tail(lo)
    t_hi, up_hi = _signed_tail(hi)
    # both right of 0: T(lo) - T(hi); both left: T(hi) - T(lo); straddling: 1 - T(hi) - T(lo)
    return np.where(up_lo, t_lo - t_hi, np.where(up_hi, 1.0 - t_hi - t_lo, t_hi - t_lo))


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
    t, up = _signed_tail(e)
    t_lo, t_hi, up_lo, up_hi = t[:-1], t[1:], up[:-1], up[1:]
    f = np.where(up_lo, t_lo - t_hi, np.where(up_hi, 1.0 - t_hi - t_lo, t_hi - t_lo)).T.copy()
    if not deriv:
        return f
    np.multiply(e, e, out=e)
    e *= -0.5
    np.exp(e, out=e)
    df = e[:-1] - e[1:]
    df *= _INV_SQRT_2PI / sigma
    return f, df.T.copy()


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


# ---------------------------------------------------------------------------
# Airy (diffraction-limited circular aperture)
# ---------------------------------------------------------------------------
def _gauss_legendre_unit(n: int):
    """Gauss-Legendre nodes on [-1/2, 1/2] and weights summing to 1."""
    t, w = np.polynomial.legendre.leggauss(int(n))
    return t / 2.0, w / 2.0


def _chunks(n: int, per_item: int, budget: int = 4_000_000):
    """Slices over n items so that each chunk holds about `budget` array elements."""
    step = max(1, budget // max(per_item, 1))
    return [slice(i, min(i + step, n)) for i in range(0, n, step)]


@dataclass(frozen=True)
class Airy(PSF):
    """Diffraction pattern of an unobstructed circular aperture, integrated over square pixels.

    Parameters
    ----------
    wavelength_um : float
        Wavelength lambda, micrometres (monochromatic), > 0.
    f_number : float
        Working f-number N of the optics, > 0.
    pixel_pitch_um : float
        Pixel pitch p, micrometres, > 0.
    samples : int, optional
        Gauss-Legendre nodes per pixel and axis for the pixel integration.
        Default: ``max(6, ceil(6 / w))`` capped at 32, with w = lambda N / p
        the Airy scale in pixels (about six nodes per ring period).

    Notes
    -----
    Intensity per unit area (px^-2), normalised to a unit total:
    p(r) = pi / (4 w^2) [2 J1(v) / v]^2 with v = pi r / w, r in pixels. The
    first dark ring is at r = 1.2197 w; the FWHM is 1.029 w; the best
    Gaussian has sigma ~ 0.42 w.

    Encircled energy (Born & Wolf, 8.5.2): EE(r) = 1 - J0(v)^2 - J1(v)^2
    (:meth:`encircled_energy`); the tail falls only as 1 - EE ~ 2 / (pi v),
    so no practical stamp holds all the light. A k x k stamp centred on the
    star holds the ensquared energy (:meth:`ensquared_energy`), computed
    independently of the stamps as (4/pi) int_0^{pi/4} EE(k / (2 cos t)) dt.
    The renderer keeps only the light inside the stamp, and its truth table
    says how much that was.

    Accuracy: the pixel integral uses Gauss-Legendre quadrature per pixel and
    axis; with the default nodes the stamp values agree with a quadrature
    of twice the nodes to better than 1e-6 of the total flux (tested).

    Examples
    --------
    >>> psf = Airy(wavelength_um=0.55, f_number=8.0, pixel_pitch_um=5.0)
    >>> round(psf.scale_px, 3)
    0.88
    >>> s = psf.stamp([0.0], [0.0], 9)
    >>> abs(float(s.sum()) - psf.ensquared_energy(9)) < 1e-5
    True
    """

    wavelength_um: float
    f_number: float
    pixel_pitch_um: float
    samples: int | None = None

    def __post_init__(self):
        check_positive("wavelength_um", self.wavelength_um)
        check_positive("f_number", self.f_number)
        check_positive("pixel_pitch_um", self.pixel_pitch_um)
        for name in ("wavelength_um", "f_number", "pixel_pitch_um"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.samples is None:
            s = int(min(32, max(6, np.ceil(6.0 / self.scale_px))))
        else:
            s = self.samples
            if not (isinstance(s, (int, np.integer)) and 1 <= s <= 256):
                from startrack.errors import ParameterError

                raise ParameterError(f"`samples` must be an integer from 1 to 256, got {s!r}")
        object.__setattr__(self, "samples", int(s))

    @property
    def scale_px(self) -> float:
        """Airy scale w = lambda N / pitch, pixels (first dark ring at 1.2197 w)."""
        return self.wavelength_um * self.f_number / self.pixel_pitch_um

    @property
    def first_zero_px(self) -> float:
        """Radius of the first dark ring, pixels."""
        return 1.2196698912665045 * self.scale_px

    def intensity(self, r) -> np.ndarray:
        """Intensity per unit area (px^-2) at radius `r` (px), normalised to unit total."""
        from scipy.special import j1

        w = self.scale_px
        v = np.pi * np.asarray(r, dtype=float) / w
        small = v < 1e-6
        vs = np.where(small, 1.0, v)
        a = np.where(small, 1.0 - v * v / 8.0, 2.0 * j1(vs) / vs)
        return a * a * (np.pi / (4.0 * w * w))

    def encircled_energy(self, radius_px) -> np.ndarray:
        """Fraction of the light within `radius_px` of the centre: 1 - J0(v)^2 - J1(v)^2, v = pi r / w."""
        from scipy.special import j0, j1

        v = np.pi * np.asarray(radius_px, dtype=float) / self.scale_px
        return 1.0 - j0(v) ** 2 - j1(v) ** 2

    def ensquared_energy(self, size) -> float:
        """Fraction of the light inside a centred square of side `size` px (any size > 0, not only odd)."""
        from scipy.integrate import quad

        check_positive("size", size)
        h = float(size) / 2.0
        # quad over the angle; the integrand oscillates with the rings: give it room
        val, _ = quad(lambda t: float(self.encircled_energy(h / np.cos(t))), 0.0, np.pi / 4, limit=400,
                      epsabs=1e-12, epsrel=1e-12)
        return 4.0 / np.pi * val

    def stamp_size(self, fraction: float = 1e-2) -> int:
        """Smallest odd k whose inscribed circle (radius k/2) holds >= 1 - `fraction` of the light.

        The default fraction is 1e-2, not the 1e-6 of the Gaussian: the Airy
        tail (1 - EE ~ 2 / (pi^2 r / w)) would need a stamp of about 6e5 w for
        1e-6. The ensquared energy of the stamp is a little larger.
        """
        check_positive("fraction", fraction)
        w = self.scale_px
        r_guess = 2.0 / (np.pi * fraction) * w / np.pi  # asymptotic radius
        r = np.arange(0.5, max(4.0, 2.0 * r_guess) + 1.0, 0.5)
        out = np.flatnonzero(1.0 - self.encircled_energy(r) > fraction)
        rmin = r[out[-1] + 1] if out.size else 0.5
        k = 2 * int(np.ceil(rmin - 0.5)) + 1  # k / 2 >= rmin
        if k / 2.0 < rmin:
            k += 2
        return max(k, 3)

    def stamp(self, x0, y0, size: int) -> np.ndarray:
        size = check_odd_roi("size", size)
        x0, y0 = _centres(x0, y0)
        t, wt = _gauss_legendre_unit(self.samples)
        s = self.samples
        i = np.arange(size) - size // 2
        out = np.empty((x0.size, size, size))
        # vectorised over stars in chunks of about 4e6 quadrature points (memory bound)
        for sl in _chunks(x0.size, size * size * s * s):
            dx = i[None, :, None] + t[None, None, :] - x0[sl, None, None]  # (m, k, s)
            dy = i[None, :, None] + t[None, None, :] - y0[sl, None, None]
            r = np.sqrt(dy[:, :, None, :, None] ** 2 + dx[:, None, :, None, :] ** 2)  # (m, k, k, s, s)
            val = self.intensity(r)
            out[sl] = np.einsum("mjiqp,q,p->mji", val, wt, wt)
        return out

    def as_image_psf(self, oversampling: int | None = None, size: int | None = None) -> ImagePSF:
        """A fast tabulated version: an :class:`ImagePSF` of this Airy pattern.

        The intensity is band-limited (optical cutoff 1 / w cycles per pixel),
        so point samples at spacing 1 / `oversampling` with ``oversampling >
        2 / w`` determine it; ImagePSF then integrates over pixels exactly (in
        Fourier space) and interpolates with cubic splines. The image covers a
        ``size x size`` pixel square (default ``stamp_size() + 4``) and carries
        the ensquared energy of that square, so stamps keep the right flux.

        Parameters
        ----------
        oversampling : int, optional
            Default ``max(16, ceil(12 / w))``, capped at 64 (the cubic-spline
            interpolation, not the sampling theorem, sets it).
        size : int, optional
            Side of the tabulated square, pixels (odd).

        Notes
        -----
        Stamps agree with :meth:`stamp` to about 1e-5 of the flux per pixel at
        the defaults (tested, < 3e-5), and their sums to about 1e-5; they cost
        about the same as a PixelGaussian's (tens of times less than
        :meth:`stamp`).
        """
        w = self.scale_px
        o = int(min(64, max(16, np.ceil(12.0 / w)))) if oversampling is None else int(oversampling)
        size = self.stamp_size() + 4 if size is None else check_odd_roi("size", size)
        n = size * o  # samples cover [-size/2, size/2] px
        g = (np.arange(n + 1) - n / 2.0) / o
        r = np.hypot(g[None, :], g[:, None])
        img = self.intensity(r)
        return ImagePSF(img, o, total=self.ensquared_energy(size))

    def describe(self) -> dict:
        return {
            "type": "Airy",
            "wavelength_um": self.wavelength_um,
            "f_number": self.f_number,
            "pixel_pitch_um": self.pixel_pitch_um,
            "samples": self.samples,
        }


# ---------------------------------------------------------------------------
# PSF from an oversampled image
# ---------------------------------------------------------------------------
class ImagePSF(PSF):
    """A PSF given as an oversampled image, integrated over detector pixels.

    Parameters
    ----------
    image : array_like of shape (M, N)
        Point samples of the PSF intensity on a grid of spacing
        1 / `oversampling` detector pixels, any positive scale (it is
        normalised to a unit sum). Negative values are an error.
    oversampling : int
        Samples per detector pixel along each axis, >= 1.
    centre : (float, float), optional
        (x, y) position of the PSF centre in `image` sample coordinates
        (column, row); default the image centre ((N - 1)/2, (M - 1)/2).
    total : float, optional
        Fraction of the star's light that the image holds, in (0, 1]; default
        1 (the image is normalised to this sum). Use it when the image is a
        truncated PSF with wide wings (as :meth:`Airy.as_image_psf` does).

    Notes
    -----
    Pixel integration: the normalised samples are convolved with a box of
    exactly one detector pixel, as a product with sinc(u) sinc(v) in Fourier
    space (u, v in cycles per detector pixel; exact for an image that is
    band-limited within its sampling, i.e. Nyquist-sampled), which gives the
    fraction of the light in a pixel centred at each sample. A stamp for any sub-pixel centre
    interpolates this pixel-integrated map with a cubic B-spline
    (``scipy.ndimage.map_coordinates``, zero outside the image); negative
    interpolation ringing is clipped to 0. Accuracy: a Gaussian of sigma 1 px
    sampled with oversampling 8 reproduces :class:`PixelGaussian` to better
    than 1e-6 of the flux per pixel (tested), sigma 1.2 px with oversampling
    3 to about 5e-6. The light outside the image is
    lost; a stamp covering the whole image sums to 1 within the same
    accuracy.

    Examples
    --------
    >>> yy, xx = np.mgrid[-40:41, -40:41] / 8.0
    >>> psf = ImagePSF(np.exp(-(xx**2 + yy**2) / 2), oversampling=8)
    >>> ref = PixelGaussian(1.0).stamp([0.3], [-0.2], 5)
    >>> bool(np.abs(psf.stamp([0.3], [-0.2], 5) - ref).max() < 1e-4)
    True
    """

    def __init__(self, image, oversampling: int, *, centre=None, total: float = 1.0):
        from scipy import ndimage

        from startrack.errors import ParameterError, ShapeError

        img = np.array(image, dtype=float)
        if img.ndim != 2 or min(img.shape) < 2:
            raise ShapeError(f"`image` must be a 2-D array of at least 2 x 2 samples, got shape {img.shape}")
        check_finite("image", img)
        if img.min() < 0 or img.sum() <= 0:
            raise ParameterError("`image` must be >= 0 everywhere with a positive sum")
        if not (isinstance(oversampling, (int, np.integer)) and oversampling >= 1):
            raise ParameterError(f"`oversampling` must be an integer >= 1, got {oversampling!r}")
        o = int(oversampling)
        m, n = img.shape
        if centre is None:
            cx, cy = (n - 1) / 2.0, (m - 1) / 2.0
        else:
            cx, cy = (float(v) for v in centre)
            check_finite("centre", [cx, cy])
        check_positive("total", total)
        if total > 1:
            raise ParameterError(f"`total` must be in (0, 1], got {total!r}")
        self.total = float(total)
        img = img * (self.total / img.sum())
        pad = 2 * o + 4
        img = np.pad(img, pad)
        # box of one detector pixel, applied in Fourier space: multiply by sinc(u) sinc(v), u and v
        # in cycles per detector pixel (exact for an image band-limited within its sampling)
        fy = np.fft.fftfreq(img.shape[0]) * o
        fx = np.fft.rfftfreq(img.shape[1]) * o
        spec = np.fft.rfft2(img) * np.sinc(fy)[:, None] * np.sinc(fx)[None, :]
        pix = np.fft.irfft2(spec, s=img.shape) * (o * o)
        self._coef = ndimage.spline_filter(pix, order=3, mode="grid-constant")
        self._image = np.array(image, dtype=float)
        self._image.setflags(write=False)
        self.oversampling = o
        self.centre = (cx + pad, cy + pad)  # in padded sample coordinates
        self._user_centre = (cx, cy)
        self._extent_px = (max(m, n) + 1) / o

    @property
    def image(self) -> np.ndarray:
        """The PSF image as given (read-only)."""
        return self._image

    def stamp(self, x0, y0, size: int) -> np.ndarray:
        from scipy import ndimage

        size = check_odd_roi("size", size)
        x0, y0 = _centres(x0, y0)
        o = self.oversampling
        i = np.arange(size) - size // 2
        cx, cy = self.centre
        cols = cx + o * (i[None, :] - x0[:, None])  # (n, k) sample column of each pixel centre
        rows = cy + o * (i[None, :] - y0[:, None])
        rr = np.broadcast_to(rows[:, :, None], (x0.size, size, size))
        cc = np.broadcast_to(cols[:, None, :], (x0.size, size, size))
        vals = ndimage.map_coordinates(
            self._coef, [rr.ravel(), cc.ravel()], order=3, mode="grid-constant", cval=0.0, prefilter=False
        )
        return np.clip(vals.reshape(x0.size, size, size), 0.0, None)

    def stamp_size(self, fraction: float = 1e-6) -> int:
        """Smallest odd k whose centred k x k box holds >= 1 - `fraction` of the image's light (at most the whole image)."""
        check_positive("fraction", fraction)
        kmax = 2 * int(np.ceil(self._extent_px / 2.0)) + 1
        for k in range(3, kmax + 1, 2):
            if self.stamp([0.0], [0.0], k).sum() >= self.total * (1.0 - fraction):
                return k
        return kmax

    def describe(self) -> dict:
        d = {"type": "ImagePSF", "oversampling": self.oversampling, "centre": list(self._user_centre),
             "total": self.total, "image_shape": list(self._image.shape)}
        if self._image.size <= 10_000:
            d["image"] = self._image.tolist()
        return d

    def __repr__(self):
        return f"ImagePSF(image shape {self._image.shape}, oversampling={self.oversampling})"
