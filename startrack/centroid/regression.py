"""Two-dimensional Gaussian regression (Nobach & Honkanen 2005; paper Sec. 5.1)."""

from __future__ import annotations

__all__ = ["GaussRegression"]

import numpy as np

from ..errors import check_nonnegative
from ..flags import Flag
from ._batch import EstimatorBase, prepare

# Least-squares fit of ln I = a0 + a1 u + a2 v + a3 u^2 + a4 u v + a5 v^2 on the 3x3
# neighbourhood u, v in {-1, 0, 1} (u along x): a constant (6, 9) pseudo-inverse.
_U, _V = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])  # rows: v (y), columns: u (x)
_U, _V = _U.ravel(), _V.ravel()
_DESIGN = np.stack([np.ones(9), _U, _V, _U * _U, _U * _V, _V * _V], axis=1)
_PINV = np.linalg.pinv(_DESIGN)  # (6, 9)
_OFF_R = np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1])
_OFF_C = np.array([-1, 0, 1, -1, 0, 1, -1, 0, 1])


class GaussRegression(EstimatorBase):
    """2-D Gaussian regression: Gaussian pre-filter, then a log-quadratic fit around the maximum.

    1. Pre-filter: the ROI is smoothed with a Gaussian of standard deviation
       `filter_sigma` px by *normalised convolution* inside the ROI,
       (K * (I m)) / (K * m) with m the mask of kept pixels, applied separably
       along rows and columns. Pixels outside the ROI are never used: at the
       ROI border the kernel is renormalised over the pixels that exist (this
       also fills masked pixels). The paper filtered the whole image with an
       11x11 kernel before cutting the ROI; on a stand-alone ROI there is no
       image beyond its border, and the normalised convolution is the
       symmetric (mirror-preserving) choice. The kernel is cut at
       `filter_radius` px (default 5, i.e. 11x11 as in the paper).
    2. The maximum pixel of the filtered ROI is found; its 3x3 neighbourhood
       (moved inwards to stay inside the ROI when the maximum is on the border)
       gives nine values whose logarithms are fitted, by linear least squares,
       with the six-parameter quadratic a0 + a1 u + a2 v + a3 u^2 + a4 uv +
       a5 v^2 (Nobach & Honkanen 2005, with the cross term so that elliptical
       and tilted spots work).
    3. The centre is the vertex of the quadratic: solve
       [[2 a3, a4], [a4, 2 a5]] (dx, dy) = -(a1, a2).

    Parameters
    ----------
    filter_sigma : float
        Pre-filter width in pixels (>= 0; 0 disables the filter). Default 1.0.
    filter_radius : int
        Kernel half-size in pixels (default 5: an 11x11 kernel).

    Notes
    -----
    Vectorised: the filter is two matrix products with a constant (k, k)
    kernel matrix, the fit one product with the constant (6, 9)
    pseudo-inverse. Filtered values <= 0 are floored at 1e-6 of the
    neighbourhood maximum before the logarithm. A quadratic that has no
    maximum (det <= 0 or a3 >= 0) gives a NaN row flagged FIT_FAILED.

    References
    ----------
    H. Nobach and M. Honkanen, Exp. Fluids 38, 511-515 (2005).

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> est = GaussRegression()
    >>> est(1e4 * PixelGaussian(0.8).stamp([0.0], [0.0], 5))
    array([[0., 0.]])
    """

    name = "gauss_regression"

    def __init__(self, *, filter_sigma=1.0, filter_radius=5):
        check_nonnegative("filter_sigma", filter_sigma)
        check_nonnegative("filter_radius", filter_radius)
        self.filter_sigma = float(filter_sigma)
        self.filter_radius = int(filter_radius)
        self._settings = {"filter_sigma": self.filter_sigma, "filter_radius": self.filter_radius}
        self._kernels = {}

    def _kernel(self, k):
        K = self._kernels.get(k)
        if K is None:
            d = np.arange(k)[:, None] - np.arange(k)[None, :]
            if self.filter_sigma > 0:
                K = np.exp(-0.5 * (d / self.filter_sigma) ** 2)
                K[np.abs(d) > self.filter_radius] = 0.0
            else:
                K = np.eye(k)
            self._kernels[k] = K
        return K

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        data, good, flags = prepare(rois, mask)
        n, k, _ = data.shape
        dtype = data.dtype
        if n == 0:
            return np.zeros((0, 2), dtype=dtype), flags
        K = self._kernel(k)
        D = data.astype(np.float64, copy=False)
        # separable filter: rows (along x) then columns (along y)
        filt = np.matmul(np.matmul(K, D), K.T)
        if not good.all():
            G = good.astype(np.float64)
            norm = np.matmul(np.matmul(K, G), K.T)
            with np.errstate(invalid="ignore", divide="ignore"):
                filt = filt / norm
        else:
            s = K.sum(axis=1)
            filt = filt / (s[:, None] * s[None, :])
        flat = filt.reshape(n, k * k)
        imax = np.argmax(np.where(np.isfinite(flat), flat, -np.inf), axis=1)
        r = np.clip(imax // k, 1, k - 2)
        c = np.clip(imax % k, 1, k - 2)
        idx = (r[:, None] + _OFF_R[None, :]) * k + (c[:, None] + _OFF_C[None, :])
        vals = np.take_along_axis(flat, idx, axis=1)  # (n, 9)
        vmax = vals.max(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            lv = np.log(np.maximum(vals, 1e-6 * vmax[:, None]))
            a = lv @ _PINV.T  # (n, 6)
            a1, a2, a3, a4, a5 = a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5]
            det = 4.0 * a3 * a5 - a4 * a4
            dx = (a4 * a2 - 2.0 * a5 * a1) / det
            dy = (a4 * a1 - 2.0 * a3 * a2) / det
        xy = np.stack([c - k // 2 + dx, r - k // 2 + dy], axis=1)
        already = (flags & int(Flag.ALL_MASKED)) != 0
        nonpos = ~(vmax > 0) & ~already
        failed = ~((det > 0) & (a3 < 0)) & ~nonpos & ~already | ~np.isfinite(xy).all(axis=1) & ~nonpos & ~already
        flags[nonpos] |= int(Flag.NONPOSITIVE_SUM)
        flags[failed] |= int(Flag.FIT_FAILED)
        with np.errstate(invalid="ignore"):
            left = (np.abs(xy) > k / 2).any(axis=1) & ~failed & ~nonpos & ~already
        flags[left] |= int(Flag.LEFT_ROI)
        xy[already | nonpos | failed | left] = np.nan
        return xy.astype(dtype, copy=False), flags
