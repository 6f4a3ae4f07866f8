"""The smeared (streaked) spot model shared by the model fits (``lsq``, ``mle``) with ``smear_px``.

A star that moves by (dx, dy) px during the exposure is fitted with
mu_ij = F m_ij(x0, y0, dx, dy) + b, where m is the smeared, pixel-integrated
Gaussian of :func:`startrack.theory.smeared_spot` (the time average of the
paper's Eq. 4 spot along the path, on the quadrature of
:func:`startrack.psf.smear_nodes`) and (x0, y0) the mid-exposure position;
optionally (dx, dy) are two more parameters. This module holds the settings
parser (:func:`smear_setting`), the batched solver (:func:`smeared_fit`), the
per-star Fisher matrix (:func:`smeared_fisher_matrix`, through
:func:`startrack.theory.fisher_matrix`) and the whole fit of a batch
(:func:`fit_smeared_rois`).
"""

from __future__ import annotations

__all__ = [
    "smeared_fit", "smeared_fisher_matrix", "canonical_smear", "smear_setting", "smear_repr", "run_rows",
    "streak_cut", "fit_smeared_rois", "fit_nodes", "SMEAR_BLOCK_ELEMENTS", "FIT_SMEAR_MIN_PX",
]

import numpy as np

from startrack._validate import check_sigma_psf
from startrack.centroid._batch import CHUNK, as_roi_batch, run_chunked
from startrack.centroid._model import VARIANCE_FLOOR, finish_fit, fit_start, sigma_xy
from startrack.centroid.streak import streak_moments
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.psf import smear_nodes
from startrack.theory import check_smear_px, fisher_matrix, smeared_spot, streak_directions

#: float64 elements of the (rows, time nodes, pixels) profile arrays of one block of :func:`smeared_fit`
SMEAR_BLOCK_ELEMENTS = 3e6
#: shortest streak the time rule of a streak-vector fit uses, px (a zero streak has no d mu / d smear)
FIT_SMEAR_MIN_PX = 1.0
#: time rule of the fits: Gauss-Legendre panels of FIT_PANEL_SIGMA * sigma_psf px with FIT_ORDER points
#: (the model within 2e-6 of its peak of the converged rule for sigma_psf >= 0.5 px, 2.5x fewer nodes
#: than the renderer's rule at sigma_psf = 0.6 px)
FIT_PANEL_SIGMA = 1.6
FIT_ORDER = 4


def fit_nodes(length, sigma):
    """Time nodes and weights (:func:`startrack.psf.smear_nodes`) of the fits for a streak of `length` px."""
    return smear_nodes(length, panel_px=FIT_PANEL_SIGMA * min(sigma_xy(sigma)), order=FIT_ORDER)


