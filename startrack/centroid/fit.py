"""Model fits of the pixel-integrated Gaussian (paper Eq. 4): ILSQF (Nelder-Mead) and batched least squares.

Both fit mu_ij = A f(x_i, x0) f(y_j, y0) [+ b] to the ROI, with f the
pixel-integrated Gaussian of known sigma_psf (Eq. 4, corrected denominators).
`ILSQF` reproduces the paper's iterative least-squares fit with the
Nelder-Mead simplex, one ROI at a time; `Lsq` minimises the same sum of
squares by a Gauss-Newton iteration over the whole batch at once. The batched
solver here (:func:`separable_fit`) is shared with the maximum-likelihood
estimator (``mle.py``), which only changes the pixel weights.
"""

from __future__ import annotations

__all__ = ["ILSQF", "Lsq", "separable_fit"]

import numpy as np

from startrack._validate import check_count, check_finite, check_positive, check_sigma_psf
from startrack.centroid._batch import EstimatorBase, prepare, run_chunked
from startrack.centroid.cog import _weighted_cog
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.psf.models import gaussian_profiles


def _sigma_xy(sigma):
    """(sigma_x, sigma_y) of a float or pair sigma setting."""
    return (sigma, sigma) if np.ndim(sigma) == 0 else (sigma[0], sigma[1])


def _background_setting(background):
    """'free' or a finite number (fixed background, electrons per pixel)."""
    if isinstance(background, str):
        if background != "free":
            raise ParameterError(f"`background` must be 'free' or a number (fixed value, e-/pixel), got {background!r}")
        return "free"
    check_finite("background", background)
    return float(background)


def _chol_solve(J, g, lam):
    """Solve (J + lam diag J) d = g for many small SPD systems by Cholesky.

    `J` is a dict {(a, b): ndarray (n,)} of the upper triangle (a <= b) and
    `g` a list of m arrays (n,); working on 1-D columns keeps every operation
    a contiguous vector operation. The system is Jacobi-scaled so that flux
    (~1e4 e-) and position (~1 px) share one precision. Rows whose matrix is
    not positive definite return NaN.
    """
    m = len(g)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):  # bad rows end as NaN
        s = [1.0 / np.sqrt(J[a, a]) for a in range(m)]
        A = {(a, b): J[a, b] * (s[a] * s[b]) for a in range(m) for b in range(a, m)}
        for a in range(m):
            A[a, a] = A[a, a] + lam
        L = {}
        for j in range(m):
            v = A[j, j] - sum(L[j, q] ** 2 for q in range(j)) if j else A[j, j]
            L[j, j] = np.sqrt(v)  # NaN where not positive definite
            inv = 1.0 / L[j, j]
            for i in range(j + 1, m):
                acc = A[j, i]
                for q in range(j):
                    acc = acc - L[i, q] * L[j, q]
                L[i, j] = acc * inv
        z = [None] * m
        for i in range(m):
            acc = g[i] * s[i]
            for q in range(i):
                acc = acc - L[i, q] * z[q]
            z[i] = acc / L[i, i]
        d = [None] * m
        for i in range(m - 1, -1, -1):
            acc = z[i]
            for q in range(i + 1, m):
                acc = acc - L[q, i] * d[q]
            d[i] = acc / L[i, i]
    return np.stack([d[i] * s[i] for i in range(m)], axis=1)


def _design(fx, dfx, fy, dfy, ct):
    """Profile stacks for :func:`_normal_equations`, built in contiguous (6, n, k) blocks.

    M = [fy^2, fy dfy, dfy^2, fy, dfy, 1] (y side) and X = [dfx^2, dfx fx, fx^2, dfx, fx, 1]
    (x side). Returns ``M`` as an (n, 6, k) view and ``Xt`` as a contiguous (n, k, 6)
    array (the layouts numpy's batched matmul is fastest with).
    """
    n, k = fx.shape
    fx, dfx, fy, dfy = (a.astype(ct, copy=False) for a in (fx, dfx, fy, dfy))
    M = np.empty((6, n, k), dtype=ct)
    X = np.empty((6, n, k), dtype=ct)
    np.multiply(fy, fy, out=M[0])
    np.multiply(fy, dfy, out=M[1])
    np.multiply(dfy, dfy, out=M[2])
    M[3] = fy
    M[4] = dfy
    M[5] = 1.0
    np.multiply(dfx, dfx, out=X[0])
    np.multiply(dfx, fx, out=X[1])
    np.multiply(fx, fx, out=X[2])
    X[3] = dfx
    X[4] = fx
    X[5] = 1.0
    return M.transpose(1, 0, 2), np.ascontiguousarray(X.transpose(1, 2, 0))


