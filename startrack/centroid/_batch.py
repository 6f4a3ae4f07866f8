"""What every estimator shares: ROI-batch and mask validation, pixel coordinates, the estimator base class, chunking.

A private module of :mod:`startrack.centroid`; its names are used by the
estimator modules beside it.
"""

from __future__ import annotations

__all__ = ["as_roi_batch", "prepare", "pixel_coords", "EstimatorBase", "CHUNK", "run_chunked"]

import numpy as np

from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag


def as_roi_batch(rois) -> np.ndarray:
    """Return `rois` as a float (n, k, k) array, checking the contract.

    float32 stays float32; other real dtypes (bool, integers, float16/64)
    become float64; complex, object, string and other dtypes raise
    ParameterError naming the dtype. The input is never modified (a view may
    be returned; callers must not write into it).
    """
    arr = np.asarray(rois)
    if arr.dtype.kind not in "biuf":
        raise ParameterError(
            f"`rois` must hold real numbers (bool, integer or float), got dtype {arr.dtype}"
            + (" (take .real or abs() explicitly)" if arr.dtype.kind == "c" else "")
        )
    if arr.dtype != np.float32:
        arr = arr.astype(np.float64, copy=False)
    if arr.ndim != 3:
        raise ShapeError(f"`rois` must be a 3-D array of shape (n, k, k), got {arr.ndim}-D shape {arr.shape}")
    n, h, w = arr.shape
    if h != w:
        raise ShapeError(f"`rois` must hold square ROIs (n, k, k), got shape {arr.shape}")
    if h % 2 == 0 or h < 3:
        raise ShapeError(f"`rois` ROI size k must be odd and >= 3, got k={h} (shape {arr.shape})")
    return arr


def prepare(rois, mask=None):
    """Validate a batch and combine NaN/inf pixels with the user mask.

    Returns
    -------
    data : ndarray (n, k, k)
        The ROIs with masked pixels set to 0 (a new array if anything was masked).
    good : ndarray of bool (n, k, k)
        True where a pixel is used.
    flags : ndarray of int64 (n,)
        MASKED where some pixels were masked, ALL_MASKED where all were or
        where the ROI is all zero.
    """
    data = as_roi_batch(rois)
    bad = ~np.isfinite(data)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != data.shape:
            raise ShapeError(f"`mask` must have the shape of `rois` {data.shape}, got {m.shape}")
        bad = bad | m.astype(bool)
    good = ~bad
    flags = np.zeros(data.shape[0], dtype=np.int64)
    if bad.any():
        data = np.where(good, data, data.dtype.type(0))
        some = bad.any(axis=(1, 2))
        flags[some] |= int(Flag.MASKED)
    allmasked = ~good.any(axis=(1, 2)) | ~(data != 0).any(axis=(1, 2))
    flags[allmasked] |= int(Flag.ALL_MASKED)
    return data, good, flags


def pixel_coords(k: int, dtype=np.float64):
    """Pixel-centre offsets from the ROI centre: (-(k-1)/2 ... (k-1)/2), shape (k,)."""
    return (np.arange(k) - k // 2).astype(dtype)


class EstimatorBase:
    """Base of the estimators with settings: a readable repr and the call contract.

    Subclasses store their settings in ``self._settings`` (an ordered dict used
    by ``__repr__``) and implement ``with_flags(rois, mask=None) -> (xy, flags)``.
    """

    name = "estimator"
    _settings: dict

    def __call__(self, rois, mask=None):
        return self.with_flags(rois, mask)[0]

    def with_flags(self, rois, mask=None):  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self._settings.items())
        return f"{type(self).__name__}({args})"


#: rows per chunk for the iterative estimators: keeps their (chunk, k, k) work arrays in
#: the CPU cache (measured ~2x faster than one pass over 1e5 ROIs); results do not depend on it
CHUNK = 8192


def run_chunked(fn, rois, mask):
    """Call ``fn(rois_part, mask_part)`` on consecutive row chunks and join the results.

    `fn` returns a tuple of arrays or a dict of arrays, each with the rows as
    first axis. The batch and mask shapes are checked first, so errors do not
    depend on the chunking. This is a loop over memory chunks, not over ROIs.
    """
    arr = as_roi_batch(rois)
    if mask is not None and np.shape(mask) != arr.shape:
        raise ShapeError(f"`mask` must have the shape of `rois` {arr.shape}, got {np.shape(mask)}")
    n = arr.shape[0]
    chunk = CHUNK  # read at call time
    if n <= chunk:
        return fn(arr, mask)
    m = None if mask is None else np.asarray(mask)
    parts = [fn(arr[i : i + chunk], None if m is None else m[i : i + chunk]) for i in range(0, n, chunk)]
    first = parts[0]
    if isinstance(first, dict):
        return {key: np.concatenate([p[key] for p in parts]) for key in first}
    return tuple(np.concatenate([p[j] for p in parts]) for j in range(len(first)))
