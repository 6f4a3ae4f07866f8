"""The measured LUT: binned measured offsets of stars whose true offsets are known, made monotonic and smoothed."""

from __future__ import annotations

__all__ = ["measured_lut", "isotonic_increasing"]

import logging

import numpy as np

from startrack._validate import check_odd_roi, check_positive
from startrack.errors import CalibrationError, ParameterError
from startrack.lut.provenance import estimator_name, provenance, settings_meta
from startrack.lut.table import Lut, first_not_increasing, pool_axes

log = logging.getLogger(__name__)


def measured_lut(
    measured,
    truth,
    *,
    estimator: str = "cog",
    roi: int = 3,
    bins: int = 50,
    true_range=(-0.5, 0.5),
    smoothing="spline",
    min_per_bin: int = 20,
    n_nodes: int = 201,
    reversal_sigma: float = 4.0,
    psf=None,
    settings: dict | None = None,
) -> Lut:
    """LUT from measured offsets of stars whose true offsets are known.

    Parameters
    ----------
    measured : array_like of shape (n, 2) or (n,)
        Raw estimator offsets (x, y) from the ROI centre pixel, in pixels
        (before any LUT). x and y are pooled.
    truth : array_like of the same shape
        True offsets of the same stars from the same ROI centre pixel, in pixels.
    estimator : str or callable
        Registry name of the estimator that measured them (a callable: its
        ``name`` or ``__name__`` is recorded).
    roi : int
        ROI size k.
    bins : int
        Number of equal bins of true offset over `true_range`.
    true_range : (float, float)
        Range of true offsets in pixels the table covers (default the
        centre pixel, [-1/2, 1/2]; samples outside are dropped and counted).
        Beyond it the table extrapolates linearly.
    smoothing : "spline", "none" or float
        "spline" (default): a cubic smoothing spline of the bias
        z - x0 against x0 through the (isotonic) bin means, weighted by
        their inverse variance, with the smoothing parameter chosen by
        generalised cross-validation (scipy.interpolate.make_smoothing_spline),
        evaluated at `n_nodes` points. A float is that spline's smoothing
        parameter lambda. "none": the isotonic bin means are the nodes.
    min_per_bin : int
        Fewest samples a bin may hold.
    n_nodes : int
        Nodes of the smoothed table.
    reversal_sigma : float
        A decrease of the bin means from one bin to the next larger than
        this many standard errors means the estimator's S-curve itself is not
        monotonic: refused.
    psf : PSF, optional
        The PSF, when known (recorded in the metadata only).
    settings : dict, optional
        The estimator's settings (recorded in the metadata).

    Returns
    -------
    Lut
        ``meta["method"] == "measured"``; ``meta`` also records
        ``n_samples`` (used), ``n_dropped_nan``, ``n_dropped_range``, the
        bins and the smoothing.

    Raises
    ------
    CalibrationError
        Too few samples for the bins (the message says how many are
        needed), or a significant reversal (non-monotonic S-curve: the
        message says where).

    Notes
    -----
    Binning by the *true* offset estimates f_lu(x0) = E[z | x0] (Eq. 27),
    whose inverse is the unbiased correction (Eq. 28); a bin's node is the
    pair (mean x0, mean z) of its samples, so the finite bin width adds no
    bias to first order. Isotonic regression (pool adjacent violators,
    weighted by bin counts) makes the nodes monotonic by construction; pooled
    blocks become single nodes, so the table is strictly increasing.
    """
    roi = check_odd_roi("roi", roi, minimum=3)
    z = pool_axes(measured)
    x = pool_axes(truth)
    if z.shape != x.shape:
        raise ParameterError(
            f"`measured` and `truth` must have the same shape, got {np.shape(measured)} and {np.shape(truth)}"
        )
    bins = int(bins)
    if bins < 2:
        raise ParameterError(f"`bins` must be an integer >= 2, got {bins!r}")
    min_per_bin = int(min_per_bin)
    if min_per_bin < 2:
        raise ParameterError(f"`min_per_bin` must be an integer >= 2, got {min_per_bin!r}")
    lo, hi = float(true_range[0]), float(true_range[1])
    if not hi > lo:
        raise ParameterError(f"`true_range` must be (low, high) with high > low, got {true_range!r}")
    finite = np.isfinite(z) & np.isfinite(x)
    n_nan = int((~finite).sum())
    z, x = z[finite], x[finite]
    inside = (x >= lo) & (x <= hi)
    n_out = int((~inside).sum())
    z, x = z[inside], x[inside]
    if n_nan:
        log.info("measured_lut: dropped %d NaN offsets (of %d)", n_nan, n_nan + n_out + z.size)
    edges = np.linspace(lo, hi, bins + 1)
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    cnt = np.bincount(idx, minlength=bins)
    if cnt.min() < min_per_bin:
        j = int(np.argmin(cnt))
        need = bins * min_per_bin
        raise CalibrationError(
            f"too few samples for `bins`={bins}: bin [{edges[j]:.4g}, {edges[j + 1]:.4g}] px holds {cnt[j]} "
            f"(fewest of all bins), need >= `min_per_bin`={min_per_bin} in each, i.e. at least {need} samples spread "
            f"uniformly over true offsets {lo:g}..{hi:g} px ({(need + 1) // 2} stars with x and y pooled); got "
            f"{z.size} usable samples ({n_nan} NaN dropped, {n_out} outside `true_range`). Use fewer bins or more stars"
        )
    xb = np.bincount(idx, x, bins) / cnt
    zb = np.bincount(idx, z, bins) / cnt
    var = np.maximum(np.bincount(idx, z * z, bins) / cnt - zb**2, 0.0) * cnt / (cnt - 1)
    se = np.sqrt(var / cnt)
    se = np.maximum(se, 1e-12 + 1e-9 * np.abs(zb))
    # significant reversals: the S-curve itself is not monotonic there
    drop = (zb[:-1] - zb[1:]) / np.hypot(se[:-1], se[1:])
    if np.any(drop > reversal_sigma):
        j = int(np.argmax(drop))
        raise CalibrationError(
            f"measured offsets are not monotonic in the true offset: the bin mean falls from {zb[j]:.5g} px at "
            f"x0 = {xb[j]:.4g} px to {zb[j + 1]:.5g} px at x0 = {xb[j + 1]:.4g} px ({drop[j]:.1f} standard errors); "
            "no invertible LUT exists for this estimator and PSF there"
        )
    fit, blocks = isotonic_increasing(zb, cnt)
    # pooled blocks -> single nodes (count-weighted means): strictly increasing by construction
    bcnt = np.add.reduceat(cnt, blocks[:-1])
    xn = np.add.reduceat(xb * cnt, blocks[:-1]) / bcnt
    zn = fit[blocks[:-1]]
    sen = np.sqrt(1.0 / np.add.reduceat(1.0 / se**2, blocks[:-1]))
    smooth_meta = {"smoothing": smoothing if isinstance(smoothing, str) else float(smoothing)}
    smooth_info = {}
    true_nodes, meas_nodes = xn, zn
    if not (isinstance(smoothing, str) and smoothing == "none"):
        if isinstance(smoothing, str) and smoothing != "spline":
            raise ParameterError(f"`smoothing` must be 'spline', 'none' or a float > 0, got {smoothing!r}")
        if xn.size >= 5:
            from scipy.interpolate import make_smoothing_spline

            lam = None if isinstance(smoothing, str) else float(check_positive("smoothing", smoothing))
            spl = make_smoothing_spline(xn, zn - xn, w=1.0 / sen**2 / np.mean(1.0 / sen**2), lam=lam)
            xs = np.linspace(edges[0], edges[-1], int(n_nodes))
            zs = xs + spl(xs)
            if first_not_increasing(zs) is None and np.all(np.isfinite(zs)):
                true_nodes, meas_nodes = xs, zs
                resid = (zn - xn - spl(xn)) / sen
                smooth_info["spline_chi2_per_node"] = float(np.mean(resid**2))
            else:  # the smooth curve is flat somewhere: keep the isotonic nodes (monotonic by construction)
                smooth_info["smoothing_fallback"] = "isotonic nodes (smoothed curve not strictly increasing)"
    meta = {
        "psf": psf.describe() if psf is not None else None,
        "method": "measured",
        "n_samples": int(z.size),
        "n_dropped_nan": n_nan,
        "n_dropped_range": n_out,
        "n_pooled_blocks": int(blocks.size - 1),
        "node_se_rms_px": float(np.sqrt(np.mean(se**2))),
        **smooth_info,
        "settings": settings_meta(
            dict(
                settings or {},
                bins=bins,
                true_range=[lo, hi],
                min_per_bin=min_per_bin,
                n_nodes=int(n_nodes),
                reversal_sigma=float(reversal_sigma),
                **smooth_meta,
            )
        ),
        **provenance(),
    }
    return Lut(true_nodes, meas_nodes, estimator_name(estimator), roi, meta)


