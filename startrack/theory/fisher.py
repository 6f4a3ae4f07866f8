"""Fisher information of pixels with shot and pixel noise, and the Cramer-Rao lower bound.

The per-pixel information of the Gaussian approximation of Winick (1986) or
of the exact Poisson-Gaussian likelihood, the Fisher matrix of a set of
pixels (:func:`fisher_matrix`, also used for per-star bounds of fitted ROIs)
and the bound on the x position of a pixelated Gaussian spot on an unbounded
grid (:func:`crlb`). Conventions and units as in :mod:`startrack.theory`.
"""

from __future__ import annotations

__all__ = ["poisson_gaussian_information_ratio", "fisher_matrix", "crlb"]

import numpy as np
from scipy.special import gammaln

from startrack._validate import check_choice, check_count, check_nonnegative
from startrack.errors import ParameterError
from startrack.limits import check_memory
from startrack.psf import pixel_integrated_gaussian, pixel_integrated_gaussian_deriv
from startrack.theory._common import as_noise, as_offset, as_photons, as_sigma, to_output

#: the likelihoods :func:`fisher_matrix` and :func:`crlb` know
LIKELIHOODS = ("gaussian_approx", "exact")


def _pg_ratio_single(mu, s):
    """J(mu) (mu + s^2) for the Poisson(mu) * N(0, s^2) likelihood (one mu, s > 0).

    J(mu) = int (dp/dmu)^2 / p dz with p(z) = sum_n Pois(n; mu) phi((z - n)/s)/s
    and dp/dmu = sum_n [Pois(n-1; mu) - Pois(n; mu)] phi((z - n)/s)/s.
    The z integral is a Riemann sum on a grid of step h = 1/u (u = ceil(4/s)
    sub-steps per electron), spectrally accurate because p is smooth on the
    scale s >> h; the Poisson sum runs to mu + 12 sqrt(mu) + 30.
    """
    from scipy.signal import fftconvolve  # heavy (about 0.5 s): only when the exact likelihood is asked for

    u = int(min(64, max(1, np.ceil(4.0 / s))))
    nmax = int(np.ceil(mu + 12.0 * np.sqrt(mu) + 30.0))
    n = np.arange(nmax + 1, dtype=float)
    if mu > 0:
        pois = np.exp(n * np.log(mu) - mu - gammaln(n + 1.0))
    else:
        pois = (n == 0).astype(float)
    dpois = -pois.copy()
    dpois[1:] += pois[:-1]
    h = 1.0 / u
    half = int(np.ceil(10.0 * s / h))
    kz = np.arange(-half, half + 1) * h
    kern = np.exp(-0.5 * (kz / s) ** 2) / (np.sqrt(2 * np.pi) * s)
    up = np.zeros(nmax * u + 1)
    dup = np.zeros(nmax * u + 1)
    up[::u] = pois
    dup[::u] = dpois
    p = fftconvolve(up, kern)
    dp = fftconvolve(dup, kern)
    keep = p > 1e-280
    j = h * np.sum(dp[keep] ** 2 / p[keep])
    return j * (mu + s * s)


