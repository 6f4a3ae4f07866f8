"""Sub-pixel phase histograms and their flatness test (stars at random phases are uniform in the centre pixel)."""

from __future__ import annotations

__all__ = ["phase_histogram", "uniformity_chi2"]

import numpy as np

from startrack.errors import CalibrationError
from startrack.lut.table import pool_axes


def phase_histogram(offsets, bins: int = 20, value_range=(-0.5, 0.5)):
    """Histogram of pooled (x and y) sub-pixel offsets: (counts, edges). NaN and out-of-range values are left out."""
    z = pool_axes(offsets)
    z = z[np.isfinite(z)]
    return np.histogram(z, bins=int(bins), range=value_range)


def uniformity_chi2(offsets, bins: int = 20, value_range=(-0.5, 0.5)) -> dict:
    """Chi-square flatness test of the phase histogram against a uniform distribution.

    An unbiased estimator gives a flat histogram of sub-pixel phases (stars
    at random phases); a biased CoG piles them up near the pixel centre
    (Eq. 26).

    Returns
    -------
    dict
        ``chi2``, ``dof`` (bins - 1), ``p_value`` (upper tail), ``chi2_per_dof``,
        ``n`` (samples in range) and ``counts``.
    """
    from scipy.stats import chi2 as _chi2

    counts, _ = phase_histogram(offsets, bins, value_range)
    n = int(counts.sum())
    if n == 0:
        raise CalibrationError("no offsets inside `value_range`: cannot test flatness")
    e = n / counts.size
    stat = float(((counts - e) ** 2 / e).sum())
    dof = counts.size - 1
    return {
        "chi2": stat,
        "dof": dof,
        "chi2_per_dof": stat / dof,
        "p_value": float(_chi2.sf(stat, dof)),
        "n": n,
        "counts": counts.tolist(),
    }
