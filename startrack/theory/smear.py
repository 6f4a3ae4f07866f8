"""The smeared (streaked) spot: its pixel-integrated mean, derivatives and Cramer-Rao bound.

A star whose image moves uniformly by the streak vector d = (dx, dy) px
during the exposure deposits, per pixel, the time average of the static
pixel-integrated Gaussian (paper Eq. 4, ``docs/paper_notes.md``,
"Conventions") along its path:

    mu_ij = Np * integral_{-1/2}^{1/2} f(x_i, x0 + u dx) f(y_j, y0 + u dy) du,

with (x0, y0) the position at mid-exposure. The time integral is evaluated
with the composite Gauss-Legendre rule of :func:`startrack.psf.smear_nodes`
(the same rule the renderer uses), so mu_ij = Np sum_k w_k f(x_i, x0 + u_k dx)
f(y_j, y0 + u_k dy), and its derivatives follow term by term:
d mu / d x0 = Np sum_k w_k f'(x_i, .) f(y_j, .) and d mu / d dx = Np sum_k
w_k u_k f'(x_i, .) f(y_j, .).

:func:`smeared_spot` gives that model over a k x k grid for many spots at
once (the model fits of :mod:`startrack.centroid` use it);
:func:`smeared_crlb` is the Cramer-Rao bound on the mid-exposure position
along and across the streak, from the Fisher matrix of
:func:`startrack.theory.fisher_matrix` (Winick 1986). With no smear it is
the bound of :func:`startrack.theory.crlb`.
"""

from __future__ import annotations

__all__ = ["check_smear_px", "smeared_spot", "smeared_crlb", "streak_directions"]

import numpy as np

from startrack._validate import as_real, check_count, check_odd_roi, check_sigma_psf
from startrack.errors import ParameterError, ShapeError
from startrack.limits import check_memory
from startrack.psf import gaussian_profiles, smear_nodes
from startrack.theory._common import as_noise, as_photons, as_sigma
from startrack.theory.fisher import fisher_matrix

#: float64 elements of one block of the (spots, nodes, pixels) profile arrays of :func:`smeared_spot`
_BLOCK_ELEMENTS = 4e6


