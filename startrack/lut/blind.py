"""The blind LUT: no truth, the distribution of measured offsets of stars at random phases; and its statistics."""

from __future__ import annotations

__all__ = ["blind_lut", "blind_lut_rms_theory", "blind_stars_needed", "bridge_msq_quantile"]

import logging
import math

import numpy as np
from scipy.special import ndtr

from startrack._validate import check_odd_roi, check_positive
from startrack.errors import CalibrationError, ParameterError
from startrack.lut.provenance import estimator_name, provenance, settings_meta
from startrack.lut.table import Lut, PiecewiseLinear, first_not_increasing, pool_axes

log = logging.getLogger(__name__)


def blind_lut_rms_theory(n_samples: int, *, symmetric: bool = True) -> float:
    """Expected RMS error (px, over the centre pixel) of a blind LUT from `n_samples` pooled offsets.

    The empirical distribution function F_n of n uniform phases deviates
    from F by a Brownian bridge B(p)/sqrt(n), whose variance averaged over
    p in [0, 1] is 1/6: the RMS phase error is sqrt(1/(6n)). Symmetrising
    (pooling z and -z, valid for a symmetric PSF) cancels the odd modes of
    the bridge's Karhunen-Loeve expansion and leaves 1/24: sqrt(1/(24n)).
    Estimator noise adds a bias at the pixel edges on top of this (see the
    Notes of :func:`blind_lut`).
    """
    n = float(check_positive("n_samples", n_samples))
    return math.sqrt(1.0 / ((24.0 if symmetric else 6.0) * n))


def blind_stars_needed(accuracy_px: float, *, symmetric: bool = True, kind: str = "rms", alpha: float = 0.05) -> int:
    """Stars (x and y pooled: 2 samples each) a blind LUT needs for a given accuracy.

    Parameters
    ----------
    accuracy_px : float
        Target error of the LUT's true-offset map, in pixels.
    symmetric : bool
        The LUT symmetrises the sample (:func:`blind_lut` default).
    kind : "rms", "quantile" or "sup"
        "rms": expected RMS over the centre pixel (:func:`blind_lut_rms_theory`,
        n = 1/(24 eps^2) samples symmetric, 1/(6 eps^2) otherwise). "sup": the
        Dvoretzky-Kiefer-Wolfowitz bound sup |F_n - F| <= eps with probability
        1 - alpha, n = ln(2/alpha) / (2 eps^2) (conservative for the
        symmetrised LUT).

        "quantile": the RMS error over the centre pixel stays below eps with
        probability 1 - alpha. n eps^2 = q, the (1 - alpha) quantile of
        sum_k Z_k^2 / (k pi)^2 (the bridge's Karhunen-Loeve sum; even k only
        when symmetric), by a seeded Monte Carlo of that sum: q = 0.114
        (symmetric) or 0.465 at alpha = 0.05 (a 0.003 px target:
        2315 stars on average, 6430 for 95% confidence).

    Returns
    -------
    int
        Number of stars, ceil(n / 2).

    Examples
    --------
    >>> blind_stars_needed(0.003)           # 0.003 px RMS on average, symmetrised
    2315
    """
    eps = float(check_positive("accuracy_px", accuracy_px))
    if kind == "rms":
        n = 1.0 / ((24.0 if symmetric else 6.0) * eps**2)
    elif kind == "quantile":
        if not 0 < alpha < 1:
            raise ParameterError(f"`alpha` must be in (0, 1), got {alpha!r}")
        n = bridge_msq_quantile(1.0 - alpha, symmetric) / eps**2
    elif kind == "sup":
        if not 0 < alpha < 1:
            raise ParameterError(f"`alpha` must be in (0, 1), got {alpha!r}")
        n = math.log(2.0 / alpha) / (2.0 * eps**2)
    else:
        raise ParameterError(f"`kind` must be 'rms', 'quantile' or 'sup', got {kind!r}")
    return int(math.ceil(n / 2.0))


