"""Iteratively weighted centre of gravity (Baker & Moallem 2007; paper Sec. 5.1)."""

from __future__ import annotations

__all__ = ["IwCog"]

import numpy as np

from startrack._validate import check_choice, check_count, check_positive
from startrack.centroid._batch import EstimatorBase, pixel_coords, prepare, run_chunked
from startrack.centroid.centre_of_gravity import weighted_cog
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.psf import gaussian_profiles


class IwCog(EstimatorBase):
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
        pixels (> 0). Default 1e-5 (model LUTs of this estimator rely on
        it); 1e-4 is ample for noisy data (statistical errors >= 0.007 px in
        the paper's cases) and saves about one evaluation.
    max_iter : int
        Limit on the number of weighted-CoG evaluations (>= 1). Default 100.
        A row that has not converged is NaN and flagged NOT_CONVERGED.
    accelerate : bool
        True (default): Steffensen iteration, i.e. two plain steps followed by
        Aitken's delta-squared extrapolation, repeated. It converges to the
        same fixed point (within `tol`) in typically 3-5 evaluations instead
        of 10-20. False: the plain iteration X <- G(X) of Baker & Moallem
        (what the paper times in Table 1).

    Notes
    -----
    A row has converged when one weighted-CoG evaluation moves it by less
    than `tol` in x and y; its result is that last evaluation. Vectorised
    over the batch: every iteration updates only the rows still moving
    (converged rows stop changing), on a shrinking copy of the batch.
    The weight is separable, so each iteration is one contraction of the
    (n, k, k) batch with the (n, k) y-weight. For a weight equal to the PSF
    the fixed-point iteration contracts the error by about
    sigma_g^2 / (sigma_g^2 + sigma_w^2) per step (one half for sigma_w =
    sigma_g), so the plain iteration needs ~10-15 steps to reach 1e-5 px.

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> est = IwCog(sigma_psf=0.8)
    >>> xy = est(1e4 * PixelGaussian(0.8).stamp([0.2], [-0.1], 7))
    >>> xy.shape, bool(abs(xy[0, 0] - 0.2) < 0.01)
    ((1, 2), True)
    """

    name = "iwcog"

    def __init__(self, *, sigma_psf=None, sigma_w=None, weight="pixel", tol=1e-5, max_iter=100, accelerate=True):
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
        self.sigma_w = float(sigma_w)
        self.weight = weight
        self.tol = float(tol)
        self.max_iter = check_count("max_iter", max_iter)
        if not isinstance(accelerate, (bool, np.bool_)):
            raise ParameterError(f"`accelerate` must be True or False, got {accelerate!r}")
        self.accelerate = bool(accelerate)
        self._settings = {"sigma_w": self.sigma_w, "weight": weight, "tol": self.tol, "max_iter": self.max_iter,
                          "accelerate": self.accelerate}

    def _weights(self, xc, k):
        if self.weight == "pixel":
            return gaussian_profiles(xc, k, self.sigma_w, deriv=False)
        d = pixel_coords(k)[None, :] - xc[:, None]
        return np.exp(d * d * (-0.5 / self.sigma_w**2))

    def _step(self, x, y, A, c, k):
        """One IWCoG evaluation G(x, y) for the active rows: the weighted CoG about (x, y)."""
        w = self._weights(np.concatenate([x, y]), k)  # x and y weights in one call
        w = w.astype(A.dtype, copy=False)  # float32 batches are weighted in float32
        wx, wy = w[: x.size], w[x.size :]
        u = np.matmul(wy[:, None, :], A)[:, 0, :]  # (na, 2k): y-weighted column sums of [I | I y]
        uw = u[:, :k] * wx
        den = uw.sum(axis=1, dtype=np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            xn = (uw @ c.astype(A.dtype)).astype(np.float64) / den
            yn = np.einsum("ni,ni->n", u[:, k:], wx).astype(np.float64) / den
        bad = ~(den > 0) | ~np.isfinite(xn) | ~np.isfinite(yn)
        return xn, yn, bad

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        return run_chunked(self._with_flags, rois, mask)

    def _with_flags(self, rois, mask):
        data, good, flags = prepare(rois, mask)
        xy0, flags = weighted_cog(data, flags)
        n, k, _ = data.shape
        dtype = data.dtype
        xy = xy0.astype(np.float64)
        if n == 0:
            return xy0, flags
        c = pixel_coords(k)
        # [I | I * y_j] side by side: one contraction with the y-weight gives both sums.
        act = np.flatnonzero(np.isfinite(xy[:, 0]))
        A = np.concatenate([data[act], data[act] * c[None, :, None].astype(dtype)], axis=2)  # data dtype
        x = xy[act, 0].copy()
        y = xy[act, 1].copy()
        failed = np.zeros(n, dtype=bool)
        evals = 0
        tol = self.tol

        def settle(xn, yn, bad, ref_x, ref_y):
            """Store finished rows (moved < tol, or failed); return the mask of rows still going."""
            done = (np.maximum(np.abs(xn - ref_x), np.abs(yn - ref_y)) < tol) | bad
            xy[act[done], 0] = xn[done]
            xy[act[done], 1] = yn[done]
            failed[act[bad]] = True
            return ~done

        while act.size and evals < self.max_iter:
            # plain fixed-point step X <- G(X)  (Baker & Moallem)
            x1, y1, bad = self._step(x, y, A, c, k)
            evals += 1
            keep = settle(x1, y1, bad, x, y)
            act, x, y, x1, y1, A = act[keep], x[keep], y[keep], x1[keep], y1[keep], A[keep]
            if not self.accelerate:
                x, y = x1, y1
                continue
            if not act.size or evals >= self.max_iter:
                x, y = x1, y1
                break
            x2, y2, bad = self._step(x1, y1, A, c, k)
            evals += 1
            keep = settle(x2, y2, bad, x1, y1)
            act, x, y, x1, y1, x2, y2, A = act[keep], x[keep], y[keep], x1[keep], y1[keep], x2[keep], y2[keep], A[keep]
            # Aitken's delta-squared extrapolation (Steffensen): same fixed point, far fewer steps
            x, y = _aitken(x, x1, x2), _aitken(y, y1, y2)
        flags[failed] |= int(Flag.FIT_FAILED)
        flags[act] |= int(Flag.NOT_CONVERGED)
        with np.errstate(invalid="ignore"):
            left = (np.abs(xy) > k / 2).any(axis=1)
        flags[left] |= int(Flag.LEFT_ROI)
        xy[failed | left] = np.nan
        xy[act] = np.nan
        return xy.astype(dtype, copy=False), flags


def _aitken(x0, x1, x2):
    """Aitken extrapolation x2 - (x2 - x1)^2 / (x2 - 2 x1 + x0), falling back to x2 when ill-posed."""
    d1 = x2 - x1
    den = d1 - (x1 - x0)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = x2 - d1 * d1 / den
    ok = np.isfinite(out) & (np.abs(den) > 1e-12) & (np.abs(out - x2) < 1.0)
    return np.where(ok, out, x2)
