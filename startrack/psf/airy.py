"""The Airy pattern of an unobstructed circular aperture, integrated over square pixels."""

from __future__ import annotations

__all__ = ["Airy"]

from dataclasses import dataclass

import numpy as np
from scipy.special import j0, j1

from startrack._validate import check_odd_roi, check_positive
from startrack.errors import ParameterError
from startrack.psf.base import PSF, positive_number, stamp_centres
from startrack.psf.image import ImagePSF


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
        for name, unit in (("wavelength_um", "um"), ("f_number", ""), ("pixel_pitch_um", "um")):
            object.__setattr__(self, name, positive_number(name, getattr(self, name), unit))
        if self.samples is None:
            s = int(min(32, max(6, np.ceil(6.0 / self.scale_px))))
        else:
            s = self.samples
            if not (isinstance(s, (int, np.integer)) and 1 <= s <= 256):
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
        w = self.scale_px
        v = np.pi * np.asarray(r, dtype=float) / w
        small = v < 1e-6
        vs = np.where(small, 1.0, v)
        a = np.where(small, 1.0 - v * v / 8.0, 2.0 * j1(vs) / vs)
        return a * a * (np.pi / (4.0 * w * w))

    def encircled_energy(self, radius_px) -> np.ndarray:
        """Fraction of the light within `radius_px` of the centre: 1 - J0(v)^2 - J1(v)^2, v = pi r / w."""
        v = np.pi * np.asarray(radius_px, dtype=float) / self.scale_px
        return 1.0 - j0(v) ** 2 - j1(v) ** 2

    def ensquared_energy(self, size) -> float:
        """Fraction of the light inside a centred square of side `size` px (any size > 0, not only odd)."""
        from scipy.integrate import quad  # heavy (about 0.15 s): loaded on first use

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
        x0, y0 = stamp_centres(x0, y0)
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
