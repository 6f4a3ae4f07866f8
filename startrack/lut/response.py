"""The pixel response of a sensor fitted from its stars' sub-pixel phase statistics (no catalogue, no truth).

A frame's stars fall at sub-pixel phases that are uniform over the pixel. An
estimator E that is biased by the sensor's pixel response measures phases
that are not: with crosstalk after sampling they pile up at pixel centres.
The model: an optical Gaussian of widths (sigma_x, sigma_y) px collected
through nearest-neighbour crosstalk (alpha_x, alpha_y)
(:class:`startrack.sensor.PixelResponse`). Its observables, per axis a:

* ``W_a``: the median width that :func:`startrack.psf.fit_star` (a
  pixel-integrated Gaussian plus background, 9 x 9 stamp) finds over
  uniform phases; on a frame, the median of the bright isolated stars' fitted
  widths (:func:`startrack.pipeline.sigma.estimate_sigma`, ``sigma_x_each``);
* ``C_{E,a} = <cos 2 pi phi_a>``: the mean over uniform true phases of the
  cosine of the phase that estimator E measures (noise-free model stamps on
  an ``n x n`` grid of phases); on a frame, the mean over E's clean
  detections of their raw offsets from the ROI centre pixel. Uniform phases
  give 0; a pull to pixel centres makes it positive.

:func:`fit_response` finds the four parameters by weighted least squares
(weights 1 / standard error of each observed value: 1.2533 x 1.4826 MAD /
sqrt(n) for a median width, sd(cos) / sqrt(n) for a mean cosine) and returns
them with the Jacobian covariance, scaled by chi^2 / dof when that exceeds 1.
Measurement noise in the observed phases lowers C by exp(-2 pi^2 s^2) (s the
centroid noise); with ``detections`` the model C carries each detection's own
noise (e.g. its Cramer-Rao bound) and, for an estimator with a noise model
(``mle``), is evaluated at the detections' own flux against their pixel noise:
the mle's Poisson weights 1 / (model + read_noise^2) move from the peak to the
wings as the flux grows, and with them its bias under a mismatched PSF.
:func:`response_correct` applies the fitted response star by star, with the
same per-star noise and flux.
"""

from __future__ import annotations

__all__ = ["ResponseFit", "fit_response", "phase_moments", "response_observables", "fit_widths", "response_luts",
           "response_correct", "models_noise", "flux_levels"]

from dataclasses import dataclass, field

import numpy as np

from startrack.errors import CalibrationError, ParameterError
from startrack.lut.model import ResponsePSF, model_lut
from startrack.lut.provenance import estimator_name, provenance, settings_meta
from startrack.lut.table import Lut
from startrack.psf import pixel_integrated_gaussian
from startrack.registry import get_centroider
from startrack.sensor import PixelResponse, ResponseGaussian

#: fitted-width stamp side, px (as :func:`startrack.pipeline.sigma.estimate_sigma`)
WIDTH_STAMP = 9
#: parameter names, in the order of :attr:`ResponseFit.values`
PARAMS = ("sigma_x", "sigma_y", "alpha_x", "alpha_y")
#: parameter ties of :func:`fit_response`: for each of the 4 parameters, the free parameter that sets it
TIES = {"none": (0, 1, 2, 3), "crosstalk": (0, 1, 2, 2), "round": (0, 0, 1, 1)}


def phase_moments(offsets):
    """Mean cos(2 pi phase) per axis and its standard error, of raw offsets (n, 2) px from the ROI centre pixel.

    Returns
    -------
    mean, se : ndarray (2,)
    """
    off = np.asarray(offsets, dtype=float)
    if off.ndim != 2 or off.shape[1] != 2:
        raise ParameterError(f"`offsets` must be an (n, 2) array of (x, y) offsets, got shape {off.shape}")
    off = off[np.isfinite(off).all(axis=1)]
    if len(off) < 10:
        raise ParameterError(f"`offsets` needs at least 10 finite rows for phase statistics, got {len(off)}")
    c = np.cos(2 * np.pi * off)
    return c.mean(axis=0), c.std(axis=0, ddof=1) / np.sqrt(len(c))


