"""Least-squares fits of the pixel-integrated Gaussian (paper Eq. 4): `Ilsqf` (Nelder-Mead) and `Lsq` (batched).

Both fit mu_ij = A f(x_i, x0) f(y_j, y0) [+ b] to the ROI, with f the
pixel-integrated Gaussian of known sigma_psf (Eq. 4 with the corrected
denominators, ``docs/paper_notes.md`` erratum 2). `Ilsqf` reproduces the
paper's iterative least-squares fit with the Nelder-Mead simplex, one ROI at
a time; `Lsq` minimises the same sum of squares by a Gauss-Newton iteration
over the whole batch at once, with the solver of :mod:`startrack.centroid._model`
that the maximum-likelihood estimator shares (it only changes the pixel weights).
"""

from __future__ import annotations

__all__ = ["Ilsqf", "Lsq"]

import numpy as np
from scipy.special import ndtr

from startrack._validate import check_count, check_positive, check_sigma_psf
from startrack.centroid._batch import EstimatorBase, prepare, run_chunked
from startrack.centroid._model import background_setting, finish_fit, fit_start, separable_fit, sigma_xy
from startrack.centroid._smeared import fit_smeared_rois, run_rows, smear_repr, smear_setting


class Lsq(EstimatorBase):
    """Batched least-squares fit of the pixel-integrated Gaussian (fast alternative to Ilsqf).

    Minimises sum_ij (I_ij - A f(x_i, x0) f(y_j, y0) [- b])^2 (Eq. 4 model,
    known sigma_psf, free x0, y0, amplitude A and optionally b) by
    Gauss-Newton with a small Levenberg-Marquardt damping, over the whole
    batch at once (no per-ROI loop), starting from the CoG.

    Parameters
    ----------
    sigma_psf : float or (float, float)
        PSF radius sigma_g in pixels (> 0), or a pair (sigma_x, sigma_y) for
        an elliptical, axis-aligned PSF (fx with sigma_x, fy with sigma_y).
    background : "free" or float
        "free": fit a constant background b (e-/pixel); a number: b fixed to
        it. Default 0.0 (the ROIs are background-subtracted), which is the
        paper's ILSQF model.
    tol : float
        Convergence tolerance on x and y per iteration, px. Default 1e-6.
    max_iter : int
        Iteration limit; rows not converged are NaN and NOT_CONVERGED.
    smear_px : None, (float, float), array_like (n, 2) or "fit"
        The star's image motion during the exposure, (dx, dy) px: None
        (default) a static spot; a pair or one per ROI: the smeared model
        (:func:`startrack.theory.smeared_spot`), returning the mid-exposure
        position; "fit": also fit the streak vector (see
        :class:`startrack.centroid.Mle`, which shares the model).

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> est = Lsq(sigma_psf=0.6)
    >>> est(1e4 * PixelGaussian(0.6).stamp([0.3], [-0.1], 7)).round(6)
    array([[ 0.3, -0.1]])
    """

    name = "lsq"
    accepts_sigma_pair = True  # sigma_psf may be (sigma_x, sigma_y)

    def __init__(self, *, sigma_psf, background=0.0, tol=1e-6, max_iter=30, smear_px=None):
        sigma_psf = check_sigma_psf("sigma_psf", sigma_psf)
        check_positive("tol", tol)
        self.sigma_psf = sigma_psf
        self.background = background_setting(background)
        self.tol = float(tol)
        self.max_iter = check_count("max_iter", max_iter)
        self.smear_px = smear_setting(smear_px)
        self._settings = {
            "sigma_psf": self.sigma_psf, "background": self.background, "tol": self.tol, "max_iter": self.max_iter,
        }
        if self.smear_px is not None:
            self._settings["smear_px"] = smear_repr(self.smear_px)

    def fit(self, rois, mask=None, *, smear_px="setting"):
        """Full fit result: dict with ``xy`` (n, 2), ``flux``, ``background``, ``n_iter``, ``flags``.

        With a smear (the setting, or `smear_px` here) also ``smear_px`` (n, 2),
        the given or fitted streak vector, px.
        """
        smear = self.smear_px if isinstance(smear_px, str) and smear_px == "setting" else smear_setting(smear_px)
        if smear is None:
            return run_chunked(self._fit, rois, mask)
        return run_rows(lambda r, m, d: self._fit_smeared(r, m, d), rois, mask, smear)

    def _fit_smeared(self, rois, mask, smear):
        data, good, flags = prepare(rois, mask)
        return fit_smeared_rois(
            data, good, flags, background=self.background, smear=smear, sigma=self.sigma_psf, read_noise_e=None,
            max_iter=self.max_iter, tol=self.tol, return_crlb=False,
        )

    def _fit(self, rois, mask):
        data, good, flags = prepare(rois, mask)
        n, k, _ = data.shape
        xy0, flags, F0, b0 = fit_start(data, flags, self.background)
        gmask = None if good.all() else good
        res = separable_fit(
            data, gmask, xy0[:, 0], xy0[:, 1], F0, np.full(n, b0), sigma=self.sigma_psf, read_noise_e=None,
            free_b=self.background == "free", max_iter=self.max_iter, tol=self.tol,
        )
        xy, flags, nan = finish_fit(res, flags, k, data.dtype)
        return {
            "xy": xy, "flux": np.where(nan, np.nan, res["F"]), "background": np.where(nan, np.nan, res["b"]),
            "n_iter": res["n_iter"], "flags": flags,
        }

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        r = self.fit(rois, mask)
        return r["xy"], r["flags"]