def _normal_equations(w, r, M, Xt, F, free_b):
    """Normal matrix sum_ij w_ij dmu_a dmu_b and gradient sum_ij r_ij dmu_a for (x, y, F[, b]).

    The model is separable, mu_ij = F fy_j fx_i + b, so dmu/dx = F fy (x) dfx,
    dmu/dy = F dfy (x) fx, dmu/dF = fy (x) fx, dmu/db = 1: every entry is a
    y-profile times the (n, k, k) weights times an x-profile. Batched products
    (M w) Xt and (M r) Xt give them all (M, Xt from :func:`_design`). `w` may
    be None (unit weights). Returns a dict of the upper triangle and the
    gradient as a list, float64 arrays (n,).
    """
    if w is None:
        W = np.broadcast_to(M.sum(axis=2, keepdims=True), M.shape)
    else:
        W = np.matmul(M, w)
    P = np.matmul(W, Xt).astype(np.float64, copy=False)  # (n, 6, 6)
    Q = np.matmul(np.matmul(M[:, 3:6], r), Xt).astype(np.float64, copy=False)  # (n, 3, 6)
    F2 = F * F
    J = {
        (0, 0): F2 * P[:, 0, 0], (0, 1): F2 * P[:, 1, 1], (0, 2): F * P[:, 0, 1],
        (1, 1): F2 * P[:, 2, 2], (1, 2): F * P[:, 1, 2], (2, 2): P[:, 0, 2],
    }
    g = [F * Q[:, 0, 3], F * Q[:, 1, 4], Q[:, 0, 4]]
    if free_b:
        J[0, 3] = F * P[:, 3, 3]
        J[1, 3] = F * P[:, 4, 4]
        J[2, 3] = P[:, 3, 4]
        J[3, 3] = P[:, 5, 5]
        g.append(Q[:, 2, 5])
    return J, g