def check_smear_px(name: str, smear_px, n=None) -> np.ndarray:
    """A streak vector (dx, dy) px or one per spot, checked, as a float (m, 2) array.

    Parameters
    ----------
    name : str
        Parameter name for the error messages.
    smear_px : array_like (2,) or (n, 2)
        Image motion during the exposure, px: one pair for all spots, or one
        per spot.
    n : int, optional
        Number of spots; an (m, 2) array must then have m == n.

    Returns
    -------
    ndarray (1, 2) or (n, 2)
        Finite float64 values.

    Raises
    ------
    ParameterError
        Not numbers, or NaN / inf.
    ShapeError
        Not (2,) or (n, 2).
    """
    arr = as_real(name, smear_px)
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 2 or (n is not None and arr.shape[0] not in (1, n)):
        want = "(2,) or (n, 2)" if n is None else f"(2,) or ({n}, 2)"
        raise ShapeError(f"`{name}` must be a streak vector (dx, dy) px of shape {want}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        bad = arr[~np.isfinite(arr).all(axis=1)][:3].tolist()
        raise ParameterError(f"`{name}` must hold finite streak vectors (dx, dy) px (no NaN or inf), got {bad}")
    return arr.astype(np.float64, copy=False)


def streak_directions(smear_px) -> np.ndarray:
    """Unit vectors along the streaks, shape (n, 2); (1, 0) (the x axis) for a zero streak.

    Parameters
    ----------
    smear_px : array_like (n, 2)
        Streak vectors (dx, dy), px.
    """
    d = np.atleast_2d(np.asarray(smear_px, dtype=np.float64))
    length = np.hypot(d[:, 0], d[:, 1])
    e = np.empty_like(d)
    zero = length == 0
    with np.errstate(invalid="ignore", divide="ignore"):
        e[:] = d / length[:, None]
    e[zero] = (1.0, 0.0)
    return e


def _sigma_pair(sigma_psf):
    s = check_sigma_psf("sigma_psf", sigma_psf)
    return (s, s) if np.ndim(s) == 0 else s


def smeared_spot(x0, y0, smear_px, k, sigma_psf, *, deriv: bool = True, smear_deriv: bool = False, nodes=None):
    """Mean of a unit-flux smeared, pixel-integrated Gaussian over a k x k grid, and its derivatives.

    Parameters
    ----------
    x0, y0 : array_like (n,)
        Mid-exposure centres as offsets from the grid's centre pixel, px.
    smear_px : array_like (2,) or (n, 2)
        Streak vectors (dx, dy), px (the motion during the exposure).
    k : int
        Grid size (pixels per side); pixel centres at -(k // 2) ... k // 2.
    sigma_psf : float or (float, float)
        PSF radius sigma_g, px (or (sigma_x, sigma_y), axis-aligned).
    deriv : bool
        Also return the derivatives with respect to x0 and y0.
    smear_deriv : bool
        Also return the derivatives with respect to dx and dy (needs `deriv`).
    nodes : (u, w), optional
        Time nodes in [-1/2, 1/2] and weights summing to 1; default
        :func:`startrack.psf.smear_nodes` of the longest streak of the batch
        (every streak then gets at least the accuracy that rule promises).

    Returns
    -------
    mu : ndarray (n, k, k)
        Share of the spot's light per pixel, rows y, columns x (sums to ~1
        when the grid holds the whole streak).
    dmu : ndarray (n, p, k, k), only if `deriv`
        d mu / d (x0, y0) (p = 2) or d mu / d (x0, y0, dx, dy) (p = 4), 1/px.

    Examples
    --------
    >>> mu = smeared_spot([0.0], [0.0], (6.0, 0.0), 15, 0.6, deriv=False)
    >>> round(float(mu.sum()), 9), round(float(mu[0, 6:9, 3:12].sum()), 3)  # the 3 x 9 pixels around the streak
    (1.0, 0.987)
    """
    x0 = np.atleast_1d(np.asarray(as_real("x0", x0), dtype=np.float64)).ravel()
    y0 = np.atleast_1d(np.asarray(as_real("y0", y0), dtype=np.float64)).ravel()
    if x0.shape != y0.shape:
        raise ShapeError(f"`x0` and `y0` must have the same shape, got {x0.shape} and {y0.shape}")
    n = x0.size
    d = np.broadcast_to(check_smear_px("smear_px", smear_px, n), (n, 2))
    k = check_count("k", k)
    sx, sy = _sigma_pair(sigma_psf)
    if smear_deriv and not deriv:
        raise ParameterError("`smear_deriv`=True needs `deriv`=True")
    if nodes is None:
        u, w = smear_nodes(float(np.hypot(d[:, 0], d[:, 1]).max()) if n else 0.0)
    else:
        u, w = (np.asarray(a, dtype=np.float64).ravel() for a in nodes)
        if u.shape != w.shape or u.size == 0:
            raise ShapeError(f"`nodes` must be two arrays (u, w) of one length, got {u.shape} and {w.shape}")
    m = u.size
    p = (4 if smear_deriv else 2) if deriv else 0
    check_memory(f"smeared_spot of {n} spots ({k}x{k} pixels)", 8.0 * n * k * k * (1 + p), hint="use fewer spots")
    mu = np.empty((n, k, k))
    dmu = np.empty((n, p, k, k)) if deriv else None
    block = max(1, int(_BLOCK_ELEMENTS // (m * k)))
    for i in range(0, n, block):  # blocks of spots: the (block, m, k) profiles stay small
        s = slice(i, min(i + block, n))
        nb = s.stop - s.start
        cx = (x0[s, None] + u[None, :] * d[s, 0, None]).ravel()
        cy = (y0[s, None] + u[None, :] * d[s, 1, None]).ravel()
        fx, dfx = (a.reshape(nb, m, k) for a in gaussian_profiles(cx, k, sx))
        fy, dfy = (a.reshape(nb, m, k) for a in gaussian_profiles(cy, k, sy))
        wfy = (w[None, :, None] * fy).transpose(0, 2, 1)  # (nb, k_y, m)
        np.matmul(wfy, fx, out=mu[s])
        if deriv:
            wdfy = (w[None, :, None] * dfy).transpose(0, 2, 1)
            np.matmul(wfy, dfx, out=dmu[s, 0])
            np.matmul(wdfy, fx, out=dmu[s, 1])
            if smear_deriv:
                np.matmul(wfy * u[None, None, :], dfx, out=dmu[s, 2])
                np.matmul(wdfy * u[None, None, :], fx, out=dmu[s, 3])
    return (mu, dmu) if deriv else mu


def _periodic_full_nodes(n_half: int):
    """Midpoint nodes of the full period [-1/2, 1/2]: +-(j + 1/2) / (2 n_half), j < n_half."""
    j = np.arange(2 * n_half)
    return (j + 0.5) / (2.0 * n_half) - 0.5


def _n_quad_for(sigma: float) -> int:
    """Nodes per half period for the position average (as :func:`startrack.theory.crlb` uses)."""
    return int(np.clip(np.ceil(3.5 / sigma), 4, 64))


def _bound_one(npv, sg, s, b, d, xs, ys, roi, fit_flux, fit_background):
    """(along, across) variance bounds at the positions (xs, ys) (q,) for one parameter set -> (q, 2)."""
    sx, sy = sg
    length = float(np.hypot(d[0], d[1]))
    if roi is None:
        reach = max(float(np.max(np.abs(xs))), float(np.max(np.abs(ys)))) + 0.5 * max(abs(d[0]), abs(d[1]))
        half = int(np.ceil(reach + 0.5 + 8.5 * max(sx, sy))) + 1
        k = 2 * half + 1
    else:
        k = roi
    q = xs.size
    check_memory(f"smeared_crlb on a {k}x{k} grid at {q} positions", 8.0 * q * k * k * 6,
                 hint="use a shorter `smear_px`, a smaller `sigma_psf` or fewer `n_quad` nodes")
    unit, dunit = smeared_spot(xs, ys, np.broadcast_to(d, (q, 2)), k, sg, nodes=smear_nodes(length))
    mu = npv * unit.reshape(q, k * k)
    derivs = [npv * dunit[:, 0].reshape(q, k * k), npv * dunit[:, 1].reshape(q, k * k)]
    if fit_flux:
        derivs.append(unit.reshape(q, k * k))
    if fit_background:
        derivs.append(np.ones((q, k * k)))
    J = fisher_matrix(mu, np.stack(derivs, axis=1), s, background_e=b)
    e = streak_directions(d[None, :])[0]
    out = np.full((q, 2), np.inf)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        det_ok = np.isfinite(J).all(axis=(1, 2)) & (np.linalg.det(J) > 0)
        if det_ok.any():
            C = np.linalg.inv(J[det_ok])[:, :2, :2]
            along = np.einsum("i,qij,j->q", e, C, e)
            across_e = np.array([-e[1], e[0]])
            across = np.einsum("i,qij,j->q", across_e, C, across_e)
            out[det_ok] = np.stack([along, across], axis=1)
    return out


def smeared_crlb(
    n_photons,
    sigma_psf,
    read_noise_e,
    smear_px,
    *,
    background_e=0.0,
    average: bool = True,
    x0=0.0,
    y0=0.0,
    roi=None,
    fit_flux: bool = False,
    fit_background: bool = False,
    n_quad=None,
):
    """Cramer-Rao bound on the mid-exposure position of a smeared spot, along and across the streak (px).

    Parameters
    ----------
    n_photons : float or array_like
        Total photoelectrons of the star over the exposure, Np (e-), >= 0.
    sigma_psf : float or array_like
        PSF radius sigma_g, px, > 0.
    read_noise_e : float or array_like
        Gaussian pixel noise s_eta (e-), >= 0.
    smear_px : array_like (..., 2)
        Streak vector (dx, dy), px; broadcasts with the other arguments (its
        last axis is the pair).
    background_e : float
        Known mean background per pixel (e-), >= 0 (adds shot noise).
    average : bool
        True: the variance bound averaged over the mid-exposure position
        uniform in the pixel (x0, y0 in [-1/2, 1/2], the convention of
        ``docs/paper_notes.md``, "The Cramer-Rao lower bound"); False: at
        `x0`, `y0`.
    x0, y0 : float
        Mid-exposure offsets from the centre pixel, px (``average=False``).
    roi : int, optional
        None (default): the bound of an unbounded pixel grid (the whole streak
        counts). An odd k: only the k x k ROI centred on pixel 0 counts.
    fit_flux : bool
        Count the flux as an unknown parameter (as the model fits do).
    fit_background : bool
        Count a constant background as an unknown parameter (needs `roi`).
    n_quad : int, optional
        Position nodes per half pixel for the average (default as
        :func:`startrack.theory.crlb`: ceil(3.5 / sigma_psf) in [4, 64]), used
        on the whole pixel because a streak is not mirror symmetric in x
        alone.

    Returns
    -------
    ndarray (..., 2)
        sqrt of the (averaged) variance bound along the streak and across it,
        px. For a zero streak "along" is x and "across" is y, and "along"
        equals :func:`startrack.theory.crlb` (to 1e-10 relative).

    Notes
    -----
    The Fisher matrix is sum_ij dmu_a dmu_b / (mu_ij + b + s_eta^2) over
    the pixels (Winick 1986; the Gaussian approximation of the pixel
    likelihood), for the parameters (x0, y0[, F][, b]) with the streak
    vector known; the covariance bound of (x0, y0) is rotated into the streak
    frame. Along the streak the light is spread over ~|d| px, so the bound
    grows with the length (about as |d|^(1/2) once the streak is long and
    read noise counts); across it the profile is the static one and the
    bound stays near the static value.

    Examples
    --------
    >>> from startrack.theory import crlb
    >>> b = smeared_crlb(1e4, 0.6, 10.0, (0.0, 0.0))
    >>> bool(abs(b[0] / crlb(1e4, 0.6, 10.0) - 1) < 1e-10)
    True
    >>> along, across = smeared_crlb(1e4, 0.6, 10.0, (20.0, 0.0))
    >>> bool(along > 2 * b[0]), bool(across < 1.5 * b[1])
    (True, True)
    """
    npv = as_photons(n_photons)
    sg = as_sigma(sigma_psf)
    s = as_noise(read_noise_e)
    bg = float(as_real("background_e", background_e))
    if not (np.isfinite(bg) and bg >= 0):
        raise ParameterError(f"`background_e` must be a finite number >= 0 e-/pixel, got {background_e!r}")
    d = as_real("smear_px", smear_px)
    if d.ndim == 0 or d.shape[-1] != 2:
        raise ShapeError(f"`smear_px` must be a streak vector (dx, dy) px of shape (..., 2), got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ParameterError(f"`smear_px` must be finite (no NaN or inf), got {smear_px!r}")
    if roi is not None:
        roi = check_odd_roi("roi", roi, minimum=3)
    if fit_background and roi is None:
        raise ParameterError("`fit_background`=True needs an `roi` (on an unbounded grid the background is known)")
    if n_quad is not None:
        n_quad = check_count("n_quad", n_quad)
    if average:
        xq = None
    else:
        x0f, y0f = float(as_real("x0", x0)), float(as_real("y0", y0))
        if not (np.isfinite(x0f) and np.isfinite(y0f)):
            raise ParameterError(f"`x0`, `y0` must be finite offsets, px, got {x0!r}, {y0!r}")
        xq, yq = np.array([x0f]), np.array([y0f])
    shape = np.broadcast_shapes(npv.shape, sg.shape, s.shape, d.shape[:-1])
    nb, sb, ssb = (np.broadcast_to(a, shape).ravel() for a in (npv, sg, s))
    db = np.broadcast_to(d, shape + (2,)).reshape(-1, 2)
    out = np.empty((nb.size, 2))
    for i in range(nb.size):  # per parameter set; each is vectorised over the positions
        if average:
            nodes = _periodic_full_nodes(_n_quad_for(float(sb[i])) if n_quad is None else n_quad)
            xg, yg = np.meshgrid(nodes, nodes, indexing="xy")
            xs, ys = xg.ravel(), yg.ravel()
        else:
            xs, ys = xq, yq
        v = _bound_one(float(nb[i]), (float(sb[i]), float(sb[i])), float(ssb[i]), bg, db[i], xs, ys, roi,
                       fit_flux, fit_background)
        out[i] = v.mean(axis=0)
    return np.sqrt(out).reshape(shape + (2,))