class Ilsqf(EstimatorBase):
    """Iterative least-squares fit by the Nelder-Mead simplex, one ROI at a time (paper Sec. 5.1).

    Minimises sum_ij (I_ij - A f(x_i, x0) f(y_j, y0) [- b])^2 over the kept
    pixels with ``scipy.optimize.minimize(method="Nelder-Mead")``, with the
    pixel-broadened model of Eq. 4 (the paper found it better than Eq. 2),
    free centre and amplitude (and background if asked), started from the CoG.

    Parameters
    ----------
    sigma_psf : float or (float, float)
        PSF radius sigma_g in pixels (> 0), or a pair (sigma_x, sigma_y)
        (elliptical, axis-aligned PSF).
    background : "free" or float
        Default 0.0 (fixed, the paper's model); "free" adds b to the simplex.
    xatol : float
        Simplex convergence in the parameters (px; the amplitude is fitted
        relative to the ROI sum). Default 1e-8. The objective tolerance is
        1e-15 on the sum of squares of the ROI normalised by its sum (a
        stricter one makes the simplex shrink endlessly on some noisy ROIs).
    max_iter : int
        Nelder-Mead iteration limit (default 10000; a few in 1000 noisy ROIs
        need more than 2000 to meet `xatol`); rows that hit it are NaN and
        NOT_CONVERGED.

    Notes
    -----
    The simplex is inherently sequential, so this estimator loops over the
    ROIs in Python; its slowness (paper Table 1: 2595 x the CoG) is part of
    what it reproduces. Use `lsq` for the same model fitted over a batch.
    """

    name = "ilsqf"
    accepts_sigma_pair = True  # sigma_psf may be (sigma_x, sigma_y)

    def __init__(self, *, sigma_psf, background=0.0, xatol=1e-8, max_iter=10000):
        sigma_psf = check_sigma_psf("sigma_psf", sigma_psf)
        check_positive("xatol", xatol)
        self.sigma_psf = sigma_psf
        self.background = background_setting(background)
        self.xatol = float(xatol)
        self.max_iter = check_count("max_iter", max_iter)
        self._settings = {
            "sigma_psf": self.sigma_psf, "background": self.background, "xatol": self.xatol, "max_iter": self.max_iter,
        }

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        from scipy.optimize import minimize

        data, good, flags = prepare(rois, mask)
        n, k, _ = data.shape
        xy0, flags, F0, b0 = fit_start(data, flags, self.background)
        free_b = self.background == "free"
        res = {
            "x": np.full(n, np.nan), "y": np.full(n, np.nan), "F": np.full(n, np.nan), "b": np.full(n, np.nan),
            "converged": np.zeros(n, dtype=bool), "failed": np.zeros(n, dtype=bool),
        }
        edges = np.arange(k + 1, dtype=np.float64) - (k // 2 + 0.5)
        sgx, sgy = sigma_xy(self.sigma_psf)
        for m in range(n):  # inherently per ROI: the simplex is sequential
            if not np.isfinite(xy0[m]).all() or not F0[m] > 0:
                res["failed"][m] = True
                continue
            scale = F0[m]
            d = data[m].astype(np.float64) / scale
            gm = good[m]
            bb = b0 / scale

            def cost(p, d=d, gm=gm, bb=bb):
                fx = np.diff(ndtr((edges - p[0]) / sgx))
                fy = np.diff(ndtr((edges - p[1]) / sgy))
                r = d - p[2] * np.outer(fy, fx) - (p[3] if free_b else bb)
                return float((r[gm] ** 2).sum())

            p0 = [xy0[m, 0], xy0[m, 1], 1.0] + ([0.0] if free_b else [])
            step = np.array([0.2, 0.2, 0.1] + ([0.01] if free_b else []))
            simplex = np.vstack([p0] + [np.asarray(p0) + np.eye(len(p0))[i] * step[i] for i in range(len(p0))])
            r = minimize(
                cost, p0, method="Nelder-Mead",
                options={"xatol": self.xatol, "fatol": 1e-15, "maxiter": self.max_iter, "maxfev": 4 * self.max_iter,
                         "initial_simplex": simplex},
            )
            res["x"][m], res["y"][m], res["F"][m] = r.x[0], r.x[1], r.x[2] * scale
            res["b"][m] = r.x[3] * scale if free_b else b0
            res["converged"][m] = bool(r.success)
        xy, flags, _ = finish_fit(res, flags, k, data.dtype)
        return xy, flags