def bridge_msq_quantile(level: float, symmetric: bool, *, n_draws: int = 100_000, n_terms: int = 40) -> float:
    """Quantile of int_0^1 B(p)^2 dp (B a Brownian bridge; odd modes removed when symmetric), by seeded Monte Carlo.

    n times the mean square error of a blind LUT from n samples over the
    centre pixel is distributed like this integral (see
    :func:`blind_lut_rms_theory`); :func:`blind_stars_needed` with
    ``kind="quantile"`` uses its quantile.

    Parameters
    ----------
    level : float
        Quantile level in (0, 1).
    symmetric : bool
        Only the even Karhunen-Loeve modes (a symmetrised blind LUT).
    n_draws : int
        Monte Carlo draws (seeded: the result is reproducible).
    n_terms : int
        Modes drawn; the rest are replaced by their mean.

    Returns
    -------
    float
        The quantile (dimensionless): 0.115 symmetric, 0.465 not, at level 0.95.

    Notes
    -----
    int B^2 = sum_k Z_k^2 / (k pi)^2 (Karhunen-Loeve, Z_k iid standard
    normal).
    """
    k = np.arange(1, n_terms + 1, dtype=float)
    if symmetric:
        k = k[1::2]  # even k
    lam = 1.0 / (k * np.pi) ** 2
    total = (1.0 / 24.0) if symmetric else (1.0 / 6.0)
    tail = total - lam.sum()
    g = np.random.default_rng(20260101)
    s = np.zeros(n_draws)
    for j in range(0, lam.size, 50):  # in blocks of 50 terms: memory O(n_draws x 50)
        s += (g.standard_normal((n_draws, lam[j:j + 50].size)) ** 2) @ lam[j:j + 50]
    return float(np.quantile(s + tail, level))


def _deconvolve_nodes(true_nodes, meas, noise, symmetric, *, iterations: int = 10, damping: float = 0.5):
    """Blind-LUT nodes corrected for Gaussian measurement noise (see :func:`blind_lut`, `noise_px`).

    Fixed-point iteration (inherently sequential, 10 steps): with the
    current S-curve f, the model CDF G(z) = mean_t Phi((z - f(t)) / noise)
    over t uniform in [-1/2, 1/2] gives model quantiles Q(p); f moves by
    half the difference to the measured quantiles. Stops early rather than
    return a table that is not strictly increasing.
    """
    p = true_nodes + 0.5
    t = np.linspace(-0.5, 0.5, 1001)
    zg = np.linspace(meas[0] - 6 * noise, meas[-1] + 6 * noise, 2001)
    f = meas.copy()
    for _ in range(int(iterations)):
        ft = PiecewiseLinear(true_nodes, f)(t)
        g = ndtr((zg[:, None] - ft[None, :]) / noise).mean(axis=1)
        g = np.maximum.accumulate(g + np.arange(g.size) * 1e-15)  # strictly increasing for the inversion
        nxt = f + damping * (meas - np.interp(p, g, zg))
        if symmetric:
            nxt = 0.5 * (nxt - nxt[::-1])
        if first_not_increasing(nxt) is not None or not np.all(np.isfinite(nxt)):
            break
        f = nxt
    return f


def _blind_nodes(z_sorted_pool: np.ndarray, p: np.ndarray, symmetric: bool) -> np.ndarray:
    """Measured-offset nodes: quantiles of the (symmetrised) sample at levels p."""
    q = np.quantile(z_sorted_pool, p)
    if symmetric:
        q = 0.5 * (q - q[::-1])  # p symmetric about 1/2: the mean of the quantile functions of z and -z (exactly odd)
    return q


