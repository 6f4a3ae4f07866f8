"""Two-dimensional Gaussian regression (Nobach & Honkanen 2005; paper Sec. 5.1)."""

from __future__ import annotations

__all__ = ["GaussRegression"]

import numpy as np

from startrack._validate import check_choice, check_nonnegative
from startrack.centroid._batch import EstimatorBase, prepare
from startrack.flags import Flag

# Least-squares fit of ln I = a0 + a1 u + a2 v + a3 u^2 + a4 u v + a5 v^2 on the 3x3
# neighbourhood u, v in {-1, 0, 1} (u along x): a constant (6, 9) pseudo-inverse.
_U, _V = np.meshgrid([-1.0, 0.0, 1.0], [-1.0, 0.0, 1.0])  # rows: v (y), columns: u (x)
_U, _V = _U.ravel(), _V.ravel()
_DESIGN = np.stack([np.ones(9), _U, _V, _U * _U, _U * _V, _V * _V], axis=1)
_PINV = np.round(np.linalg.pinv(_DESIGN) * 36.0) / 36.0  # (6, 9), exact multiples of 1/36
_OFF_R = np.array([-1, -1, -1, 0, 0, 0, 1, 1, 1])
_OFF_C = np.array([-1, 0, 1, -1, 0, 1, -1, 0, 1])
BORDERS = ("zero", "reflect", "normalized")


class GaussRegression(EstimatorBase):
    """2-D Gaussian regression: Gaussian pre-filter, then a log-quadratic fit around the maximum.

    1. Pre-filter: the ROI is smoothed with a normalised Gaussian kernel of
       standard deviation `filter_sigma` px, cut at `filter_radius` px
       (default 5: an 11x11 kernel, the paper's size), applied separably as
       two products with a (k, k) kernel matrix. The paper filtered the
       whole image before cutting the ROI; a stand-alone ROI has no pixels
       beyond its border, so `border` says what they are:
       "zero" (default): zero (the ROIs are background-subtracted, so this is
       the expected value far from the star; masked pixels count as 0 too);
       "reflect": mirrored (cv2.BORDER_REFLECT, ``fedcba|abcdef|fedcba``);
       "normalized": left out, the kernel renormalised over the pixels that
       exist and are not masked (normalised convolution). All three keep
       mirror symmetry. On noise-free 7x7 ROIs they agree; on 3x3 ROIs
       "reflect" and "normalized" flatten the spot (errors up to 0.3-0.9 px
       at filter_sigma 0.7-1), "zero" less so, and no filter
       (``filter_sigma=0``) is best: use a larger ROI to profit from the filter.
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
    border : {"zero", "reflect", "normalized"}
        Pixels beyond the ROI border (and masked ones) for the filter; see above.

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
    >>> est(1e4 * PixelGaussian(0.8).stamp([0.3], [0.0], 7)).round(2)
    array([[0.3, 0. ]])
    """

    name = "gauss_regression"

    def __init__(self, *, filter_sigma=1.0, filter_radius=5, border="zero"):
        check_nonnegative("filter_sigma", filter_sigma)
        check_nonnegative("filter_radius", filter_radius)
        check_choice("border", border, BORDERS)
        self.filter_sigma = float(filter_sigma)
        self.filter_radius = int(filter_radius)
        self.border = border
        self._settings = {"filter_sigma": self.filter_sigma, "filter_radius": self.filter_radius, "border": border}
        self._kernels = {}

    def _kernel(self, k):
        """(k, k) matrix of the 1-D filter inside the ROI for the chosen border rule."""
        K = self._kernels.get(k)
        if K is None:
            r = self.filter_radius
            if self.filter_sigma > 0:
                t = np.arange(-r, r + 1)
                g = np.exp(-0.5 * (t / self.filter_sigma) ** 2)
                g /= g.sum()
            else:
                t, g = np.array([0]), np.array([1.0])
            K = np.zeros((k, k))
            for a in range(k):  # tiny (k, k) table built once per ROI size
                for tt, gg in zip(t, g):
                    p = a + tt
                    if self.border == "reflect":  # cv2.BORDER_REFLECT: fedcba|abcdef|fedcba
                        period = 2 * k
                        p = p % period
                        p = p if p < k else period - 1 - p
                    elif not 0 <= p < k:
                        continue
                    K[a, p] += gg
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
        if self.border == "normalized" and not good.all():
            G = good.astype(np.float64)
            norm = np.matmul(np.matmul(K, G), K.T)
            with np.errstate(invalid="ignore", divide="ignore"):
                filt = filt / norm
        elif self.border == "normalized":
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