def separable_fit(data, good, x, y, F, b, *, sigma, read_noise_e=None, free_b=True, max_iter=20, tol=1e-5, lam=1e-6,
                  work_dtype=None):
    """Fit mu_ij = F f(x_i, x) f(y_j, y) + b to a batch by Fisher scoring / Gauss-Newton.

    Parameters
    ----------
    data : ndarray (n, k, k)
        ROIs in electrons, masked pixels set to 0.
    good : ndarray of bool (n, k, k) or None
        Pixels used (None: all).
    x, y, F, b : ndarray (n,)
        Starting values (offsets in px, flux in e-, background in e-/pixel).
    sigma : float or (float, float)
        PSF radius sigma_g in pixels; a pair (sigma_x, sigma_y) for an
        elliptical (axis-aligned) PSF: the model stays separable, fx uses
        sigma_x and fy sigma_y.
    read_noise_e : float or None
        None: ordinary least squares (unit weights; Gauss-Newton). A number
        s: maximum likelihood under the shifted-Poisson model, i.e. weights
        1 / (mu_ij + s^2) re-evaluated every iteration (Fisher scoring; see
        ``mle.py``).
    free_b : bool
        Fit the background; otherwise it stays at `b`.
    max_iter : int
        Iteration limit.
    tol : float
        Converged when x and y move by less than `tol` px in an iteration.
    lam : float
        Levenberg-Marquardt damping of the Jacobi-scaled normal matrix.
    work_dtype : numpy dtype or None
        dtype of the (n, k, k) work arrays; None: float32 for float32 data,
        float64 otherwise. The small systems are always solved in float64.

    Returns
    -------
    dict
        ``x, y, F, b`` (n,), ``n_iter`` (n,), ``converged``, ``failed`` (bool (n,)).

    Notes
    -----
    Vectorised over the batch: rows that have converged are dropped from the
    working set and never change again. Each step is limited to 1 px in x and
    y and may not reduce F by more than 3/4. The (n, k, k) work arrays are
    allocated once and reused; all per-profile arrays are contiguous.
    """
    n, k, _ = data.shape
    sigma = check_sigma_psf("sigma", sigma)
    if work_dtype is None:
        ct = np.float32 if data.dtype == np.float32 else np.float64
    else:
        ct = np.dtype(work_dtype).type
    x = np.array(x, dtype=np.float64)
    y = np.array(y, dtype=np.float64)
    F = np.array(F, dtype=np.float64)
    b = np.array(b, dtype=np.float64)
    n_iter = np.zeros(n, dtype=np.int64)
    converged = np.zeros(n, dtype=bool)
    ok0 = np.isfinite(x) & np.isfinite(y) & np.isfinite(F) & np.isfinite(b)
    failed = ~ok0
    act = np.flatnonzero(ok0)
    D = data[act] if act.size < n else data
    D = D.astype(ct, copy=False)
    G = None if good is None else good[act].astype(ct)
    ax, ay, aF, ab = x[act], y[act], F[act], b[act]
    mle = read_noise_e is not None
    s2 = float(read_noise_e) ** 2 if mle else 0.0
    vfloor = 1e-3
    na = act.size
    Vbuf = np.empty((na, k, k), dtype=ct)
    Rbuf = np.empty((na, k, k), dtype=ct)
    for it in range(max_iter):
        if na == 0:
            break
        V, R = Vbuf[:na], Rbuf[:na]
        if isinstance(sigma, tuple):  # elliptical: x profiles with sigma_x, y profiles with sigma_y
            fx, dfx = gaussian_profiles(ax, k, sigma[0])
            fy, dfy = gaussian_profiles(ay, k, sigma[1])
        else:
            f, df = gaussian_profiles(np.concatenate([ax, ay]), k, sigma)  # x and y profiles in one call
            fx, fy, dfx, dfy = f[:na], f[na:], df[:na], df[na:]
        M, Xt = _design(fx, dfx, fy, dfy, ct)
        Fy = (aF[:, None] * fy).astype(ct)
        fxc = fx.astype(ct)[:, None, :]
        np.matmul(Fy[:, :, None], fxc, out=V)  # F fy_j fx_i (batched outer product)
        if mle:
            c = (ab + s2).astype(ct)
            V += c[:, None, None]  # v = mu + s^2
            if bool((c < vfloor).any() or (aF <= 0).any()):
                np.maximum(V, ct(vfloor), out=V)
                np.reciprocal(V, out=V)  # w
                np.matmul(Fy[:, :, None], fxc, out=R)  # general residual (D - mu) w
                R += ab.astype(ct)[:, None, None]
                np.subtract(D, R, out=R)
                R *= V
                if G is not None:
                    V *= G
                    R *= G
            else:
                np.reciprocal(V, out=V)  # w = 1 / (mu + s^2)
                if G is not None:
                    V *= G
                # (D - mu) w = (D + s^2) w - 1, since mu = v - s^2
                np.add(D, ct(s2), out=R)
                R *= V
                R -= 1.0 if G is None else G
            w = V
        else:
            np.subtract(D, V, out=R)
            if free_b or np.any(ab != 0):
                R -= ab.astype(ct)[:, None, None]
            if G is not None:
                R *= G
            w = G
        J, g = _normal_equations(w, R, M, Xt, aF, free_b)
        d = _chol_solve(J, g, lam)
        bad = ~np.isfinite(d).all(axis=1)
        d[bad] = 0.0
        big = np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1]))
        scale = np.where(big > 1.0, 1.0 / np.maximum(big, 1.0), 1.0)
        d *= scale[:, None]
        d[:, 2] = np.maximum(d[:, 2], -0.75 * aF)
        ax = ax + d[:, 0]
        ay = ay + d[:, 1]
        aF = aF + d[:, 2]
        if free_b:
            ab = ab + d[:, 3]
        done_c = (big < tol) & ~bad
        lost = bad | (np.abs(ax) > k) | (np.abs(ay) > k)
        x[act], y[act], F[act], b[act] = ax, ay, aF, ab
        n_iter[act] = it + 1
        converged[act[done_c]] = True
        failed[act[lost]] = True
        keep = ~(done_c | lost)
        if not keep.all():  # drop finished rows from the working set (one copy of D)
            act, ax, ay, aF, ab = act[keep], ax[keep], ay[keep], aF[keep], ab[keep]
            D = D[keep]
            if G is not None:
                G = G[keep]
            na = act.size
    return {"x": x, "y": y, "F": F, "b": b, "n_iter": n_iter, "converged": converged, "failed": failed}


def fisher_matrix(x, y, F, b, k, *, sigma, read_noise_e, free_b=True, good=None):
    """Fisher information of (x, y, F[, b]) per star under the shifted-Poisson model.

    I_ab = sum_ij dmu_a dmu_b / (mu_ij + s^2) over the k x k ROI (Winick 1986
    with the pixel-integrated Gaussian), shape (n, m, m) with m = 4 (free
    background) or 3, in units of the parameters (px, e-, e-/pixel).
    """
    x = np.atleast_1d(np.asarray(x, dtype=np.float64))
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    F = np.atleast_1d(np.asarray(F, dtype=np.float64))
    b = np.broadcast_to(np.asarray(b, dtype=np.float64), x.shape)
    n = x.size
    sx, sy = _sigma_xy(check_sigma_psf("sigma", sigma))
    fx, dfx = gaussian_profiles(x, k, sx)
    fy, dfy = gaussian_profiles(y, k, sy)
    mu = F[:, None, None] * fy[:, :, None] * fx[:, None, :] + b[:, None, None]
    w = 1.0 / np.maximum(np.maximum(mu, 0.0) + float(read_noise_e) ** 2, 1e-3)
    if good is not None:
        w = w * good
    M, Xt = _design(fx, dfx, fy, dfy, np.float64)
    J, _ = _normal_equations(w, np.zeros_like(w), M, Xt, F, free_b)
    m = 4 if free_b else 3
    out = np.empty((n, m, m))
    for a in range(m):
        for c in range(a, m):
            out[:, a, c] = out[:, c, a] = J[a, c]
    return out