def _solve_scaled(J, g, lam):
    """Solve (J + lam diag J) d = g for a batch of small SPD systems (n, p, p); NaN rows where that fails."""
    n, p, _ = J.shape
    idx = np.arange(p)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        diag = J[:, idx, idx]
        bad = ~(np.isfinite(J).all(axis=(1, 2)) & np.isfinite(g).all(axis=1) & (diag > 0).all(axis=1))
        s = np.where(bad[:, None], 1.0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)))
        A = J * s[:, :, None] * s[:, None, :]
        A[:, idx, idx] += lam
        A[bad] = np.eye(p)
        rhs = np.where(bad[:, None], 0.0, g * s)
        try:
            d = np.linalg.solve(A, rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a singular row: solve one by one
            d = np.empty((n, p))
            for i in range(n):
                try:
                    d[i] = np.linalg.solve(A[i], rhs[i])
                except np.linalg.LinAlgError:
                    d[i] = np.nan
        d = d * s
    d[bad] = np.nan
    return d


def canonical_smear(dx, dy):
    """The streak vector with dx > 0 (or dx == 0, dy >= 0): a streak and its reverse give the same image."""
    flip = (dx < 0) | ((dx == 0) & (dy < 0))
    return np.where(flip, -dx, dx), np.where(flip, -dy, dy)


def _smeared_block(D, G, x, y, F, b, dx, dy, *, sigma, s2, mle, free_b, fit_smear, max_iter, tol, lam):
    """Fisher scoring / Gauss-Newton on one block of rows; returns the final values and the status."""
    n, k, _ = D.shape
    kk = k * k
    n_iter = np.zeros(n, dtype=np.int64)
    converged = np.zeros(n, dtype=bool)
    failed = np.zeros(n, dtype=bool)
    act = np.arange(n)
    ax, ay, aF, ab, adx, ady = x.copy(), y.copy(), F.copy(), b.copy(), dx.copy(), dy.copy()
    Da = D
    Ga = G
    for it in range(max_iter):
        na = act.size
        if na == 0:
            break
        length = float(np.hypot(adx, ady).max())
        nodes = fit_nodes(max(length, FIT_SMEAR_MIN_PX) if fit_smear else length, sigma)
        unit, dunit = smeared_spot(ax, ay, np.stack([adx, ady], axis=1), k, sigma, smear_deriv=fit_smear,
                                   nodes=nodes)
        mu = aF[:, None, None] * unit + ab[:, None, None]
        if mle:
            W = 1.0 / np.maximum(np.maximum(mu, 0.0) + s2, VARIANCE_FLOOR)
            if Ga is not None:
                W *= Ga
        else:
            W = np.ones_like(mu) if Ga is None else Ga.astype(np.float64)
        R = (Da - mu) * W
        cols = [aF[:, None, None] * dunit[:, 0], aF[:, None, None] * dunit[:, 1], unit]
        if free_b:
            cols.append(np.ones_like(unit))
        if fit_smear:
            cols += [aF[:, None, None] * dunit[:, 2], aF[:, None, None] * dunit[:, 3]]
        A = np.stack(cols, axis=1).reshape(na, len(cols), kk)
        J = np.matmul(A * W.reshape(na, 1, kk), A.transpose(0, 2, 1))
        g = np.matmul(A, R.reshape(na, kk, 1))[..., 0]
        d = _solve_scaled(J, g, lam)
        bad = ~np.isfinite(d).all(axis=1)
        d[bad] = 0.0
        big = np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1]))
        step = big.copy()
        if fit_smear:
            bigs = np.maximum(np.abs(d[:, -2]), np.abs(d[:, -1]))
            step = np.maximum(big, bigs / 2.0)  # streak components may move 2 px per step
            big = np.maximum(big, bigs)
        scale = np.where(step > 1.0, 1.0 / np.maximum(step, 1.0), 1.0)
        d *= scale[:, None]
        d[:, 2] = np.maximum(d[:, 2], -0.75 * aF)
        ax = ax + d[:, 0]
        ay = ay + d[:, 1]
        aF = aF + d[:, 2]
        if free_b:
            ab = ab + d[:, 3]
        if fit_smear:
            adx = adx + d[:, -2]
            ady = ady + d[:, -1]
        if fit_smear:  # a streak much shorter than the PSF has an undetermined vector: converged on x, y alone
            pos = np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1]))
            done_c = ((pos < tol) & ((bigs < tol) | (np.hypot(adx, ady) < FIT_SMEAR_MIN_PX))) & ~bad
        else:
            done_c = (big < tol) & ~bad
        lost = bad | (np.abs(ax) > k) | (np.abs(ay) > k) | (np.hypot(adx, ady) > 2 * k)
        x[act], y[act], F[act], b[act], dx[act], dy[act] = ax, ay, aF, ab, adx, ady
        n_iter[act] = it + 1
        converged[act[done_c]] = True
        failed[act[lost]] = True
        keep = ~(done_c | lost)
        if not keep.all():
            act = act[keep]
            ax, ay, aF, ab, adx, ady = ax[keep], ay[keep], aF[keep], ab[keep], adx[keep], ady[keep]
            Da = Da[keep]
            if Ga is not None:
                Ga = Ga[keep]
    return n_iter, converged, failed


