"""ROIs: the ``(n, k, k)`` batch around centre pixels, the centre pixels of predicted positions, ROI offsets.

From a frame to the batch of regions of interest (ROIs) that the centroid
estimators take: around the maxima (acquisition) or around the pixels that
hold predicted positions (tracking, no search). Coordinates are (x, y) =
(column, row), 0-based, integer values at pixel centres.
"""

from __future__ import annotations

__all__ = ["extract_rois", "tracking_centres", "roi_offsets"]

import numpy as np

from startrack._validate import check_odd_roi
from startrack.acquire.checks import check_frame
from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.flags import Flag


def extract_rois(frame, x, y, size: int):
    """The ``(n, k, k)`` batch of ROIs centred on integer pixels, vectorised.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        The frame (any dtype; the ROIs keep it).
    x, y : array_like of int, shape (n,)
        Centre pixel of each ROI: column and row.
    size : int
        ROI side k, odd >= 1.

    Returns
    -------
    rois : ndarray of shape (n, k, k)
        ``rois[m, j, i] = frame[y[m] - k//2 + j, x[m] - k//2 + i]``; pixels
        outside the frame hold the nearest edge pixel's value and are marked
        in `outside`.
    outside : ndarray of bool of shape (n, k, k)
        True where the ROI pixel lies outside the frame (to be masked).
    origin : ndarray of int64 of shape (n, 2)
        (x, y) of each ROI's top-left pixel.
    flags : ndarray of int64 of shape (n,)
        EDGE where the ROI is cut by the frame edge.

    Notes
    -----
    One fancy-indexing gather with broadcast row and column indices (no
    Python loop over stars and no padded copy of the frame).
    """
    frame = check_frame(frame)
    size = check_odd_roi("roi", size)
    x = np.asarray(x, dtype=np.int64).ravel()
    y = np.asarray(y, dtype=np.int64).ravel()
    if x.shape != y.shape:
        raise ShapeError(f"`x` and `y` must have equal length, got {x.shape} and {y.shape}")
    h, w = frame.shape
    half = size // 2
    offs = np.arange(-half, half + 1)
    rows = y[:, None] + offs
    cols = x[:, None] + offs
    rin = (rows >= 0) & (rows < h)
    cin = (cols >= 0) & (cols < w)
    n = len(x)
    if n and (h == 0 or w == 0):
        raise FrameError(f"`frame` is empty (shape {frame.shape}); cannot cut ROIs")
    rois = frame[np.clip(rows, 0, max(h - 1, 0))[:, :, None], np.clip(cols, 0, max(w - 1, 0))[:, None, :]]
    outside = ~(rin[:, :, None] & cin[:, None, :])
    flags = np.where(outside.reshape(n, size * size).any(axis=1), int(Flag.EDGE), 0).astype(np.int64)
    origin = np.stack([x - half, y - half], axis=1)
    return rois, outside, origin, flags


def tracking_centres(predicted):
    """The pixel that contains each predicted position: ``floor(p + 1/2)`` per axis.

    Parameters
    ----------
    predicted : array_like of shape (n, 2)
        Predicted (x, y) positions, pixels.

    Returns
    -------
    x, y : ndarray of int64, shape (n,)
        Centre pixels for :func:`extract_rois`.
    """
    p = np.asarray(predicted, dtype=float)
    if p.ndim == 1 and p.size == 0:
        p = p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"`predicted` must have shape (n, 2) of (x, y) positions, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ParameterError("`predicted` must be finite (no NaN or inf)")
    c = np.floor(p + 0.5).astype(np.int64)
    return c[:, 0], c[:, 1]


def roi_offsets(x_centre, y_centre, x_true, y_true):
    """ROI offset: Chebyshev distance between the ROI centre pixel and the pixel holding the true centre.

    0 when the maximum search picked the right pixel; 1, 2, ... for the
    "wrong ROI" of the paper's Fig. 6d (pixels; int64 array).
    """
    tx = np.floor(np.asarray(x_true, dtype=float) + 0.5)
    ty = np.floor(np.asarray(y_true, dtype=float) + 0.5)
    d = np.maximum(np.abs(np.asarray(x_centre) - tx), np.abs(np.asarray(y_centre) - ty))
    return d.astype(np.int64)
