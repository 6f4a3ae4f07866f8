"""Maximum-likelihood centroid under Poisson shot noise plus Gaussian pixel noise.

Goes beyond the paper: where its estimators stay above the Cramer-Rao lower
bound (Winick 1986; paper Sec. 5), this one reaches it.

Likelihood
----------
A pixel holds d_ij = Poisson(mu_ij) + N(0, s^2), mu_ij = F f(x_i, x0)
f(y_j, y0) + b (Eq. 4 pixel-integrated Gaussian, known sigma_psf; read
noise s = `read_noise_e` known). The exact likelihood is a Poisson-Gaussian
convolution (an infinite sum per pixel). We use the *shifted-Poisson*
approximation (Snyder et al. 1993; Huang et al. 2013): d_ij + s^2 is treated
as Poisson with mean mu_ij + s^2, so

    log L = sum_ij (d_ij + s^2) log(mu_ij + s^2) - (mu_ij + s^2).

Why this one rather than a Gaussian with variance mu + s^2:

- its score, sum_ij (d_ij - mu_ij) / (mu_ij + s^2) dmu_ij/dtheta, is linear in
  the data, so E[score] = 0 exactly under the true Poisson + Gaussian noise
  (no bias from the approximation) and negative pixels need no special
  treatment (no clipping: clipping d + s^2 at 0, as Huang et al. do, would
  bias faint stars);
- its Fisher matrix sum_ij dmu_a dmu_b / (mu_ij + s^2) is exactly the
  information of the CRLB used by the paper and ``theory.crlb`` (Winick), and
  because Var(d_ij) = mu_ij + s^2 exactly, the estimator's asymptotic
  covariance equals its inverse: it is efficient against that bound. (The
  Gaussian approximation adds a spurious information term (dmu)^2 / 2v^2 from
  the variance's dependence on mu, which the real data do not carry.)
  At s = 10 e- the exact Poisson-Gaussian bound differs by under 0.5%
  (``docs/paper_notes.md``, "The Cramer-Rao lower bound").

Solver
------
Fisher scoring (Newton with the expected Hessian, which is always positive
definite, with a tiny Levenberg-Marquardt damping) over the whole batch at
once, from the CoG; the separable model makes every derivative an outer
product of 1-D profiles (the solver and the model are shared with ``lsq``,
in :mod:`startrack.centroid._model`). The per-star bound is the Fisher matrix
of :func:`startrack.theory.fisher_matrix` at the estimate.
"""

from __future__ import annotations

__all__ = ["Mle"]

import numpy as np

from startrack._validate import check_count, check_nonnegative, check_odd_roi, check_positive, check_sigma_psf
from startrack.centroid._batch import EstimatorBase, prepare, run_chunked
from startrack.centroid._model import background_setting, finish_fit, fit_start, model_fisher_matrix, separable_fit
from startrack.centroid._smeared import fit_smeared_rois, run_rows, smear_repr, smear_setting
from startrack.errors import ParameterError, ShapeError


