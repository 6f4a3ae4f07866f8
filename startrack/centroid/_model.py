"""The separable pixel-integrated Gaussian model shared by the model fits (``lsq``, ``mle``).

Both fits describe a ROI by mu_ij = F f(x_i; x0, sigma_x) f(y_j; y0, sigma_y) + b
(paper Eq. 31, with the pixel-integrated profile f of Eq. 4 in the form of
``docs/paper_notes.md``, "Conventions" and errata 1-2; b is the background in
e-/pixel). Because the model separates, every derivative is an outer product
of 1-D profiles (:func:`startrack.psf.gaussian_profiles`). This module holds
what the fits share:

- :func:`sigma_xy` and :func:`background_setting`: the settings parsers;
- :func:`fit_start` and :func:`finish_fit`: the CoG start and the flagging of the result;
- :func:`separable_fit`: the batched Gauss-Newton / Fisher-scoring solver
  (least squares, or maximum likelihood when given the read noise);
- :func:`model_fisher_matrix`: the model's mean and derivatives at given
  parameters, handed to :func:`startrack.theory.fisher_matrix` (the one
  Fisher-matrix implementation) for the per-star Cramer-Rao bound.

The smeared (streaked) counterpart is :mod:`startrack.centroid._smeared`.
"""

from __future__ import annotations

__all__ = ["sigma_xy", "background_setting", "fit_start", "finish_fit", "separable_fit", "model_fisher_matrix"]

import numpy as np

from startrack._validate import check_finite, check_sigma_psf
from startrack.centroid.centre_of_gravity import weighted_cog
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.psf import gaussian_profiles
from startrack.theory import fisher_matrix

#: variance floor of the fits' pixel weights 1 / (mu + s^2), e-^2 (it matters only without read noise)
VARIANCE_FLOOR = 1e-3
#: stars per block in :func:`model_fisher_matrix`: keeps its (4, k, k, block) arrays in the CPU cache
#: (measured ~1.6x faster than one pass over 8192 stars); results do not depend on it
FISHER_BLOCK = 512


def sigma_xy(sigma):
    """(sigma_x, sigma_y) of a float or pair sigma setting (px)."""
    return (sigma, sigma) if np.ndim(sigma) == 0 else (sigma[0], sigma[1])


def background_setting(background):
    """'free' or a finite number (fixed background, electrons per pixel)."""
    if isinstance(background, str):
        if background != "free":
            raise ParameterError(f"`background` must be 'free' or a number (fixed value, e-/pixel), got {background!r}")
        return "free"
    check_finite("background", background)
    return float(background)


def fit_start(data, flags, background):
    """CoG start and flux / background starting values for the fits.

    Parameters
    ----------
    data : ndarray (n, k, k)
        Prepared ROIs (masked pixels 0), e-.
    flags : ndarray of int64 (n,)
        Flags so far; NONPOSITIVE_SUM is added where the CoG has no light.
    background : "free" or float
        The background setting (e-/pixel); "free" starts from 0.

    Returns
    -------
    xy : ndarray (n, 2)
        CoG offsets (px), NaN where undefined.
    flags : ndarray of int64 (n,)
    F0 : ndarray (n,)
        ROI sum minus the background, e-.
    b0 : float
        Starting (or fixed) background, e-/pixel.
    """
    xy, flags = weighted_cog(data, flags)
    total = data.sum(axis=(1, 2), dtype=np.float64)
    b0 = 0.0 if background == "free" else background
    k = data.shape[-1]
    F0 = total - b0 * k * k
    return xy, flags, F0, b0


def finish_fit(res, flags, k, dtype):
    """Flag a :func:`separable_fit` result and blank the rows that are not estimates.

    FIT_FAILED: the solver failed, the estimate is not finite or the flux is
    not positive; NOT_CONVERGED: the iteration limit; LEFT_ROI: |x| or |y| >
    k / 2. Rows already ALL_MASKED / NONPOSITIVE_SUM keep only those flags.

    Returns
    -------
    xy : ndarray (n, 2) of `dtype`
        Offsets (px), NaN on flagged rows.
    flags : ndarray of int64 (n,)
    nan : ndarray of bool (n,)
        The rows set to NaN.
    """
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