def smeared_fit(data, good, x, y, F, b, smear, *, sigma, read_noise_e=None, free_b=True, fit_smear=False,
                max_iter=30, tol=1e-5, lam=1e-6):
    """Fit the smeared spot mu_ij = F m_ij(x, y, dx, dy) + b (:func:`startrack.theory.smeared_spot`) to a batch.

    Parameters
    ----------
    data : ndarray (n, k, k)
        ROIs in electrons, masked pixels set to 0.
    good : ndarray of bool (n, k, k) or None
        Pixels used (None: all).
    x, y, F, b : ndarray (n,)
        Starting values: mid-exposure offsets (px), flux (e-), background (e-/pixel).
    smear : ndarray (n, 2)
        Streak vectors (dx, dy), px: known values, or the start when `fit_smear`.
    sigma : float or (float, float)
        PSF radius sigma_g, px.
    read_noise_e : float or None
        None: least squares (unit weights); a number: maximum likelihood
        under the shifted-Poisson model (weights 1 / (mu + s^2), Fisher
        scoring), as :func:`separable_fit`.
    free_b : bool
        Fit the background.
    fit_smear : bool
        Also fit the streak vector (two more parameters).
    max_iter, tol, lam
        As :func:`separable_fit` (tol also applies to the streak components).

    Returns
    -------
    dict
        ``x, y, F, b, dx, dy`` (n,) (the streak in canonical sign, see
        :func:`canonical_smear`), ``n_iter``, ``converged``, ``failed``.

    Notes
    -----
    The smeared model is a sum of rank-one terms over the time nodes, so it
    no longer separates; each iteration evaluates the model and its
    derivatives by batched matrix products over the time nodes, in blocks
    of rows small enough for the (rows, nodes, k) profile arrays. Each step
    is limited to 1 px in x and y (2 px in the streak components) and may
    not reduce F by more than 3/4.
    """
    n, k, _ = data.shape
    sigma = check_sigma_psf("sigma", sigma)
    out = {key: np.array(v, dtype=np.float64) for key, v in
           (("x", x), ("y", y), ("F", F), ("b", b), ("dx", smear[:, 0]), ("dy", smear[:, 1]))}
    n_iter = np.zeros(n, dtype=np.int64)
    converged = np.zeros(n, dtype=bool)
    ok0 = np.isfinite(np.stack([out[q] for q in ("x", "y", "F", "b", "dx", "dy")])).all(axis=0)
    failed = ~ok0
    act = np.flatnonzero(ok0)
    mle = read_noise_e is not None
    s2 = float(read_noise_e) ** 2 if mle else 0.0
    if act.size:
        length = float(np.hypot(out["dx"][act], out["dy"][act]).max())
        m = fit_nodes(max(1.5 * length + 2.0, FIT_SMEAR_MIN_PX) if fit_smear else length, sigma)[0].size
        block = max(8, int(SMEAR_BLOCK_ELEMENTS // (m * k)))
        for i in range(0, act.size, block):
            rows = act[i : i + block]
            vals = [out[q][rows] for q in ("x", "y", "F", "b", "dx", "dy")]
            G = None if good is None else good[rows]
            it, conv, fail = _smeared_block(
                data[rows].astype(np.float64), G, *vals, sigma=sigma, s2=s2, mle=mle, free_b=free_b,
                fit_smear=fit_smear, max_iter=max_iter, tol=tol, lam=lam,
            )
            for q, v in zip(("x", "y", "F", "b", "dx", "dy"), vals):
                out[q][rows] = v
            n_iter[rows], converged[rows], failed[rows] = it, conv, fail
    if fit_smear:
        out["dx"], out["dy"] = canonical_smear(out["dx"], out["dy"])
    out.update(n_iter=n_iter, converged=converged, failed=failed)
    return out


def smeared_fisher_matrix(x, y, F, b, smear, k, *, sigma, read_noise_e, free_b=True, fit_smear=False, good=None):
    """Fisher information of (x, y, F[, b][, dx, dy]) per star for the smeared model (shifted-Poisson).

    The smeared counterpart of :func:`model_fisher_matrix`: the model mean
    and derivatives of :func:`startrack.theory.smeared_spot` over the k x k
    ROI, handed to :func:`startrack.theory.fisher_matrix`.

    Parameters
    ----------
    x, y, F, b : array_like (n,)
        Mid-exposure offsets (px), flux (e-), background (e-/pixel).
    smear : array_like (n, 2)
        Streak vectors (dx, dy), px.
    k : int
        ROI size, px.
    sigma : float or (float, float)
        PSF radius sigma_g, px.
    read_noise_e : float
        Pixel noise, e-.
    free_b, fit_smear : bool
        Include the background, and the streak vector, as parameters.
    good : ndarray of bool (n, k, k), optional
        Pixels that count.

    Returns
    -------
    ndarray (n, m, m)
        m = 3 + free_b + 2 fit_smear, parameters in the order (x, y, F[, b][, dx, dy]).
    """
    x = np.atleast_1d(np.asarray(x, dtype=np.float64))
    y = np.atleast_1d(np.asarray(y, dtype=np.float64))
    F = np.atleast_1d(np.asarray(F, dtype=np.float64))
    b = np.broadcast_to(np.asarray(b, dtype=np.float64), x.shape)
    smear = np.broadcast_to(np.asarray(smear, dtype=np.float64), (x.size, 2))
    n = x.size
    m = 3 + int(free_b) + 2 * int(fit_smear)
    out = np.empty((n, m, m))
    if n == 0:
        return out
    length = float(np.hypot(smear[:, 0], smear[:, 1]).max())
    nodes = fit_nodes(max(length, FIT_SMEAR_MIN_PX) if fit_smear else length, sigma)
    block = max(8, int(SMEAR_BLOCK_ELEMENTS // (nodes[0].size * k)))
    mu_floor = max(0.0, VARIANCE_FLOOR - float(read_noise_e) ** 2)
    for i in range(0, n, block):
        s = slice(i, min(i + block, n))
        nb = s.stop - s.start
        unit, dunit = smeared_spot(x[s], y[s], smear[s], k, sigma, smear_deriv=fit_smear, nodes=nodes)
        Fc = F[s, None, None]
        cols = [Fc * dunit[:, 0], Fc * dunit[:, 1], unit]
        if free_b:
            cols.append(np.ones_like(unit))
        if fit_smear:
            cols += [Fc * dunit[:, 2], Fc * dunit[:, 3]]
        dmu = np.stack(cols, axis=1)
        if good is not None:
            dmu = dmu * good[s][:, None]
        mu = np.maximum(Fc * unit + b[s, None, None], mu_floor)
        out[s] = fisher_matrix(mu.reshape(nb, k * k), dmu.reshape(nb, m, k * k), read_noise_e)
    return out


def smear_setting(smear_px):
    """None (static model), "fit" (fit the streak vector) or a checked (1, 2) / (n, 2) array of streak vectors, px."""
    if smear_px is None:
        return None
    if isinstance(smear_px, str):
        if smear_px != "fit":
            raise ParameterError(
                "`smear_px` must be None, 'fit', a streak vector (dx, dy) px or an (n, 2) array of them, "
                f"got {smear_px!r}")
        return "fit"
    return check_smear_px("smear_px", smear_px)


def smear_repr(smear):
    """A short form of a :func:`smear_setting` value for an estimator's repr."""
    if smear is None or isinstance(smear, str):
        return smear
    return tuple(float(v) for v in smear[0]) if smear.shape[0] == 1 else f"<{smear.shape[0]} x 2 array>"


def run_rows(fn, rois, mask, smear):
    """:func:`startrack.centroid._batch.run_chunked` for a per-row setting: ``fn(rois, mask, smear)`` per chunk.

    `smear` is None, "fit", a (1, 2) array (passed whole to every chunk) or
    an (n, 2) array, which must have one row per ROI (ShapeError otherwise)
    and is cut with the ROIs.
    """
    per_row = isinstance(smear, np.ndarray) and smear.shape[0] > 1
    if not per_row:
        return run_chunked(lambda r, m: fn(r, m, smear), rois, mask)
    arr = as_roi_batch(rois)
    if smear.shape[0] != arr.shape[0]:
        raise ShapeError(f"`smear_px` has {smear.shape[0]} rows but `rois` holds {arr.shape[0]} ROIs; give one "
                         "streak vector (dx, dy) px per ROI, or one pair for all")
    if mask is not None and np.shape(mask) != arr.shape:
        raise ShapeError(f"`mask` must have the shape of `rois` {arr.shape}, got {np.shape(mask)}")
    n = arr.shape[0]
    m = None if mask is None else np.asarray(mask)
    parts = [fn(arr[i : i + CHUNK], None if m is None else m[i : i + CHUNK], smear[i : i + CHUNK])
             for i in range(0, n, CHUNK)]
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}


def streak_cut(x, y, smear, k, sigma, n_sigma=2.0):
    """True where an end of the streak, widened by `n_sigma` PSF radii, lies outside the k x k ROI."""
    sx, sy = sigma_xy(sigma)
    hx = 0.5 * np.abs(smear[:, 0]) + n_sigma * sx
    hy = 0.5 * np.abs(smear[:, 1]) + n_sigma * sy
    with np.errstate(invalid="ignore"):
        return (np.abs(x) + hx > k / 2) | (np.abs(y) + hy > k / 2)


def fit_smeared_rois(data, good, flags, *, background, smear, sigma, read_noise_e, max_iter, tol, return_crlb):
    """Fit the smeared model to prepared ROIs: the shared body of ``mle`` and ``lsq`` with ``smear_px``.

    Starts from :func:`startrack.centroid.streak.streak_moments` (the
    moment-based streak centroid, and the streak vector when it is fitted),
    runs :func:`smeared_fit`, flags the result (:func:`finish_fit`, plus
    STREAK_CUT where the streak does not fit the ROI, the estimate kept) and,
    with `return_crlb` and a read noise, the per-star bound from
    :func:`smeared_fisher_matrix`.

    Returns
    -------
    dict
        ``xy``, ``flux``, ``background``, ``smear_px`` (n, 2), ``n_iter``,
        ``flags``, and with `return_crlb`: ``crlb`` (n, 2) on (x, y),
        ``crlb_streak`` (n, 2) along and across the streak, and when the
        streak is fitted ``smear_crlb`` (n, 2) on (dx, dy); px.
    """
    n, k, _ = data.shape
    fit_smear = isinstance(smear, str)
    xy0, flags, F0, b0 = fit_start(data, flags, background)
    xs, sm, _ = streak_moments(data, flags.copy(), smear=None if fit_smear else smear,
                               sigma=sigma if not fit_smear else None)
    start = np.where(np.isfinite(xs), xs, xy0)
    if fit_smear:
        d0 = np.where(np.isfinite(sm), sm, 0.0)
        short = np.hypot(d0[:, 0], d0[:, 1]) < FIT_SMEAR_MIN_PX  # no information on the direction of a dot
        d0[short] = (FIT_SMEAR_MIN_PX, 0.0)
    else:
        d0 = np.array(np.broadcast_to(smear, (n, 2)), dtype=np.float64)
    gmask = None if good.all() else good
    free_b = background == "free"
    res = smeared_fit(data, gmask, start[:, 0], start[:, 1], F0, np.full(n, b0), d0, sigma=sigma,
                      read_noise_e=read_noise_e, free_b=free_b, fit_smear=fit_smear, max_iter=max_iter, tol=tol)
    xy, flags, nan = finish_fit(res, flags, k, data.dtype)
    d_out = np.stack([res["dx"], res["dy"]], axis=1)
    cut = streak_cut(res["x"], res["y"], d_out, k, sigma) & ~nan
    flags[cut] |= int(Flag.STREAK_CUT)
    if fit_smear:
        d_out[nan] = np.nan
    out = {
        "xy": xy, "flux": np.where(nan, np.nan, res["F"]), "background": np.where(nan, np.nan, res["b"]),
        "smear_px": d_out, "n_iter": res["n_iter"], "flags": flags,
    }
    if return_crlb:
        crlb = np.full((n, 2), np.nan)
        along = np.full((n, 2), np.nan)
        scrlb = np.full((n, 2), np.nan)
        ok = ~nan
        if ok.any():
            J = smeared_fisher_matrix(
                res["x"][ok], res["y"][ok], res["F"][ok], res["b"][ok], d_out[ok], k, sigma=sigma,
                read_noise_e=read_noise_e, free_b=free_b, fit_smear=fit_smear,
                good=None if gmask is None else gmask[ok],
            )
            with np.errstate(invalid="ignore"):
                cov = np.linalg.inv(J)
                crlb[ok] = np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], axis=1))
                e = streak_directions(d_out[ok])
                c2 = cov[:, :2, :2]
                va = np.einsum("ni,nij,nj->n", e, c2, e)
                ec = np.stack([-e[:, 1], e[:, 0]], axis=1)
                vc = np.einsum("ni,nij,nj->n", ec, c2, ec)
                along[ok] = np.sqrt(np.stack([va, vc], axis=1))
                if fit_smear:
                    scrlb[ok] = np.sqrt(np.stack([cov[:, -2, -2], cov[:, -1, -1]], axis=1))
        out["crlb"] = crlb
        out["crlb_streak"] = along
        if fit_smear:
            out["smear_crlb"] = scrlb
    return out
