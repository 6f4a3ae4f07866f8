"""Iteratively weighted centre of gravity (Baker & Moallem 2007; paper Sec. 5.1)."""

from __future__ import annotations

__all__ = ["IWCog"]

import numpy as np

from ..errors import ParameterError, check_choice, check_positive
from ..flags import Flag
from ._batch import EstimatorBase, gauss_profiles, pixel_coords, prepare
from .cog import _weighted_cog


class IWCog(EstimatorBase):
    """Iteratively weighted CoG (IWCoG).

    The ROI is multiplied by a weight centred on the current estimate and its
    CoG becomes the next estimate, X_c^(m+1) = sum x_i w_ij I_ij / sum w_ij I_ij,
    starting from the plain CoG (Eq. 32), until the estimate moves by less than
    `tol` (Baker & Moallem 2007; paper Sec. 5.1).

    Parameters
    ----------
    sigma_psf : float, optional
        PSF radius sigma_g in pixels; the default weight radius.
    sigma_w : float, optional
        Radius of the weight, in pixels (> 0). Default `sigma_psf`; the paper
        finds sqrt(2) sigma_psf better at high photon numbers (Fig. 7).
    weight : {"pixel", "gauss"}
        "pixel" (default; the paper's Table 2 choice): the pixel-broadened
        Gaussian of Eq. 31, w_ij = f(x_i, xc; sigma_w) f(y_j, yc; sigma_w).
        "gauss": the sampled Gaussian of Eq. 1,
        w_ij = exp(-[(x_i - xc)^2 + (y_j - yc)^2] / (2 sigma_w^2)).
    tol : float
        Convergence tolerance on the change of x and y per iteration, in
        pixels (> 0). Default 1e-5.
    max_iter : int
        Iteration limit (>= 1). Default 100. A row that has not converged is
        NaN and flagged NOT_CONVERGED.

    Notes
    -----
    Vectorised over the batch: every iteration updates only the rows still
    moving (converged rows stop changing), on a shrinking copy of the batch.
    The weight is separable, so each iteration is one contraction of the
    (n, k, k) batch with the (n, k) y-weight. For a weight equal to the PSF
    the fixed-point iteration contracts the error by about
    sigma_g^2 / (sigma_g^2 + sigma_w^2) per step (one half for sigma_w =
    sigma_g), so ~10-15 iterations reach 1e-5 px.

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> est = IWCog(sigma_psf=0.8)
    >>> est(1e4 * PixelGaussian(0.8).stamp([0.0], [0.0], 7))
    array([[0., 0.]])
    """

    name = "iwcog"

    def __init__(self, *, sigma_psf=None, sigma_w=None, weight="pixel", tol=1e-5, max_iter=100):
        if sigma_w is None:
            if sigma_psf is None:
                raise ParameterError("`sigma_psf` (or `sigma_w`) is required, got None")
            check_positive("sigma_psf", sigma_psf)
            sigma_w = sigma_psf
        check_positive("sigma_w", sigma_w)
        if sigma_psf is not None:
            check_positive("sigma_psf", sigma_psf)
        check_choice("weight", weight, ("pixel", "gauss"))
        check_positive("tol", tol)
        if int(max_iter) != max_iter or max_iter < 1:
            raise ParameterError(f"`max_iter` must be an integer >= 1, got {max_iter!r}")
        self.sigma_w = float(sigma_w)
        self.weight = weight
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self._settings = {"sigma_w": self.sigma_w, "weight": weight, "tol": self.tol, "max_iter": self.max_iter}

    def _weights(self, xc, k):
        if self.weight == "pixel":
            return gauss_profiles(xc, k, self.sigma_w, deriv=False)
        d = pixel_coords(k)[None, :] - xc[:, None]
        return np.exp(d * d * (-0.5 / self.sigma_w**2))

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        data, good, flags = prepare(rois, mask)
        xy0, flags = _weighted_cog(data, flags)
        n, k, _ = data.shape
        dtype = data.dtype
        xy = xy0.astype(np.float64)
        if n == 0:
            return xy0, flags
        c = pixel_coords(k)
        # [I | I * y_j] side by side: one contraction with the y-weight gives both sums.
        act = np.flatnonzero(np.isfinite(xy[:, 0]))
        A = np.concatenate([data[act], data[act] * c[None, :, None].astype(dtype)], axis=2).astype(np.float64)
        x = xy[act, 0].copy()
        y = xy[act, 1].copy()
        failed = np.zeros(n, dtype=bool)
        for _ in range(self.max_iter):
            if act.size == 0:
                break
            wx = self._weights(x, k)
            wy = self._weights(y, k)
            u = np.einsum("nj,nji->ni", wy, A)  # (na, 2k)
            uw = u[:, :k] * wx
            den = uw.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                xn = uw @ c / den
                yn = (u[:, k:] * wx).sum(axis=1) / den
            bad = ~(den > 0) | ~np.isfinite(xn) | ~np.isfinite(yn)
            step = np.maximum(np.abs(xn - x), np.abs(yn - y))
            done = (step < self.tol) | bad
            xy[act, 0] = xn
            xy[act, 1] = yn
            failed[act[bad]] = True
            keep = ~done
            act, x, y, A = act[keep], xn[keep], yn[keep], A[keep]
        flags[failed] |= int(Flag.FIT_FAILED)
        flags[act] |= int(Flag.NOT_CONVERGED)
        with np.errstate(invalid="ignore"):
            left = (np.abs(xy) > k / 2).any(axis=1)
        flags[left] |= int(Flag.LEFT_ROI)
        xy[failed | left] = np.nan
        xy[act] = np.nan
        return xy.astype(dtype, copy=False), flags
