"""A PSF given as an oversampled image, integrated over detector pixels."""

from __future__ import annotations

__all__ = ["ImagePSF"]

import numpy as np

from startrack._validate import check_finite, check_odd_roi, check_positive
from startrack.errors import ParameterError, ShapeError
from startrack.psf.base import PSF, stamp_centres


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
        truncated PSF with wide wings (as :meth:`startrack.psf.Airy.as_image_psf` does).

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
    sampled with oversampling 8 reproduces :class:`~startrack.psf.PixelGaussian` to better
    than 1e-6 of the flux per pixel (tested), sigma 1.2 px with oversampling
    3 to about 5e-6. The light outside the image is
    lost; a stamp covering the whole image sums to 1 within the same
    accuracy.

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> yy, xx = np.mgrid[-40:41, -40:41] / 8.0
    >>> psf = ImagePSF(np.exp(-(xx**2 + yy**2) / 2), oversampling=8)
    >>> ref = PixelGaussian(1.0).stamp([0.3], [-0.2], 5)
    >>> bool(np.abs(psf.stamp([0.3], [-0.2], 5) - ref).max() < 1e-4)
    True
    """

    def __init__(self, image, oversampling: int, *, centre=None, total: float = 1.0):
        from scipy import ndimage  # heavy: loaded on first use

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
        x0, y0 = stamp_centres(x0, y0)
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
        """Smallest odd k whose centred k x k box holds >= 1 - `fraction` of the image's light.

        At most the odd size that covers the whole image.
        """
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