def _start(data, flags, background):
    """CoG start and flux / background starting values for the fits."""
    xy, flags = _weighted_cog(data, flags)
    total = data.sum(axis=(1, 2), dtype=np.float64)
    b0 = 0.0 if background == "free" else background
    k = data.shape[-1]
    F0 = total - b0 * k * k
    return xy, flags, F0, b0


def _finish_fit(res, flags, k, dtype):
    xy = np.stack([res["x"], res["y"]], axis=1)
    failed = res["failed"] | ~np.isfinite(xy).all(axis=1) | ~(res["F"] > 0)
    already = (flags & (int(Flag.ALL_MASKED) | int(Flag.NONPOSITIVE_SUM))) != 0
    notconv = ~res["converged"] & ~failed
    with np.errstate(invalid="ignore"):
        left = (np.abs(xy) > k / 2).any(axis=1) & ~failed
    flags[failed & ~already] |= int(Flag.FIT_FAILED)
    flags[notconv & ~already] |= int(Flag.NOT_CONVERGED)
    flags[left] |= int(Flag.LEFT_ROI)
    nan = failed | notconv | left | already
    xy[nan] = np.nan
    return xy.astype(dtype, copy=False), flags, nan


class Lsq(EstimatorBase):
    """Batched least-squares fit of the pixel-integrated Gaussian (fast alternative to ILSQF).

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

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> est = Lsq(sigma_psf=0.6)
    >>> est(1e4 * PixelGaussian(0.6).stamp([0.3], [-0.1], 7)).round(6)
    array([[ 0.3, -0.1]])
    """

    name = "lsq"
    accepts_sigma_pair = True  # sigma_psf may be (sigma_x, sigma_y)

    def __init__(self, *, sigma_psf, background=0.0, tol=1e-6, max_iter=30):
        sigma_psf = check_sigma_psf("sigma_psf", sigma_psf)
        check_positive("tol", tol)
        self.sigma_psf = sigma_psf
        self.background = _background_setting(background)
        self.tol = float(tol)
        self.max_iter = check_count("max_iter", max_iter)
        self._settings = {"sigma_psf": self.sigma_psf, "background": self.background, "tol": self.tol, "max_iter": self.max_iter}

    def fit(self, rois, mask=None):
        """Full fit result: dict with ``xy`` (n, 2), ``flux``, ``background``, ``n_iter``, ``flags``."""
        return run_chunked(self._fit, rois, mask)

    def _fit(self, rois, mask):
        data, good, flags = prepare(rois, mask)
        n, k, _ = data.shape
        xy0, flags, F0, b0 = _start(data, flags, self.background)
        gmask = None if good.all() else good
        res = separable_fit(
            data, gmask, xy0[:, 0], xy0[:, 1], F0, np.full(n, b0), sigma=self.sigma_psf, read_noise_e=None,
            free_b=self.background == "free", max_iter=self.max_iter, tol=self.tol,
        )
        xy, flags, nan = _finish_fit(res, flags, k, data.dtype)
        F = np.where(nan, np.nan, res["F"])
        return {"xy": xy, "flux": F, "background": np.where(nan, np.nan, res["b"]), "n_iter": res["n_iter"], "flags": flags}

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        r = self.fit(rois, mask)
        return r["xy"], r["flags"]


class ILSQF(EstimatorBase):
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
        self.background = _background_setting(background)
        self.xatol = float(xatol)
        self.max_iter = check_count("max_iter", max_iter)
        self._settings = {"sigma_psf": self.sigma_psf, "background": self.background, "xatol": self.xatol, "max_iter": self.max_iter}

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        from scipy.optimize import minimize

        data, good, flags = prepare(rois, mask)
        n, k, _ = data.shape
        xy0, flags, F0, b0 = _start(data, flags, self.background)
        free_b = self.background == "free"
        res = {
            "x": np.full(n, np.nan), "y": np.full(n, np.nan), "F": np.full(n, np.nan), "b": np.full(n, np.nan),
            "converged": np.zeros(n, dtype=bool), "failed": np.zeros(n, dtype=bool),
        }
        edges = np.arange(k + 1, dtype=np.float64) - (k // 2 + 0.5)
        from scipy.special import ndtr

        sgx, sgy = _sigma_xy(self.sigma_psf)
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
        xy, flags, _ = _finish_fit(res, flags, k, data.dtype)
        return xy, flags
