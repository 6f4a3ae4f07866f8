"""ROI quality flags: SATURATED, HOT_PIXEL, BLENDED, and the default saturation level of a frame dtype."""

from __future__ import annotations

__all__ = ["default_saturation", "saturation_flags", "hot_pixel_flags", "blend_flags"]

import numpy as np
from scipy.spatial import cKDTree

from startrack.flags import Flag


def default_saturation(dtype):
    """Saturation level of a frame of `dtype`: its maximum for integers, None (no flag) for floats."""
    dtype = np.dtype(dtype)
    if np.issubdtype(dtype, np.integer):
        return float(np.iinfo(dtype).max)
    return None


def saturation_flags(rois, saturation, outside=None):
    """SATURATED where any in-frame ROI pixel is at or above `saturation` (frame units; None: never)."""
    rois = np.asarray(rois)
    n = rois.shape[0]
    if saturation is None or n == 0:
        return np.zeros(n, dtype=np.int64)
    sat = rois >= saturation
    if outside is not None:
        sat &= ~outside
    return np.where(sat.reshape(n, -1).any(axis=1), int(Flag.SATURATED), 0).astype(np.int64)


def hot_pixel_flags(rois_e, fraction: float = 0.05):
    """HOT_PIXEL where the ROI centre is a lone spike.

    A maximum is called a hot pixel when every one of its 8 neighbours (above
    background) is below `fraction` times the centre value. A pixel-integrated
    Gaussian puts at least 13% of its centre pixel into its brightest
    neighbour for sigma_psf >= 0.4 px (23% at 0.5 px), so the default 0.05
    only flags PSFs narrower than about 0.33 px, or spikes. At SNR below
    about 10 noise can trip the test on a real star; the flag never removes
    a star.

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k)
        ROIs above background (masked pixels as NaN or 0), k >= 3.
    fraction : float
        See above.
    """
    r = np.asarray(rois_e, dtype=float)
    n, k = r.shape[0], r.shape[-1]
    if n == 0 or k < 3:
        return np.zeros(n, dtype=np.int64)
    c = k // 2
    centre = r[:, c, c]
    nb = r[:, c - 1 : c + 2, c - 1 : c + 2].reshape(n, 9).copy()
    nb[:, 4] = -np.inf
    nb = np.where(np.isnan(nb), -np.inf, nb)
    with np.errstate(invalid="ignore"):
        hot = (centre > 0) & (nb.max(axis=1) < fraction * centre)
    return np.where(hot, int(Flag.HOT_PIXEL), 0).astype(np.int64)


def blend_flags(x, y, size: int):
    """BLENDED for centres with another centre inside their ``size x size`` ROI (Chebyshev <= k // 2)."""
    x = np.asarray(x)
    y = np.asarray(y)
    out = np.zeros(len(x), dtype=np.int64)
    if len(x) < 2 or size < 3:
        return out
    pairs = cKDTree(np.stack([x, y], axis=1)).query_pairs(size // 2, p=np.inf, output_type="ndarray")
    if len(pairs):
        out[np.unique(pairs.ravel())] = int(Flag.BLENDED)
    return out