def blind_lut(
    measured,
    *,
    estimator: str = "cog",
    roi: int = 3,
    n_nodes: int | None = None,
    symmetric: bool = True,
    max_abs_offset: float = 1.0,
    min_samples: int | None = None,
    bootstrap: int = 100,
    alpha: float = 0.05,
    rng=None,
    noise_px: float | None = None,
    psf=None,
    settings: dict | None = None,
) -> Lut:
    """LUT without truth, from the distribution of measured offsets of stars at random phases.

    Parameters
    ----------
    measured : array_like of shape (n, 2) or (n,)
        Raw estimator offsets (x, y) from the ROI centre pixel, in pixels,
        of stars whose ROI is centred on their maximum pixel (acquisition)
        or on the pixel holding their predicted position (tracking). x and y
        are pooled.
    estimator : str or callable
        Registry name of the estimator that measured them (a callable: its
        ``name`` or ``__name__`` is recorded).
    roi : int
        ROI size k.
    n_nodes : int, optional
        Table nodes: quantile levels p_j = (j + 1/2) / n_nodes, true offsets
        p_j - 1/2; beyond the outermost nodes (+-(1/2 - 1/(2 n_nodes)) px) the
        table extrapolates linearly. Default: one node per 20 usable samples,
        from 11 to 101.
    symmetric : bool
        Pool z and -z (default): for a PSF symmetric under x -> -x the S-curve
        is odd; this divides the error variance of the table by four (see
        :func:`blind_lut_rms_theory`). Set False for asymmetric optics.
    max_abs_offset : float
        Offsets with |z| above this (px) are not from a star in the centre
        pixel (blends, artefacts): dropped and counted.
    min_samples : int, optional
        Fewest usable samples; default max(200, 10 n_nodes).
    bootstrap : int
        Bootstrap replicates for the uncertainty (0: none).
    alpha : float
        Level of the DKW bound reported.
    rng : int, Generator or None
        Randomness of the bootstrap.
    noise_px : float, optional
        Per-axis RMS noise of the raw estimator, px (e.g. from
        ``theory.centroid_error(..., correction="none")`` without its
        systematic part, or a simulation). When given, the noise broadening
        is partly undone: the nodes are corrected by a damped fixed-point
        deconvolution so that f_lu(U) + N(0, noise_px^2), U uniform on
        [-1/2, 1/2], has the measured quantiles. In simulations this removes
        half to two thirds of the edge bias; the rest comes from the soft
        pixel edges of acquisition (wrong-ROI stars), which it does not model.
    psf, settings
        Recorded in the metadata only.

    Returns
    -------
    Lut
        ``meta["method"] == "blind"``; ``meta["uncertainty"]`` holds the
        bootstrap RMS and max standard error of the true-offset map (px),
        the DKW sup bound at `alpha` (px), the theoretical RMS, and the
        per-node bootstrap standard error (``node_se_px``).

    Raises
    ------
    CalibrationError
        Too few samples (the message says how many are needed), or a
        distribution with an atom (identical offsets: the quantile function
        is flat, the table would not be invertible; the message says where).

    Notes
    -----
    With the true phase X0 uniform in [-1/2, 1/2] and a monotonic S-curve
    f_lu, the measured offset Z = f_lu(X0) has CDF F_Z(z) = f_lu^{-1}(z) + 1/2
    (the paper's Eq. 26 integrated, read backwards), so
    f_lu^{-1}(z) = F_Z(z) - 1/2 and the nodes are the sample quantiles:
    (true, measured) = (p - 1/2, Q_n(p)).

    Noise: Z = f_lu(X0) + n, so the measured distribution is that of
    f_lu(X0) convolved with the noise. In the interior the change of the
    CDF is (s^2/2) g'(z), g the density of f_lu(X0), negligible for smooth
    S-curves; at the edges of the centre pixel the density's step is
    smeared over a few s. In acquisition the ROI is centred on the noisy
    maximum pixel, so near the pixel edges some stars are assigned to the
    neighbouring ROI and appear at offsets beyond +-1/2; by symmetry the
    mass that leaves the interval equals the mass that enters from the
    neighbour, so the CDF inside is unbiased and only the outermost nodes
    move (by up to ~0.4 g s). For |x0| <= 0.4 px the bias stays below
    0.0003 px; its RMS over the whole centre pixel (2e5 stars at ROI level,
    acquisition) grows with the per-star noise:

    ==================  =======  ======  ======  ======
    sigma_psf, ROI      Np 1e3   3e3     1e4     2e4
    ==================  =======  ======  ======  ======
    0.6, 3x3            0.0038   0.0013  0.0005  0.0003
    0.85, 3x3           0.0114   0.0040  0.0016  0.0010
    0.6, 5x5            0.0081   0.0020  0.0007  0.0004
    ==================  =======  ======  ======  ======

    (px; sigma_x is 0.034 px at Np 1e3 and 0.005 px at 2e4 for 0.6, 3x3).
    Given `noise_px`, the deconvolution lowers the Np 1e3 column to 0.0014,
    0.0078 and 0.0024 px; otherwise calibrate on bright stars only.
    """
    roi = check_odd_roi("roi", roi, minimum=3)
    z = pool_axes(measured)
    n_total = z.size
    finite = np.isfinite(z)
    n_nan = int((~finite).sum())
    z = z[finite]
    check_positive("max_abs_offset", max_abs_offset)
    keep = np.abs(z) <= max_abs_offset
    n_far = int((~keep).sum())
    z = z[keep]
    if n_nodes is None:
        n_nodes = int(np.clip(z.size // 20, 11, 101))
    n_nodes = int(n_nodes)
    if n_nodes < 3:
        raise ParameterError(f"`n_nodes` must be an integer >= 3, got {n_nodes!r}")
    need = max(200, 10 * n_nodes) if min_samples is None else int(min_samples)
    if z.size < need:
        raise CalibrationError(
            f"too few samples for a blind LUT with `n_nodes`={n_nodes}: need at least {need} usable offsets "
            f"({(need + 1) // 2} stars with x and y pooled), got {z.size} of {n_total} ({n_nan} NaN dropped, "
            f"{n_far} with |offset| > `max_abs_offset`={max_abs_offset:g} px dropped). The table's RMS error is about "
            f"sqrt(1/(24 n)) px: {blind_stars_needed(0.003, symmetric=symmetric)} stars for 0.003 px"
        )
    if n_nan:
        log.info("blind_lut: dropped %d NaN offsets (of %d)", n_nan, n_total)
    p = (np.arange(n_nodes) + 0.5) / n_nodes
    true_nodes = p - 0.5
    zs = np.sort(z)
    meas = _blind_nodes(zs, p, symmetric)
    i = first_not_increasing(meas)
    if i is not None:
        raise CalibrationError(
            f"the distribution of measured offsets has an atom near {meas[i]:.6g} px (quantiles {p[i]:.3f} and "
            f"{p[i + 1]:.3f} are equal, true offsets {true_nodes[i]:.4g} to {true_nodes[i + 1]:.4g} px): the blind "
            "LUT would not be invertible there; are the offsets quantised or from a saturated/flat source?"
        )
    raw_meas = meas
    if noise_px is not None:
        check_positive("noise_px", noise_px)
        meas = _deconvolve_nodes(true_nodes, meas, float(noise_px), symmetric)
    # uncertainty: bootstrap of the true-offset map at the table's (raw) quantile nodes
    unc = {
        "dkw_sup_px": math.sqrt(math.log(2.0 / alpha) / (2.0 * z.size)),
        "alpha": float(alpha),
        "theory_rms_px": blind_lut_rms_theory(z.size, symmetric=symmetric),
    }
    b = int(bootstrap)
    if b > 0:
        gen = np.random.default_rng(rng)
        reps = np.empty((b, n_nodes))
        # one replicate at a time (each is a sort of n values; memory stays O(n))
        for r in range(b):
            zb = np.sort(zs[gen.integers(0, z.size, z.size)])
            qb = _blind_nodes(zb, p, symmetric)
            reps[r] = np.interp(raw_meas, qb, true_nodes)  # the replicate's true offset at our nodes
        node_se = reps.std(axis=0, ddof=1)
        unc.update(
            {
                "bootstrap": b,
                "bootstrap_rms_px": float(np.sqrt(np.mean(node_se**2))),
                "bootstrap_max_px": float(node_se.max()),
                "node_se_px": [round(float(v), 7) for v in node_se],
            }
        )
    meta = {
        "psf": psf.describe() if psf is not None else None,
        "method": "blind",
        "n_samples": int(z.size),
        "n_dropped_nan": n_nan,
        "n_dropped_far": n_far,
        "uncertainty": unc,
        "settings": settings_meta(
            dict(
                settings or {},
                n_nodes=n_nodes,
                symmetric=bool(symmetric),
                max_abs_offset=float(max_abs_offset),
                min_samples=need,
                bootstrap=b,
                noise_px=None if noise_px is None else float(noise_px),
            )
        ),
        **provenance(),
    }
    return Lut(true_nodes, meas, estimator_name(estimator), roi, meta)
