"""The estimator contract and :func:`estimate_with_flags`.

An estimator is any callable ``est(rois, mask=None) -> xy``:

- `rois`: a batch ``(n, k, k)`` (k odd) of background-subtracted ROIs, e-;
- `mask`: optional bool ``(n, k, k)``, True where a pixel must be ignored
  (an estimator may also take no `mask` at all);
- `xy`: ``(n, 2)`` offsets (x, y) from the ROI centre pixel, px; a row that
  cannot be estimated is NaN.

An estimator that knows why a row failed also offers
``est.with_flags(rois, mask=None) -> (xy, flags)`` with ``flags`` an ``(n,)``
int64 array of :class:`startrack.flags.Flag` bits. Estimators registered by
name (built in, :func:`startrack.registry.register_centroider` or the
``startrack.centroiders`` entry-point group) and plain callables given to
:func:`startrack.registry.get_centroider` follow this contract;
:func:`estimate_with_flags` gives flags for both kinds.
"""

from __future__ import annotations

__all__ = ["estimate_with_flags"]

import numpy as np

from startrack.centroid._batch import prepare
from startrack.flags import Flag


def estimate_with_flags(est, rois, mask=None):
    """Run an estimator and return ``(xy, flags)``.

    Parameters
    ----------
    est : callable
        An estimator keeping the contract of this module.
    rois : array_like (n, k, k)
        The ROIs, e-.
    mask : array_like of bool (n, k, k), optional
        True where a pixel must be ignored.

    Returns
    -------
    xy : ndarray (n, 2)
        Offsets from the ROI centre pixel, px (NaN rows where not estimated).
    flags : ndarray of int64 (n,)
        Estimators that know more about their failures expose
        ``est.with_flags(rois, mask)`` and their flags are used; for the
        others the flags are derived: ALL_MASKED / NONPOSITIVE_SUM from the
        data, FIT_FAILED for any other NaN row. LEFT_ROI is added for an
        estimate outside the ROI in both cases.
    """
    if hasattr(est, "with_flags"):
        xy, flags = est.with_flags(rois, mask)
    else:
        xy = np.asarray(est(rois, mask=mask) if mask is not None else est(rois))
        _, good, flags = prepare(rois, mask)
        data = np.where(good, np.asarray(rois, dtype=float), 0.0)
        nonpos = ~(data.sum(axis=(1, 2)) > 0) & ((flags & int(Flag.ALL_MASKED)) == 0)
        flags = flags | np.where(nonpos, int(Flag.NONPOSITIVE_SUM), 0)
        nanrow = np.isnan(xy).any(axis=1) & ((flags & (int(Flag.ALL_MASKED) | int(Flag.NONPOSITIVE_SUM))) == 0)
        flags = flags | np.where(nanrow, int(Flag.FIT_FAILED), 0)
    k = np.asarray(rois).shape[-1]
    with np.errstate(invalid="ignore"):
        left = (np.abs(xy) > k / 2).any(axis=1)
    flags = np.asarray(flags, dtype=np.int64) | np.where(left, int(Flag.LEFT_ROI), 0)
    return xy, flags