def poisson_gaussian_information_ratio(mu, read_noise_e):
    """Ratio of the exact Poisson-Gaussian Fisher information to the approximation.

    Parameters
    ----------
    mu : array_like
        Mean pixel signals (e-), >= 0.
    read_noise_e : float
        Gaussian pixel noise (e-), >= 0.

    Returns
    -------
    float or ndarray
        R(mu) = J(mu) (mu + s^2), where J is the Fisher information about mu of
        one sample of Poisson(mu) + N(0, s^2) and 1/(mu + s^2) the information of
        the Gaussian approximation used by Winick (1986). R = 1 for s = 0;
        R -> s^2 (exp(1/s^2) - 1) as mu -> 0. Evaluated exactly (numerical
        summation and integration) on a grid in log(mu + s^2) and interpolated;
        the relative interpolation error is below 1e-5.
    """
    mu = np.asarray(mu, dtype=float)
    check_nonnegative("mu", mu)
    s = float(as_noise(read_noise_e))
    if s < 1.0 / 16.0:  # the mixture is practically pure Poisson: J = 1/mu
        return to_output(np.ones_like(mu))
    # Above mu_cap = 1e3 + 100 s^2 the ratio is 1 to better than 1e-8 (R - 1 falls
    # faster than 1/(mu + s^2)); the table stops there.
    mu_cap = 1e3 + 100.0 * s * s
    mmax = min(float(mu.max()) if mu.size else 0.0, mu_cap)
    t_lo, t_hi = np.log(s * s), np.log(mmax + s * s)
    if t_hi - t_lo < 1e-12:
        return to_output(np.where(mu > mu_cap, 1.0, _pg_ratio_single(0.0, s)))
    m_nodes = int(np.clip(np.ceil((t_hi - t_lo) * 12), 8, 200))
    t = np.linspace(t_lo, t_hi, m_nodes)
    mus = np.maximum(np.exp(t) - s * s, 0.0)
    mus[0] = 0.0
    r = np.array([_pg_ratio_single(m, s) for m in mus])  # per node: a 1-D convolution each
    from scipy.interpolate import CubicSpline  # heavy: loaded on first use

    inside = CubicSpline(t, r)(np.log(np.minimum(mu, mmax) + s * s))
    return to_output(np.where(mu > mu_cap, 1.0, inside))