class Mle(EstimatorBase):
    """Maximum-likelihood estimate of (x, y, flux, background) per ROI.

    Parameters
    ----------
    sigma_psf : float or (float, float)
        PSF radius sigma_g in pixels (> 0) of the pixel-integrated Gaussian,
        or a pair (sigma_x, sigma_y) for an elliptical, axis-aligned one
        (mu_ij = F f(x_i, x0; sigma_x) f(y_j, y0; sigma_y) + b: still
        separable, same cost).
    read_noise_e : float
        Gaussian pixel noise s_eta in electrons (>= 0). Default 10 e- (the paper's).
        It must include any other signal-independent pixel noise.
    background : "free" or float
        "free" (default): the background b (e-/pixel above the subtracted
        level) is fitted with the other three parameters; a number: b is
        fixed to it (e.g. 0.0 for well background-subtracted ROIs).
    tol : float
        Convergence tolerance on the change of x and y per iteration, px
        (default 5e-4). Fisher scoring converges linearly with a rate of
        about 0.1 at these signal levels (and quadratically on noise-free
        spots), so the error left after the last step is ~5e-5 px or less:
        under 1% of the CRLB (0.0076 px at Np = 1e4, sigma 0.6), which
        changes the RMS error by under 0.01%. Noise-free spots are
        recovered to better than 1e-6 px.
    max_iter : int
        Iteration limit (default 30).
    smear_px : None, (float, float), array_like (n, 2) or "fit"
        The image motion of the star during the exposure, (dx, dy) px.
        None (default): a static spot (the model above). A pair (one for
        all ROIs) or an (n, 2) array (one per ROI): the smeared model
        mu_ij = F m_ij(x0, y0, dx, dy) + b, m the time average of the spot
        along its path (:func:`startrack.theory.smeared_spot`), and the
        result is the mid-exposure position. "fit": the streak vector is
        fitted too (reported as ``smear_px``, sign such that dx > 0, or
        dx == 0 and dy >= 0: a streak and its reverse give the same image;
        its direction is undetermined for streaks much shorter than the
        PSF). The ROI must hold the whole streak:
        :func:`startrack.centroid.streak.streak_roi_size` gives the size
        (a streak cut by the ROI is still fitted, with the cut pixels in the
        model, and flagged STREAK_CUT).

    Notes
    -----
    See the module docstring for the likelihood and the solver. Flags: a
    non-positive-definite Fisher matrix, a non-positive flux or a diverging
    step -> FIT_FAILED; iteration limit -> NOT_CONVERGED; an estimate outside
    the ROI -> LEFT_ROI; all with a NaN row, the rest of the batch unaffected.
    :meth:`fit` also returns the flux, the background and the per-star CRLB
    (from the Fisher matrix at the estimate, over the ROI's pixels).

    References
    ----------
    Winick 1986, J. Opt. Soc. Am. A 3, 1809. Snyder, Hammoud & White 1993,
    J. Opt. Soc. Am. A 10, 1014. Huang et al. 2013, Nat. Methods 10, 653.

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> est = Mle(sigma_psf=0.6, read_noise_e=10.0)
    >>> est(1e4 * PixelGaussian(0.6).stamp([0.25], [-0.4], 7)).round(6)
    array([[ 0.25, -0.4 ]])
    """

    name = "mle"
    accepts_sigma_pair = True  # sigma_psf may be (sigma_x, sigma_y)

    def __init__(self, *, sigma_psf, read_noise_e=10.0, background="free", tol=5e-4, max_iter=30, smear_px=None):
        sigma_psf = check_sigma_psf("sigma_psf", sigma_psf)
        check_nonnegative("read_noise_e", read_noise_e)
        check_positive("tol", tol)
        self.sigma_psf = sigma_psf
        self.read_noise_e = float(read_noise_e)
        self.background = background_setting(background)
        self.tol = float(tol)
        self.max_iter = check_count("max_iter", max_iter)
        self.smear_px = smear_setting(smear_px)
        self._settings = {
            "sigma_psf": self.sigma_psf, "read_noise_e": self.read_noise_e, "background": self.background,
            "tol": self.tol, "max_iter": self.max_iter,
        }
        if self.smear_px is not None:
            self._settings["smear_px"] = smear_repr(self.smear_px)

    def fit(self, rois, mask=None, *, return_crlb: bool = True, smear_px="setting"):
        """Fit every ROI; return a dict of arrays.

        Returns
        -------
        dict
            ``xy`` (n, 2) offsets (x, y) in px; ``flux`` (n,) e-; ``background``
            (n,) e-/pixel; ``crlb`` (n, 2): the Cramer-Rao bound on the standard
            deviation of x and y (px) from the inverse Fisher matrix of all the
            fitted parameters at the estimate (only if `return_crlb`);
            ``n_iter`` (n,); ``flags`` (n,) int64. Failed rows are NaN.
            With a smear (the setting, or `smear_px` here): ``xy`` is the
            mid-exposure position, ``crlb`` uses the smeared model, and there
            are also ``smear_px`` (n, 2) (the given or fitted streak, px),
            ``crlb_streak`` (n, 2) (the bound along and across the streak,
            px) and, for "fit", ``smear_crlb`` (n, 2) (the bound on dx, dy).
        """
        smear = self.smear_px if isinstance(smear_px, str) and smear_px == "setting" else smear_setting(smear_px)
        if smear is None:
            return run_chunked(lambda r, m: self._fit(r, m, return_crlb), rois, mask)
        return run_rows(lambda r, m, d: self._fit_smeared(r, m, d, return_crlb), rois, mask, smear)

    def _fit_smeared(self, rois, mask, smear, return_crlb):
        data, good, flags = prepare(rois, mask)
        return fit_smeared_rois(
            data, good, flags, background=self.background, smear=smear, sigma=self.sigma_psf,
            read_noise_e=self.read_noise_e, max_iter=self.max_iter, tol=self.tol, return_crlb=return_crlb,
        )

    def _fit(self, rois, mask, return_crlb):
        data, good, flags = prepare(rois, mask)
        n, k, _ = data.shape
        xy0, flags, F0, b0 = fit_start(data, flags, self.background)
        gmask = None if good.all() else good
        free_b = self.background == "free"
        res = separable_fit(
            data, gmask, xy0[:, 0], xy0[:, 1], F0, np.full(n, b0), sigma=self.sigma_psf,
            read_noise_e=self.read_noise_e, free_b=free_b, max_iter=self.max_iter, tol=self.tol,
        )
        xy, flags, nan = finish_fit(res, flags, k, data.dtype)
        out = {
            "xy": xy,
            "flux": np.where(nan, np.nan, res["F"]),
            "background": np.where(nan, np.nan, res["b"]),
            "n_iter": res["n_iter"],
            "flags": flags,
        }
        if return_crlb:
            crlb = np.full((n, 2), np.nan)
            ok = ~nan
            if ok.any():
                J = model_fisher_matrix(
                    res["x"][ok], res["y"][ok], res["F"][ok], res["b"][ok], k, sigma=self.sigma_psf,
                    read_noise_e=self.read_noise_e, free_b=free_b, good=None if gmask is None else gmask[ok],
                )
                with np.errstate(invalid="ignore"):
                    cov = np.linalg.inv(J)
                    crlb[ok] = np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], axis=1))
            out["crlb"] = crlb
        return out

    def crlb(self, rois, mask=None):
        """Per-star CRLB on the standard deviation of (x, y), px, shape (n, 2); see :meth:`fit`."""
        return self.fit(rois, mask)["crlb"]

    def fisher_information(self, xy, flux, background=None, *, roi, mask=None):
        """Fisher matrix of this estimator's parameters at given values, per star (Winick 1986).

        The information :meth:`fit` inverts for its ``crlb``, at any
        parameters: the model mean and its derivatives over the ROI's pixels,
        passed to :func:`startrack.theory.fisher_matrix`.

        Parameters
        ----------
        xy : array_like (n, 2)
            Centre offsets (x, y) from the ROI centre pixel, px.
        flux : array_like (n,)
            Flux F, e-.
        background : float or array_like (n,), optional
            Background b, e-/pixel. Default: the fixed `background` setting
            (required when the setting is "free").
        roi : int
            ROI size k (odd), px.
        mask : ndarray of bool (n, k, k), optional
            True where a pixel is left out.

        Returns
        -------
        ndarray (n, m, m)
            Parameters (x, y, F, b) (m = 4) with a free background, (x, y, F)
            (m = 3) with a fixed one; units 1 / (px, e-, e-/pixel)^2. The CRLB
            on x is ``sqrt(inv(J)[:, 0, 0])`` px.
        """
        k = check_odd_roi("roi", roi, minimum=3)
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ShapeError(f"`xy` must have shape (n, 2), got {xy.shape}")
        if background is None:
            if self.background == "free":
                raise ParameterError("`background` is required with background='free'")
            background = self.background
        good = None
        if mask is not None:
            m = np.asarray(mask, dtype=bool)
            if m.shape != (xy.shape[0], k, k):
                raise ShapeError(f"`mask` must have shape {(xy.shape[0], k, k)}, got {m.shape}")
            good = ~m
        return model_fisher_matrix(
            xy[:, 0], xy[:, 1], flux, background, k, sigma=self.sigma_psf, read_noise_e=self.read_noise_e,
            free_b=self.background == "free", good=good,
        )

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        r = self.fit(rois, mask, return_crlb=False)
        return r["xy"], r["flags"]
