"""The flags half of the estimator contract: :func:`estimate_with_flags`."""

from __future__ import annotations

__all__ = ["estimate_with_flags"]

import numpy as np

from startrack.flags import Flag


def estimate_with_flags(est, rois, mask=None):
    """Run an estimator and return ``(xy, flags)``.

    Estimators that know more about their failures expose
    ``est.with_flags(rois, mask)``; for the others the flags are derived:
    ALL_MASKED / NONPOSITIVE_SUM from the data, FIT_FAILED for any other NaN row,
    LEFT_ROI for an estimate outside the ROI.
    """
    from startrack.centroid._batch import prepare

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