def _widths_model(p, k):
    """(n, k, k) model A f(x; x0, sx) f(y; y0, sy) + b for parameter rows p (n, 6)."""
    c = np.arange(k) - k // 2
    fx = pixel_integrated_gaussian(c[None, :], p[:, 1:2], p[:, 3:4])
    fy = pixel_integrated_gaussian(c[None, :], p[:, 2:3], p[:, 4:5])
    return p[:, 0, None, None] * fy[:, :, None] * fx[:, None, :] + p[:, 5, None, None]


def fit_widths(stamps, *, sigma0: float = 0.7, iterations: int = 30) -> np.ndarray:
    """The least-squares fit of :func:`startrack.psf.fit_star`, batched over noise-free stamps (n, k, k).

    Gauss-Newton with a forward-difference Jacobian, all stamps at once (the
    same objective as ``fit_star``; for noise-free stamps its bounds are not
    reached). Returns (n, 2) widths (sigma_x, sigma_y), px; NaN where the fit
    did not converge.
    """
    s = np.asarray(stamps, dtype=float)
    n, k, _ = s.shape
    b0 = np.median(np.concatenate([s[:, 0], s[:, -1], s[:, :, 0], s[:, :, -1]], axis=1), axis=1)
    p = np.column_stack([np.maximum((s - b0[:, None, None]).sum(axis=(1, 2)), 1e-9), np.zeros(n), np.zeros(n),
                         np.full(n, sigma0), np.full(n, sigma0), b0])
    scale = np.maximum(np.abs(p), 1e-3)
    for _ in range(iterations):
        r = (_widths_model(p, k) - s).reshape(n, -1)
        J = np.empty((n, k * k, 6))
        for j in range(6):
            dp = np.zeros_like(p)
            dp[:, j] = 1e-6 * scale[:, j]
            J[:, :, j] = ((_widths_model(p + dp, k) - s).reshape(n, -1) - r) / dp[:, j:j + 1]
        JT = np.transpose(J, (0, 2, 1))
        step = np.linalg.solve(JT @ J + 1e-12 * np.eye(6), -(JT @ r[:, :, None]))[:, :, 0]
        p = p + step
        p[:, 3:5] = np.clip(p[:, 3:5], 0.05, k)
        if np.all(np.abs(step[:, 3:5]) < 1e-10):
            break
    w = p[:, 3:5].copy()
    w[~np.isfinite(w).all(axis=1) | (np.abs(step[:, 3:5]) > 1e-6).any(axis=1)] = np.nan
    return w


def _phase_grid(n):
    u = (np.arange(n) + 0.5) / n - 0.5
    xs, ys = np.meshgrid(u, u, indexing="ij")
    return xs.ravel(), ys.ravel()


def models_noise(estimator, **settings) -> bool:
    """True when `estimator` weights its pixels with a noise model (it has a ``read_noise_e`` setting, e.g. ``mle``).

    Such an estimator's bias under a mismatched PSF depends on the star's
    flux against the pixel noise (Poisson weights 1 / (model + read_noise^2)
    shift from the peak to the wings as the flux grows), so its phase
    statistics and tables are modelled at each star's own flux and noise.
    """
    return hasattr(get_centroider(estimator, **settings), "read_noise_e")


