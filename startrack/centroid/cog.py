"""Centre of gravity (paper Eq. 32)."""

from __future__ import annotations

__all__ = ["cog"]

import numpy as np

from ..flags import Flag
from ._batch import pixel_coords, prepare


def cog_with_flags(rois, mask=None):
    """CoG and flag bits; see :func:`cog`. Returns ``(xy (n, 2), flags (n,))``."""
    data, good, flags = prepare(rois, mask)
    n, k, _ = data.shape
    c = pixel_coords(k, data.dtype)
    # Marginal sums: one pass over the batch (vectorised, no Python loop over ROIs).
    col = data.sum(axis=1)  # (n, k): sum over rows -> profile along x
    row = data.sum(axis=2)  # (n, k): profile along y
    total = col.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = col @ c / total
        y = row @ c / total
    out = np.stack([x, y], axis=1)
    nonpos = ~(total > 0)
    flags[nonpos & ((flags & int(Flag.ALL_MASKED)) == 0)] |= int(Flag.NONPOSITIVE_SUM)
    out[nonpos | ((flags & int(Flag.ALL_MASKED)) != 0)] = np.nan
    return out, flags


def cog(rois, mask=None):
    """Centre of gravity of each ROI of a batch (paper Eq. 32).

    Parameters
    ----------
    rois : ndarray of shape (n, k, k)
        Background-subtracted ROIs (electrons above background), k odd >= 3.
        float32 stays float32, other dtypes become float64.
    mask : ndarray of bool of shape (n, k, k), optional
        True where a pixel must be ignored. NaN and inf pixels are always ignored.

    Returns
    -------
    ndarray of shape (n, 2)
        (x, y) offsets from the ROI centre pixel, in pixels:
        X_c = sum_ij x_i I'_ij / sum_ij I'_ij (Eq. 32), with the noisy sum in
        the denominator. A row whose kept pixels do not sum to a positive value
        is NaN.

    Examples
    --------
    >>> import numpy as np
    >>> r = np.zeros((1, 3, 3)); r[0, 1, 1] = 1.0; r[0, 1, 2] = 1.0
    >>> cog(r)
    array([[0.5, 0. ]])
    """
    return cog_with_flags(rois, mask)[0]


cog.with_flags = cog_with_flags  # type: ignore[attr-defined]
