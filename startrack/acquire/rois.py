"""ROIs: the ``(n, k, k)`` batch around centre pixels, the centre pixels of predicted positions, ROI offsets.

From a frame to the batch of regions of interest (ROIs) that the centroid
estimators take: around the maxima (acquisition) or around the pixels that
hold predicted positions (tracking, no search). Coordinates are (x, y) =
(column, row), 0-based, integer values at pixel centres.
"""

from __future__ import annotations

__all__ = ["extract_rois", "tracking_centres", "roi_offsets", "streak_roi_size", "streak_cut_flags",
           "STREAK_ROI_SLACK_PX"]

import math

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


#: position slack of a streak ROI, px per side: the streak's mid-exposure position may lie this far from the
#: ROI's centre pixel (half a pixel of rounding, half a pixel of search noise along a faint streak)
STREAK_ROI_SLACK_PX = 1.0


def streak_roi_size(roi: int, smear_px, sigma_psf=None) -> int:
    """Odd ROI side that holds a streak centred on its centre pixel, its PSF wings included.

    ``k = max(roi + 2 ceil(m / 2), odd >= m + 4 sigma + 2 s)`` with
    m = max(|dx|, |dy|) and s = :data:`STREAK_ROI_SLACK_PX`: the path's ends
    lie at least ``roi // 2`` px inside the ROI edge, and, with `sigma_psf`,
    the ends widened by 2 sigma still fit when the mid-exposure position is
    up to s px off the centre pixel.

    Parameters
    ----------
    roi : int
        ROI side a static spot needs, odd >= 1.
    smear_px : array_like of shape (2,) or (n, 2)
        Streak vector(s) (dx, dy), px; the longest one sets the size.
    sigma_psf : float or (float, float), optional
        PSF radius, px (the larger of a pair); None: no wing term.

    Returns
    -------
    int
        ROI side k, odd.
    """
    roi = check_odd_roi("roi", roi)
    d = np.abs(np.asarray(smear_px, dtype=float)).reshape(-1, 2)
    if not np.all(np.isfinite(d)):
        raise ParameterError(f"`smear_px` must be finite (no NaN or inf), got {smear_px!r}")
    if d.size == 0:
        return roi
    m = float(d.max())
    k = roi + 2 * math.ceil(m / 2.0)
    if sigma_psf is not None:
        sigma = float(np.max(np.asarray(sigma_psf, dtype=float)))
        if not (math.isfinite(sigma) and sigma > 0):
            raise ParameterError(f"`sigma_psf` must be a finite number > 0 (px), got {sigma_psf!r}")
        need = math.ceil(m + 4.0 * sigma + 2.0 * STREAK_ROI_SLACK_PX)
        k = max(k, need + 1 - need % 2)
    return k


def streak_cut_flags(x, y, smear_px, shape, size: int, margin_px: float = 0.0):
    """STREAK_CUT where a streak centred on (x, y) leaves the frame or the ROI of side `size` around it.

    The streak runs from ``(x, y) - d / 2`` to ``(x, y) + d / 2`` (d the
    streak vector, (x, y) the mid-exposure position or the ROI centre
    pixel), each end widened by `margin_px` per axis. It is cut when either
    end lies outside the frame's pixels (beyond ``-1/2`` or ``W - 1/2``,
    ``H - 1/2``) or outside the ROI centred on the pixel that holds (x, y).

    Parameters
    ----------
    x, y : array_like of shape (n,)
        Streak centres, px.
    smear_px : array_like of shape (2,) or (n, 2)
        Streak vector (dx, dy) of every streak or of each, px.
    shape : (int, int)
        Frame shape (H, W).
    size : int
        ROI side, odd.
    margin_px : float
        Widening of each end, px (e.g. 2 sigma_psf for the PSF wings; default 0).

    Returns
    -------
    ndarray of int64 of shape (n,)
        STREAK_CUT bits.
    """
    size = check_odd_roi("size", size)
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.shape != y.shape:
        raise ShapeError(f"`x` and `y` must have equal length, got {x.shape} and {y.shape}")
    d = np.asarray(smear_px, dtype=float)
    d = np.broadcast_to(d.reshape(-1, 2) if d.ndim == 2 else d.reshape(1, 2), (len(x), 2))
    if not np.all(np.isfinite(d)):
        raise ParameterError("`smear_px` must be finite (no NaN or inf)")
    h, w = int(shape[0]), int(shape[1])
    margin = float(margin_px)
    if not (math.isfinite(margin) and margin >= 0):
        raise ParameterError(f"`margin_px` must be a finite number >= 0 (px), got {margin_px!r}")
    hx, hy = 0.5 * np.abs(d[:, 0]) + margin, 0.5 * np.abs(d[:, 1]) + margin
    off_frame = (x - hx < -0.5) | (x + hx > w - 0.5) | (y - hy < -0.5) | (y + hy > h - 0.5)
    cx, cy = np.floor(x + 0.5), np.floor(y + 0.5)
    lim = size // 2 + 0.5
    off_roi = (np.abs(x - cx) + hx > lim) | (np.abs(y - cy) + hy > lim)
    return np.where(off_frame | off_roi, int(Flag.STREAK_CUT), 0).astype(np.int64)