def flux_levels(flux_e, read_noise_e, n_levels: int = 4):
    """Group stars by q = flux / read_noise^2: (level index per star (n,), level flux (k,), level noise (k,)).

    The levels are `n_levels` equal-count groups in log q (fewer when there are
    fewer stars); each level is the median flux and median noise of its stars.
    """
    f = np.asarray(flux_e, dtype=float).ravel()
    rn = np.broadcast_to(np.asarray(read_noise_e, dtype=float), f.shape).ravel()
    if not (np.all(np.isfinite(f)) and np.all(f > 0) and np.all(np.isfinite(rn)) and np.all(rn >= 0)):
        raise ParameterError("`flux_e` must be finite and > 0 and `read_noise_e` finite and >= 0 for every star")
    q = np.log(f / np.maximum(rn, 1e-9) ** 2)
    k = int(max(1, min(n_levels, len(f) // 10)))
    order = np.argsort(q, kind="stable")
    idx = np.empty(len(f), dtype=int)
    idx[order] = np.minimum((np.arange(len(f)) * k) // max(len(f), 1), k - 1)
    lf = np.array([np.median(f[idx == j]) for j in range(k)])
    ln = np.array([np.median(rn[idx == j]) for j in range(k)])
    return idx, lf, ln


def _noise_factor(noise_px):
    """exp(-2 pi^2 s^2): the factor by which Gaussian noise s (px) lowers <cos 2 pi phase>."""
    return np.exp(-2 * np.pi**2 * np.asarray(noise_px, dtype=float) ** 2)


def response_observables(params, estimators: dict, *, n_phases: int = 24, n_width_phases: int = 8,
                         detections: dict | None = None, response: dict | None = None) -> np.ndarray:
    """Model observables [W_x, W_y, C_{E1,x}, C_{E1,y}, ...] of parameters (sigma_x, sigma_y, alpha_x, alpha_y).

    Parameters
    ----------
    params : sequence of 4 floats
        Optical widths, px, and crosstalk per axis.
    estimators : dict
        label -> (estimator name or callable, roi, settings dict), in order.
    n_phases, n_width_phases : int
        Phase grid side for the estimators and for the widths.
    detections : dict, optional
        label -> dict of per-detection arrays: ``noise_px`` (centroid noise,
        px: C of that label is the mean over its detections of
        C_noise-free exp(-2 pi^2 noise^2)) and, for an estimator with a noise
        model (:func:`models_noise`), ``flux_e`` and ``read_noise_e`` (its
        C is evaluated on :func:`flux_levels` of the detections). Without
        it: noise-free stamps of 1e5 e- and the estimator's own settings.
    response : dict, optional
        Further fixed :class:`~startrack.sensor.PixelResponse` settings
        (e.g. ``intrapixel``).
    """
    sx, sy, ax, ay = (float(v) for v in params)
    g = ResponseGaussian((sx, sy), PixelResponse(crosstalk=(ax, ay), **(response or {})))
    xw, yw = _phase_grid(n_width_phases)
    w = np.nanmedian(fit_widths(g.stamp(xw, yw, WIDTH_STAMP)), axis=0)
    out = [w[0], w[1]]
    x0, y0 = _phase_grid(n_phases)
    kmax = max(roi for _, roi, _ in estimators.values())
    unit = g.stamp(x0, y0, kmax)
    for label, (name, roi, settings) in estimators.items():
        sl = slice(kmax // 2 - roi // 2, kmax // 2 + roi // 2 + 1)
        det = (detections or {}).get(label)
        if det is None:
            m = np.asarray(get_centroider(name, **settings)(1e5 * unit[:, sl, sl]), dtype=float)
            out.extend(np.nanmean(np.cos(2 * np.pi * m), axis=0))
            continue
        att = _noise_factor(det["noise_px"])
        if models_noise(name, **settings):
            idx, lf, ln = flux_levels(det["flux_e"], det["read_noise_e"])
            c = np.zeros(2)
            for j in range(len(lf)):
                est = get_centroider(name, **dict(settings, read_noise_e=float(ln[j])))
                m = np.asarray(est(lf[j] * unit[:, sl, sl]), dtype=float)
                c += np.nanmean(np.cos(2 * np.pi * m), axis=0) * np.sum(att[idx == j])
            out.extend(c / len(att))
        else:
            m = np.asarray(get_centroider(name, **settings)(1e5 * unit[:, sl, sl]), dtype=float)
            out.extend(np.nanmean(np.cos(2 * np.pi * m), axis=0) * np.mean(att))
    return np.array(out)


@dataclass(frozen=True)
class ResponseFit:
    """A pixel response fitted from phase statistics (:func:`fit_response`).

    Attributes
    ----------
    values : ndarray (4,)
        (sigma_x, sigma_y) optical Gaussian widths, px, and (alpha_x, alpha_y) crosstalk.
    errors : ndarray (4,)
        One-sigma uncertainties (Jacobian covariance, scaled by chi^2/dof when > 1).
    covariance : ndarray (4, 4)
    chi2 : float
    dof : int
    labels : list of str
        The observables: ``W_x``, ``W_y``, ``C[label]_x``, ``C[label]_y``, ...
    observed, observed_se, predicted : ndarray
    """

    values: np.ndarray
    errors: np.ndarray
    covariance: np.ndarray
    chi2: float
    dof: int
    labels: list
    observed: np.ndarray
    observed_se: np.ndarray
    predicted: np.ndarray
    estimators: dict = field(repr=False)

    @property
    def sigma_optical(self) -> tuple:
        """(sigma_x, sigma_y), px."""
        return float(self.values[0]), float(self.values[1])

    @property
    def crosstalk(self) -> tuple:
        """(alpha_x, alpha_y)."""
        return float(self.values[2]), float(self.values[3])

    def response(self) -> PixelResponse:
        """The fitted pixel response (crosstalk)."""
        return PixelResponse(crosstalk=self.crosstalk)

    def as_dict(self) -> dict:
        """Plain-JSON summary."""
        return {"params": dict(zip(PARAMS, self.values.tolist())), "errors": dict(zip(PARAMS, self.errors.tolist())),
                "chi2": self.chi2, "dof": self.dof,
                "observables": [{"name": n, "observed": float(o), "se": float(e), "model": float(p)}
                                for n, o, e, p in zip(self.labels, self.observed, self.observed_se, self.predicted)]}


def fit_response(widths, offsets: dict, estimators: dict, *, start=(0.4, 0.45, 0.08, 0.08), n_phases: int = 24,
                 n_width_phases: int = 8, tie: str = "none", detections: dict | None = None,
                 response: dict | None = None) -> ResponseFit:
    """Fit optical widths and crosstalk (alpha_x, alpha_y) to catalogue-free phase statistics (module docstring).

    Parameters
    ----------
    widths : array (m, 2)
        Fitted widths (sigma_x, sigma_y), px, of bright isolated stars (e.g.
        :func:`~startrack.pipeline.sigma.estimate_sigma`'s ``sigma_x_each``,
        ``sigma_y_each``, pooled over frames of one sensor).
    offsets : dict
        label -> (n, 2) raw offsets (x, y) of an estimator's clean
        detections from their ROI centre pixel, px.
    estimators : dict
        label -> (estimator, roi, settings) for every label of `offsets`,
        exactly as the detections were measured.
    start : 4 floats
        Starting (sigma_x, sigma_y, alpha_x, alpha_y).
    tie : {"none", "crosstalk", "round"}
        Parameters held equal (:data:`TIES`).
    detections : dict, optional
        label -> per-detection ``noise_px`` (and ``flux_e``, ``read_noise_e``
        for an estimator with a noise model), rows as in `offsets`: the model
        observables then carry each detection's noise and flux
        (:func:`response_observables`). Without it the model is noise-free
        at 1e5 e-.
    response : dict, optional
        Fixed further PixelResponse settings (e.g. ``intrapixel``).

    Returns
    -------
    ResponseFit

    Raises
    ------
    ParameterError
        Fewer than 3 widths, a label without an estimator, too few offsets.
    CalibrationError
        The fit did not converge.
    """
    from scipy.optimize import least_squares

    if tie not in TIES:
        raise ParameterError(f"`tie` must be one of {list(TIES)}, got {tie!r}")
    if widths is not None:
        w = np.asarray(widths, dtype=float)
        if w.ndim != 2 or w.shape[1] != 2 or np.count_nonzero(np.isfinite(w).all(axis=1)) < 3:
            raise ParameterError(f"`widths` must be an (m, 2) array with at least 3 finite rows, got shape {w.shape}")
        w = w[np.isfinite(w).all(axis=1)]
    missing = sorted(set(offsets) - set(estimators))
    if missing:
        raise ParameterError(f"`estimators` has no entry for the offsets {missing}")
    est = {k: estimators[k] for k in offsets}
    for lab, det in (detections or {}).items():
        if lab not in offsets:
            raise ParameterError(f"`detections` has the label {lab!r}, which `offsets` has not")
        for key, v in det.items():
            if np.shape(v) != (len(offsets[lab]),):
                raise ParameterError(f"`detections[{lab!r}][{key!r}]` must have one value per offset row "
                                     f"({len(offsets[lab])}), got shape {np.shape(v)}")
    obs, se, labels = [], [], []
    if widths is not None:
        mad = 1.4826 * np.median(np.abs(w - np.median(w, axis=0)), axis=0)
        obs = list(np.median(w, axis=0))
        se = list(1.2533 * np.maximum(mad, 1e-3) / np.sqrt(len(w)))
        labels = ["W_x", "W_y"]
    for lab, off in offsets.items():
        m, e = phase_moments(off)
        obs.extend(m)
        se.extend(e)
        labels.extend([f"C[{lab}]_x", f"C[{lab}]_y"])
    obs, se = np.array(obs), np.array(se)

    free = TIES[tie]  # indices of the 4 parameters that each free parameter fills
    expand = np.zeros((4, max(free) + 1))
    expand[np.arange(4), free] = 1.0
    q0 = np.array([start[free.index(j)] for j in range(max(free) + 1)], float)
    lo = np.array([[0.15, 0.15, 0.0, 0.0][free.index(j)] for j in range(len(q0))])
    hi = np.array([[1.5, 1.5, 0.24, 0.24][free.index(j)] for j in range(len(q0))])
    scale = np.array([[0.1, 0.1, 0.02, 0.02][free.index(j)] for j in range(len(q0))])
    with_w = widths is not None

    def resid(q):
        m = response_observables(expand @ q, est, n_phases=n_phases, n_width_phases=n_width_phases,
                                 detections=detections, response=response)
        return ((m if with_w else m[2:]) - obs) / se

    if len(obs) < len(q0):
        raise ParameterError(f"{len(obs)} observables cannot fix {len(q0)} parameters; give more estimators or widths")
    sol = least_squares(resid, q0, bounds=(lo, hi), diff_step=1e-3, x_scale=scale)
    if not sol.success or not np.all(np.isfinite(sol.x)):
        raise CalibrationError(f"the pixel-response fit did not converge: {sol.message}")
    J = sol.jac
    dof = max(len(obs) - len(q0), 1)
    chi2 = float(np.sum(sol.fun**2))
    cov = expand @ np.linalg.pinv(J.T @ J) @ expand.T * max(1.0, chi2 / dof)
    return ResponseFit(expand @ sol.x, np.sqrt(np.diag(cov)), cov, chi2, dof, labels, obs, se, obs + sol.fun * se,
                       est)


def _regression_lut(psf, estimator, roi, *, n_nodes, n_y_phases, flux_e, settings, noise_px=0.0):
    """E[true x | measured x (+ noise)] under uniform (x0, y0) phases over the centre pixel, as a Lut."""
    x0 = (np.arange(n_nodes * 4) + 0.5) / (n_nodes * 4) - 0.5
    y0 = (np.arange(n_y_phases) + 0.5) / n_y_phases - 0.5
    xs, ys = np.meshgrid(x0, y0, indexing="ij")
    est = get_centroider(estimator, **settings)
    xm = np.asarray(est(flux_e * psf.stamp(xs.ravel(), ys.ravel(), roi)), dtype=float)[:, 0]
    ok = np.isfinite(xm)
    if not ok.all():
        raise CalibrationError(f"estimator {estimator!r} returned NaN on {np.count_nonzero(~ok)} noise-free ROIs of "
                               f"the fitted response")
    order = np.argsort(xm, kind="stable")
    xm, xt = xm[order], xs.ravel()[order]
    if noise_px > 0:
        # E[x0 | u] for u = measured + N(0, noise_px^2): Gaussian-weighted means of the noise-free samples
        meas = np.linspace(xm[0] - 2 * noise_px, xm[-1] + 2 * noise_px, n_nodes)
        wgt = np.exp(-0.5 * ((meas[:, None] - xm[None, :]) / noise_px) ** 2)
        true = (wgt @ xt) / wgt.sum(axis=1)
    else:
        edges = np.linspace(0, len(xm), n_nodes + 1).astype(int)
        meas = np.add.reduceat(xm, edges[:-1]) / np.diff(edges)
        true = np.add.reduceat(xt, edges[:-1]) / np.diff(edges)
    if np.any(np.diff(true) <= 0) or np.any(np.diff(meas) <= 0):
        raise CalibrationError(f"the regression LUT of {estimator!r} for the fitted response is not increasing")
    meta = {"psf": psf.describe(), "method": "model", "n_samples": int(len(xm)),
            "settings": settings_meta(dict(settings, n_nodes=n_nodes, n_y_phases=n_y_phases, flux_e=float(flux_e),
                                           combine="regression", noise_px=float(noise_px))), **provenance()}
    return Lut(true, meas, estimator_name(estimator), roi, meta)


def response_luts(fit, estimator, roi: int, *, sigma_psf=None, method: str = "regression", n_nodes: int = 401,
                  n_y_phases: int = 16, flux_e: float = 1.0, noise_px: float = 0.0, **settings):
    """Model LUTs (x, y) of `estimator` for the fitted response: one per axis (x and y differ).

    The x table is ``model_lut`` of ``ResponsePSF((sigma_x, sigma_y),
    crosstalk (alpha_x, alpha_y))``; the y table is the same with the axes
    swapped (and a pair `sigma_psf` swapped too). Apply the first to the x
    offsets and the second to the y offsets.

    Parameters
    ----------
    fit : ResponseFit or 4 floats
        (sigma_x, sigma_y, alpha_x, alpha_y).
    estimator, roi, settings
        As for :func:`~startrack.lut.model_lut`; `sigma_psf` the estimator's
        own width setting (a number or a pair (sx, sy)).
    method : {"regression", "inverse"}
        "regression" (default): the table is E[true x0 | measured x] over
        uniform phases (x0, y0) in the centre pixel (4 `n_nodes` x
        `n_y_phases` noise-free ROIs, sorted by measured x and averaged in
        `n_nodes` equal-count bins), the least-squares correction when the
        x estimate also depends on y0 (as for a mismatched model fit under
        crosstalk). "inverse": :func:`~startrack.lut.model_lut` (the
        y-averaged forward curve, inverted).
    flux_e : float
        Electrons of the noise-free ROIs (matters for estimators with a noise
        model or threshold, e.g. ``mle`` with `read_noise_e`).
    noise_px : float
        "regression" only: the measured offsets carry Gaussian noise of this
        RMS (px, e.g. the Cramer-Rao bound of the stars to correct); the
        table is then E[x0 | measured + noise], which shrinks the correction
        where the curve is steep (the least-squares choice for noisy stars).
    """
    if method not in ("regression", "inverse"):
        raise ParameterError(f"`method` must be 'regression' or 'inverse', got {method!r}")
    sx, sy, ax, ay = (float(v) for v in (fit.values if isinstance(fit, ResponseFit) else fit))
    out = []
    for swap in (False, True):
        kw = dict(settings)
        if sigma_psf is not None:
            sp = sigma_psf
            if swap and np.ndim(sp) == 1:
                sp = (sp[1], sp[0])
            kw["sigma_psf"] = sp
        sig, alpha = ((sy, sx), (ay, ax)) if swap else ((sx, sy), (ax, ay))
        psf = ResponsePSF(sig, PixelResponse(crosstalk=alpha))
        if method == "inverse":
            out.append(model_lut(estimator, psf, roi, n_y_phases=n_y_phases, flux_e=flux_e, **kw))
        else:
            out.append(_regression_lut(psf, estimator, roi, n_nodes=n_nodes, n_y_phases=n_y_phases, flux_e=flux_e,
                                       settings=kw, noise_px=float(noise_px)))
    return tuple(out)


def response_correct(fit, estimator, roi: int, offsets, *, noise_px, flux_e=None, read_noise_e=None, sigma_psf=None,
                     n_x: int = 200, n_y_phases: int = 16, n_levels: int = 4, **settings) -> np.ndarray:
    """Offsets corrected star by star: E[true phase | measured offset, the star's own noise and flux], per axis.

    The per-star form of ``response_luts(method="regression")``: for each axis
    the estimator measures noise-free ROIs of the fitted response on an
    ``n_x`` x `n_y_phases` grid of uniform true phases (x0, y0); a star's
    corrected offset is the mean of the true x0 weighted by the Gaussian
    likelihood exp(-(u - x_meas(x0, y0))^2 / 2 s^2) of its measured offset u,
    with s^2 = noise_px^2 + (1 / n_x)^2 (its own centroid noise, e.g. its
    Cramer-Rao bound, and the grid step so that the weights stay smooth for
    bright stars). For an estimator with a noise model (:func:`models_noise`)
    the grid is measured at :func:`flux_levels` of the stars (their flux and
    `read_noise_e`), each star using its own level.

    Parameters
    ----------
    fit : ResponseFit or 4 floats
        (sigma_x, sigma_y, alpha_x, alpha_y).
    estimator, roi, settings
        As the offsets were measured; `sigma_psf` a number or a pair (sx, sy).
    offsets : array (n, 2)
        Raw offsets (x, y) from the ROI centre pixel, px; NaN rows stay NaN.
    noise_px : float or array (n,)
        Centroid noise per star, px (>= 0).
    flux_e, read_noise_e : array (n,) or float
        Star electrons and pixel noise (e-), needed for an estimator with a
        noise model.
    n_x, n_y_phases, n_levels : int
        True-phase grid and number of flux levels.

    Returns
    -------
    ndarray (n, 2)
        Corrected offsets, px.
    """
    off = np.asarray(offsets, dtype=float)
    if off.ndim != 2 or off.shape[1] != 2:
        raise ParameterError(f"`offsets` must be an (n, 2) array of (x, y) offsets, got shape {off.shape}")
    n = len(off)
    s = np.broadcast_to(np.asarray(noise_px, dtype=float), (n,))
    if not np.all(np.isfinite(s) & (s >= 0)):
        raise ParameterError("`noise_px` must be finite and >= 0 for every star")
    sx, sy, ax, ay = (float(v) for v in (fit.values if isinstance(fit, ResponseFit) else fit))
    base = dict(settings)
    noisy = models_noise(estimator, **dict(base, **({} if sigma_psf is None else {"sigma_psf": sigma_psf})))
    if noisy:
        if flux_e is None or read_noise_e is None:
            raise ParameterError(f"estimator {estimator!r} models the pixel noise: give `flux_e` and `read_noise_e`")
        f = np.broadcast_to(np.asarray(flux_e, dtype=float), (n,))
        idx, lf, ln = flux_levels(np.where(np.isfinite(f) & (f > 0), f, 1.0), read_noise_e, n_levels)
    else:
        idx, lf, ln = np.zeros(n, dtype=int), np.array([1e5]), np.array([np.nan])
    h2 = (1.0 / n_x) ** 2
    x0 = (np.arange(n_x) + 0.5) / n_x - 0.5
    y0 = (np.arange(n_y_phases) + 0.5) / n_y_phases - 0.5
    xs, ys = np.meshgrid(x0, y0, indexing="ij")
    xs, ys = xs.ravel(), ys.ravel()
    out = np.full((n, 2), np.nan)
    for axis, swap in ((0, False), (1, True)):
        kw = dict(base)
        if sigma_psf is not None:
            kw["sigma_psf"] = (sigma_psf[1], sigma_psf[0]) if swap and np.ndim(sigma_psf) == 1 else sigma_psf
        sig, alpha = ((sy, sx), (ay, ax)) if swap else ((sx, sy), (ax, ay))
        psf = ResponsePSF(sig, PixelResponse(crosstalk=alpha))
        unit = psf.stamp(xs, ys, roi)
        for j in range(len(lf)):
            stars = np.flatnonzero((idx == j) & np.isfinite(off[:, axis]))
            if not len(stars):
                continue
            est = get_centroider(estimator, **(dict(kw, read_noise_e=float(ln[j])) if noisy else kw))
            xm = np.asarray(est(lf[j] * unit), dtype=float)[:, 0]
            ok = np.isfinite(xm)
            if not ok.all():
                raise CalibrationError(f"estimator {estimator!r} returned NaN on {np.count_nonzero(~ok)} noise-free "
                                       f"ROIs of the fitted response")
            for c in range(0, len(stars), 256):
                st = stars[c:c + 256]
                u = off[st, axis]
                w = np.exp(-0.5 * (u[:, None] - xm[None, :]) ** 2 / (s[st, None] ** 2 + h2))
                out[st, axis] = (w @ xs) / w.sum(axis=1)
    return out