def fisher_matrix(mu, dmu, read_noise_e, *, background_e=0.0, likelihood: str = "gaussian_approx"):
    """Fisher information matrix of independent pixels with shot and pixel noise.

    Parameters
    ----------
    mu : array_like of shape (..., m)
        Mean signal per pixel above background (e-), >= 0, over the last axis m.
    dmu : array_like of shape (..., p, m)
        Derivatives of `mu` with respect to p parameters (e.g. x0, y0 in px,
        flux...), per pixel.
    read_noise_e : float or array_like
        Gaussian pixel noise (e-), >= 0; broadcasts against the leading axes.
    background_e : float or array_like
        Known mean background per pixel (e-), >= 0, adds shot noise.
    likelihood : {"gaussian_approx", "exact"}
        ``"gaussian_approx"``: Winick (1986), F_kl = sum_pix dmu_k dmu_l / (mu + b + s^2).
        ``"exact"``: the Poisson(mu + b) convolved with N(0, s^2) likelihood,
        F_kl = sum_pix dmu_k dmu_l R(mu + b) / (mu + b + s^2) with R from
        :func:`poisson_gaussian_information_ratio` (scalar `read_noise_e` only).

    Returns
    -------
    ndarray of shape (..., p, p)
        The Fisher matrix in the units of 1/(parameter units)^2. For the
        position (x0, y0) the Cramer-Rao bound on x is ``inv(F)[..., 0, 0]``
        (px^2); this is how a per-star bound for a fitted ROI is obtained
        (pass the model stamp and its derivatives, e.g. from
        :meth:`startrack.psf.PixelGaussian.stamp_deriv`, flattened).
    """
    check_choice("likelihood", likelihood, LIKELIHOODS)
    mu = np.asarray(_real_input("mu", mu), dtype=float)
    dmu = np.asarray(_real_input("dmu", dmu), dtype=float)
    s = as_noise(_real_input("read_noise_e", read_noise_e))
    b = np.asarray(_real_input("background_e", background_e), dtype=float)
    check_nonnegative("background_e", b)
    lam = mu + b[..., None] if b.ndim else mu + b
    var = lam + (s[..., None] ** 2 if s.ndim else s**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(var > 0, 1.0 / var, 0.0)
    if likelihood == "exact":
        if s.ndim:
            raise ParameterError("`read_noise_e` must be a single number with likelihood='exact'")
        w = w * poisson_gaussian_information_ratio(np.maximum(lam, 0.0), float(s))
    return np.einsum("...km,...lm,...m->...kl", dmu, dmu, w)


def _n_quad_for(sigma) -> int:
    """Nodes per half-axis giving ~1e-8 relative accuracy of the periodic average."""
    with np.errstate(over="ignore"):  # sigma ~ 1e-308: inf, clipped to 64
        return int(np.clip(np.ceil(3.5 / np.float64(sigma)), 4, 64))


def _periodic_nodes(n_quad: int):
    """Midpoint (periodic trapezoid) nodes on (0, 1/2) for an even, 1-periodic integrand."""
    k = np.arange(n_quad)
    return (k + 0.5) / (2.0 * n_quad)


#: float64 arrays of the (S, q, r, Py, Px) grid alive at once in _crlb_var_x (mu, var, w, ax, ay, products)
_GRID_ARRAYS = 10
#: elements of that grid per group of items (average) or chunk (at given offsets), see crlb
_GROUP_ELEMENTS = 3e6
_CHUNK_ELEMENTS = 2e6


def _real_input(name: str, value):
    """`value` unchanged if it holds only real numbers; ParameterError naming `name` for strings, None, objects."""
    try:
        ok = np.asarray(value).dtype.kind in "biuf"
    except (TypeError, ValueError):  # ragged sequences
        ok = False
    if not ok:
        text = repr(value)
        raise ParameterError(
            f"`{name}` must be a number or an array of numbers, got {text if len(text) <= 60 else text[:57] + '...'} "
            f"({type(value).__name__})"
        )
    return value


def _check_crlb_memory(sigma_max: float, n_nodes: int, side: float, elements: float):
    """ParameterError when the largest item's (n_nodes^2, side^2) grid does not fit the memory limit.

    `side` is the grid side in pixels as a float (inf or huge for absurd sigmas, refused here).
    """
    side = float(side)
    per_item = float(n_nodes) * float(n_nodes) * side * side  # Python floats: inf, never an exception
    side_text = f"{side:.0f}" if side < 1e9 else f"{side:.3g}"
    check_memory(
        f"crlb with `sigma_psf`={sigma_max:g} px ({side_text}x{side_text} pixels x {n_nodes}^2 phase nodes)",
        max(per_item, elements) * 8 * _GRID_ARRAYS,
        hint="the bound needs the pixel grid out to 8.5 sigma_psf; use a smaller sigma_psf (or fewer `n_quad` nodes)",
    )


def _crlb_var_x(npv, sg, s, x0, y0, likelihood):
    """[F^-1]_xx on an unbounded pixel grid; npv, sg, s: (S,), x0: (S, q), y0: (S, r) -> (S, q, r).

    The Fisher matrix is F = Np G with G = sum f'_k f'_l w / (f + s^2 / Np)
    (f the unit spot, w the exact-likelihood ratio or 1), so that it stays
    finite for any Np up to the float range; [F^-1]_xx = G_yy / (Np det G).
    """
    xmax = float(np.max(np.abs(x0))) if x0.size else 0.0
    ymax = float(np.max(np.abs(y0))) if y0.size else 0.0
    half = int(np.ceil(max(xmax, ymax) + 0.5 + 8.5 * float(np.max(sg)))) + 1
    pix = np.arange(-half, half + 1, dtype=float)
    sgc = sg[:, None, None]
    with np.errstate(over="ignore"):  # (x - x0) / sigma overflows for sigma ~ 1e-300: a zero derivative, F = 0
        fx = pixel_integrated_gaussian(pix, x0[..., None], sgc)  # (S, q, P)
        dfx = pixel_integrated_gaussian_deriv(pix, x0[..., None], sgc)
        fy = pixel_integrated_gaussian(pix, y0[..., None], sgc)  # (S, r, P)
        dfy = pixel_integrated_gaussian_deriv(pix, y0[..., None], sgc)
    # the unit spot f over (S, q, r, Py, Px), and var / Np = f + s^2 / Np (inf for Np = 0)
    f = fy[:, None, :, :, None] * fx[:, :, None, None, :]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # Np -> 0: inf, the bound is inf
        noise_per_photon = np.where(npv > 0, s**2 / npv, np.inf)
    var_n = f + noise_per_photon[:, None, None, None, None]
    if likelihood == "exact":
        mu = npv[:, None, None, None, None] * f
        ratio = np.empty_like(mu)
        for i, si in enumerate(s):  # per distinct noise level: one table each
            ratio[i] = poisson_gaussian_information_ratio(mu[i], float(si))
        w = ratio / var_n
    else:
        w = 1.0 / var_n
    ax = fy[:, None, :, :, None] * dfx[:, :, None, None, :]
    ay = dfy[:, None, :, :, None] * fx[:, :, None, None, :]
    gxx = np.sum(ax * ax * w, axis=(-2, -1))
    gyy = np.sum(ay * ay * w, axis=(-2, -1))
    gxy = np.sum(ax * ay * w, axis=(-2, -1))
    det = gxx * gyy - gxy**2
    n = npv[:, None, None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where((det > 0) & (n > 0), gyy / (det * n), np.inf)


def crlb(
    n_photons,
    sigma_psf,
    read_noise_e,
    *,
    average: bool = True,
    likelihood: str = "gaussian_approx",
    x0=0.0,
    y0=0.0,
    n_quad=None,
):
    """Cramer-Rao lower bound on the x position of a pixelated Gaussian spot (px).

    Parameters
    ----------
    n_photons : array_like
        Total photoelectrons Np (e-), finite and >= 0; known (not a fitted
        parameter). Any finite value works (the bound falls as 1/sqrt(Np)
        once shot noise dominates).
    sigma_psf : array_like
        PSF radius in px, > 0. The bound sums an unbounded pixel grid out to
        8.5 sigma_psf; a sigma_psf whose grid does not fit the memory limit
        of :mod:`startrack.limits` (about 80 px with the default 4 GB) is
        refused with ParameterError.
    read_noise_e : array_like
        Gaussian pixel noise sigma_eta (e-), >= 0.
    average : bool
        True (the paper's convention, ``docs/paper_notes.md`` "Conventions"):
        the variance bound averaged over x0, y0 uniform in [-1/2, 1/2];
        False: at the given `x0`, `y0`.
    likelihood : {"gaussian_approx", "exact"}
        ``"gaussian_approx"``: Winick (1986), per-pixel information
        (d mu/d x0)^2 / (mu + sigma_eta^2). ``"exact"``: the Poisson
        convolved with Gaussian likelihood (see :func:`fisher_matrix`); under
        0.5% different at sigma_eta = 10 e-.
    x0, y0 : array_like
        Spot offsets from a pixel centre (px) used when ``average=False``;
        they broadcast with the other arguments.
    n_quad : int or None
        Nodes per axis on (0, 1/2) for the average. The bound is 1-periodic and
        even in x0 and y0 on the unbounded grid, so the midpoint rule is the
        periodic trapezoid rule and converges exponentially in n_quad sigma_psf.
        None: ceil(3.5 / sigma_psf) clipped to [4, 64], better than 1e-6 relative
        at sigma_psf = 0.2 and 1e-9 from 0.3 up.

    Returns
    -------
    float or ndarray
        sqrt of the (averaged) variance bound [F^-1]_xx, in px, one axis.
        F is the 2x2 Fisher matrix of (x0, y0) summed over an unbounded pixel
        grid (truncated 8.5 sigma beyond the spot, where the neglected terms
        are below 1e-13 of the total). The x-y cross term, which vanishes only at
        x0 = 0 or y0 = 0, is kept. Infinite for Np = 0.

    Notes
    -----
    mu_ij = Np f(x_i, x0) f(y_j, y0); d mu/d x0 from Eq. 4. The bound does not
    depend on an ROI. With ``average=True`` it reproduces Table 2's header:
    min over sigma_psf of crlb/sigma_psf = 0.055 at 0.49 (Np = 1e3) and 0.013 at
    0.69 (Np = 1e4) for sigma_eta = 10 e-.

    Examples
    --------
    >>> round(crlb(1e4, 0.69, 10.0) / 0.69, 3)
    0.013
    """
    check_choice("likelihood", likelihood, LIKELIHOODS)
    npv = as_photons(_real_input("n_photons", n_photons))
    sg = as_sigma(_real_input("sigma_psf", sigma_psf))
    s = as_noise(_real_input("read_noise_e", read_noise_e))
    if n_quad is not None:
        n_quad = check_count("n_quad", n_quad)
    smax = float(np.max(sg)) if sg.size else 0.0
    if average:
        if sg.size:  # the largest grid of one item: nodes^2 x side^2 (node counts fall as sigma grows)
            su = np.unique(sg)
            with np.errstate(over="ignore"):  # inf for absurd sigmas: clipped, or refused below
                nq_u = np.clip(np.ceil(3.5 / su), 4, 64) if n_quad is None else np.full(su.size, float(n_quad))
                side_u = 2 * np.ceil(1.0 + 8.5 * 1.25 * su) + 3
                i = int(np.argmax(nq_u**2 * side_u**2))
            _check_crlb_memory(float(su[i]), int(nq_u[i]), float(side_u[i]), _GROUP_ELEMENTS)
        shape = np.broadcast_shapes(npv.shape, sg.shape, s.shape)
        nb, sb, ssb = (np.broadcast_to(a, shape).ravel() for a in (npv, sg, s))
        out = np.empty(nb.size)
        order = np.argsort(sb, kind="stable")
        i = 0
        while i < nb.size:  # loop over groups of similar sigma (own grid and node count) only
            s_lo = sb[order[i]]
            nq = _n_quad_for(s_lo) if n_quad is None else int(n_quad)
            nodes = _periodic_nodes(nq)
            side = 2 * int(np.ceil(1.0 + 8.5 * 1.25 * s_lo)) + 3
            max_items = max(1, int(_GROUP_ELEMENTS // (nodes.size**2 * side**2)))  # bound memory per group
            j = i + 1
            while j < nb.size and j - i < max_items and sb[order[j]] <= 1.25 * s_lo and (
                n_quad is not None or _n_quad_for(sb[order[j]]) == nq
            ):
                j += 1
            idx = order[i:j]
            q = np.broadcast_to(nodes, (idx.size, nodes.size))
            v = _crlb_var_x(nb[idx], sb[idx], ssb[idx], q, q, likelihood)
            with np.errstate(over="ignore"):
                m = v.mean(axis=(1, 2))
            big = np.isinf(m) & np.isfinite(v).all(axis=(1, 2))
            if big.any():  # variances near the float maximum (Np ~ 1e-300, no pixel noise): average scaled
                m[big] = (v[big] / (v.shape[1] * v.shape[2])).sum(axis=(1, 2))
            out[idx] = m
            i = j
        return to_output(np.sqrt(out).reshape(shape))
    x0 = as_offset("x0", _real_input("x0", x0))
    y0 = as_offset("y0", _real_input("y0", y0))
    if sg.size:
        _check_crlb_memory(smax, 1, 2.0 * np.ceil(8.5 * smax + 1.0) + 5, _CHUNK_ELEMENTS)
    shape = np.broadcast_shapes(npv.shape, sg.shape, s.shape, x0.shape, y0.shape)
    nb, sb, ssb, xb, yb = (np.broadcast_to(a, shape).ravel() for a in (npv, sg, s, x0, y0))
    # the unbounded grid makes the bound 1-periodic: reduce the offsets to [-1/2, 1/2]
    xb, yb = xb - np.round(xb), yb - np.round(yb)
    out = np.empty(nb.size)
    order = np.argsort(sb)
    side = 2 * int(np.ceil(8.5 * sb.max() + 1.0)) + 5 if nb.size else 1  # |offsets| <= 1/2 now
    chunk = max(1, int(_CHUNK_ELEMENTS // side**2))
    for i in range(0, nb.size, chunk):  # loop over memory chunks only
        idx = order[i : i + chunk]
        v = _crlb_var_x(nb[idx], sb[idx], ssb[idx], xb[idx, None], yb[idx, None], likelihood)
        out[idx] = v[:, 0, 0]
    return to_output(np.sqrt(out).reshape(shape))