def isotonic_increasing(y, weights=None):
    """Weighted least-squares non-decreasing fit (pool adjacent violators).

    Parameters
    ----------
    y : array_like of shape (n,)
    weights : array_like of shape (n,), optional
        Positive weights (default 1).

    Returns
    -------
    fit : ndarray (n,)
        The isotonic regression of `y`.
    blocks : ndarray of int (b + 1,)
        Start index of each pooled block (and n at the end); the fit is
        constant on ``fit[blocks[j]:blocks[j + 1]]`` and strictly increasing
        from block to block.

    Notes
    -----
    Pool adjacent violators is inherently sequential, so it loops in Python
    over the n values (n is a number of bins, a few hundred at most).
    """
    y = np.asarray(y, dtype=float)
    w = np.ones_like(y) if weights is None else np.asarray(weights, dtype=float)
    vals, wts, starts = [], [], []
    for i in range(y.size):
        vals.append(y[i])
        wts.append(w[i])
        starts.append(i)
        while len(vals) > 1 and vals[-2] >= vals[-1]:
            v2, w2 = vals.pop(), wts.pop()
            starts.pop()
            wsum = wts[-1] + w2
            vals[-1] = (vals[-1] * wts[-1] + v2 * w2) / wsum
            wts[-1] = wsum
    blocks = np.array(starts + [y.size], dtype=np.int64)
    fit = np.repeat(np.array(vals), np.diff(blocks))
    return fit, blocks
