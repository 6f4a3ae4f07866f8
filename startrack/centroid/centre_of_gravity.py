"""Centre of gravity (paper Eq. 32) and the thresholded CoG (paper Sec. 5.1)."""

from __future__ import annotations

__all__ = ["cog", "cog_with_flags", "weighted_cog", "CogThreshold"]

import numpy as np

from startrack._validate import check_nonnegative, check_positive
from startrack.centroid._batch import EstimatorBase, pixel_coords, prepare
from startrack.errors import ParameterError
from startrack.flags import Flag


def cog_with_flags(rois, mask=None):
    """CoG and flag bits; see :func:`cog`. Returns ``(xy (n, 2), flags (n,))``."""
    data, good, flags = prepare(rois, mask)
    return weighted_cog(data, flags)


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


def weighted_cog(data, flags):
    """CoG (Eq. 32) of already-prepared data (masked pixels 0), for the estimators that start from it.

    Parameters
    ----------
    data : ndarray (n, k, k)
        ROIs from :func:`startrack.centroid._batch.prepare` (or weighted /
        thresholded versions of them), e-.
    flags : ndarray of int64 (n,)
        Flags so far; modified in place: NONPOSITIVE_SUM where the kept
        pixels do not sum to a positive value.

    Returns
    -------
    xy : ndarray (n, 2)
        Offsets (px) in the dtype of `data`; NaN where NONPOSITIVE_SUM or ALL_MASKED.
    flags : ndarray of int64 (n,)
        `flags`.
    """
    k = data.shape[-1]
    c = pixel_coords(k, data.dtype)
    col = data.sum(axis=1)
    row = data.sum(axis=2)
    total = col.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.stack([col @ c / total, row @ c / total], axis=1)
    nonpos = ~(total > 0)
    flags[nonpos & ((flags & int(Flag.ALL_MASKED)) == 0)] |= int(Flag.NONPOSITIVE_SUM)
    out[nonpos | ((flags & int(Flag.ALL_MASKED)) != 0)] = np.nan
    return out, flags


class CogThreshold(EstimatorBase):
    """Thresholded centre of gravity (Thr-CoG, paper Sec. 5.1).

    Only pixels whose value exceeds a threshold I_thr count in Eq. 32.

    Parameters
    ----------
    threshold : float, optional
        I_thr in electrons above background (>= 0). Default ``3 * read_noise_e``,
        the paper's choice (its "3 sigma_mu" means the pixel noise s_eta,
        ``docs/paper_notes.md``, "sigma_p and sigma_mu are the read noise").
    read_noise_e : float
        Pixel noise s_eta in electrons (>= 0), used only for the default
        threshold. Default 10 e- (the paper's value).
    n_sigma : float
        Multiple of `read_noise_e` for the default threshold (default 3; the
        paper also shows 4).
    subtract : bool
        False (default, the paper's Thr-CoG): kept pixels enter with their
        value I_ij. True: kept pixels enter as I_ij - I_thr, which makes the
        weights go to zero continuously at the threshold (less jitter from
        pixels that cross it, slightly different bias).

    Notes
    -----
    A ROI with no pixel above the threshold has no kept light: its row is
    NaN and flagged NONPOSITIVE_SUM. The threshold is in electrons, so this
    estimator is scale invariant only if the threshold is scaled with the data.

    Examples
    --------
    >>> import numpy as np
    >>> est = CogThreshold(threshold=5.0)
    >>> r = np.zeros((1, 3, 3)); r[0, 1, 1] = 100.0; r[0, 1, 2] = 100.0; r[0, 0, 0] = 4.0
    >>> est(r)
    array([[0.5, 0. ]])
    """

    name = "cog_threshold"

    def __init__(self, *, threshold=None, read_noise_e=10.0, n_sigma=3.0, subtract=False):
        check_nonnegative("read_noise_e", read_noise_e)
        check_positive("n_sigma", n_sigma)
        if threshold is None:
            thr = float(n_sigma) * float(read_noise_e)
        else:
            check_nonnegative("threshold", threshold)
            thr = float(threshold)
        if not isinstance(subtract, (bool, np.bool_)):
            raise ParameterError(f"`subtract` must be True or False, got {subtract!r}")
        self.threshold = thr
        self.subtract = bool(subtract)
        self._settings = {"threshold": thr, "subtract": self.subtract}

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        data, good, flags = prepare(rois, mask)
        t = data.dtype.type(self.threshold)
        keep = data > t
        if self.subtract:
            kept = np.where(keep, data - t, data.dtype.type(0))
        else:
            kept = np.where(keep, data, data.dtype.type(0))
        return weighted_cog(kept, flags)