def separable_fit(data, good, x, y, F, b, *, sigma, read_noise_e=None, free_b=True, max_iter=20, tol=1e-5, lam=1e-6):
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
        :class:`startrack.centroid.Mle`).
    free_b : bool
        Fit the background; otherwise it stays at `b`.
    max_iter : int
        Iteration limit.
    tol : float
        Converged when x and y move by less than `tol` px in an iteration.
    lam : float
        Levenberg-Marquardt damping of the Jacobi-scaled normal matrix.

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
    ct = np.float32 if data.dtype == np.float32 else np.float64  # (n, k, k) work arrays; small systems in float64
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
    vfloor = VARIANCE_FLOOR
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


def model_fisher_matrix(x, y, F, b, k, *, sigma, read_noise_e, free_b=True, good=None):
    """Fisher information of (x, y, F[, b]) per star under the shifted-Poisson model.

    Builds the model mean mu_ij and its derivatives over the k x k ROI at the
    given parameters and hands them to :func:`startrack.theory.fisher_matrix`:
    I_ab = sum_ij dmu_a dmu_b / (mu_ij + s^2) (Winick 1986; the bound of
    ``docs/paper_notes.md``, "The Cramer-Rao lower bound", here over the ROI's
    pixels and with flux and background as parameters too).

    Parameters
    ----------
    x, y : array_like (n,)
        Centre offsets from the ROI centre pixel, px.
    F : array_like (n,)
        Flux, e-.
    b : float or array_like (n,)
        Background, e-/pixel (a fitted value may be negative; mu is clipped at 0).
    k : int
        ROI size, px.
    sigma : float or (float, float)
        PSF radius sigma_g, px, or (sigma_x, sigma_y).
    read_noise_e : float
        Pixel noise s, e-.
    free_b : bool
        Include the background as a fourth parameter.
    good : ndarray of bool (n, k, k), optional
        Pixels that count (None: all).

    Returns
    -------
    ndarray (n, m, m)
        m = 4 (x, y, F, b) or 3 (x, y, F), in units of 1 / (px, e-, e-/pixel)^2.
    """
    x = np.atleast_1d(np.asarray(x, dtype=np.float64))
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    F = np.atleast_1d(np.asarray(F, dtype=np.float64))
    b = np.broadcast_to(np.asarray(b, dtype=np.float64), x.shape)
    n = x.size
    sx, sy = sigma_xy(check_sigma_psf("sigma", sigma))
    # (k, n) profiles: the star is the fast axis, so every product below is one long contiguous pass
    fx, dfx = (np.ascontiguousarray(p.T) for p in gaussian_profiles(x, k, sx))
    fy, dfy = (np.ascontiguousarray(p.T) for p in gaussian_profiles(y, k, sy))
    Ffy, Fdfy = F * fy, F * dfy
    m = 4 if free_b else 3
    # the fits' weight 1 / max(max(mu, 0) + s^2, floor), written as a floor on mu
    mu_floor = max(0.0, VARIANCE_FLOOR - float(read_noise_e) ** 2)
    out = np.empty((n, m, m))
    nb = min(FISHER_BLOCK, n)
    dmu_buf = np.empty((m, k, k, nb))  # parameter, y pixel, x pixel, star
    mu_buf = np.empty((k, k, nb))
    if free_b:
        dmu_buf[3] = 1.0  # dmu/db
    for i in range(0, n, FISHER_BLOCK):  # blocks of stars that stay in the CPU cache
        s = slice(i, min(i + FISHER_BLOCK, n))
        nb = s.stop - s.start
        dmu, mu = dmu_buf[..., :nb], mu_buf[..., :nb]
        np.multiply(Ffy[:, None, s], dfx[None, :, s], out=dmu[0])  # dmu/dx = F fy (x) dfx
        np.multiply(Fdfy[:, None, s], fx[None, :, s], out=dmu[1])  # dmu/dy = F dfy (x) fx
        np.multiply(fy[:, None, s], fx[None, :, s], out=dmu[2])  # dmu/dF = fy (x) fx
        np.multiply(Ffy[:, None, s], fx[None, :, s], out=mu)
        mu += b[s]
        np.maximum(mu, mu_floor, out=mu)
        d = dmu if good is None else dmu * good[s].transpose(1, 2, 0)
        out[s] = fisher_matrix(mu.reshape(k * k, nb).T, d.reshape(m, k * k, nb).transpose(2, 0, 1), read_noise_e)
    return out
