"""Maximum search: local maxima above a detection level, one per plateau.

Coordinates are (x, y) = (column, row), 0-based, integer values at pixel
centres; values in the frame's units.
"""

from __future__ import annotations

__all__ = ["Peaks", "NATIVE_SEARCH_DTYPES", "as_search_frame", "find_maxima"]

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_choice, check_nonnegative, check_positive
from startrack.acquire.checks import check_frame
from startrack.errors import ShapeError

#: dtypes that OpenCV's morphology and comparison work on directly
NATIVE_SEARCH_DTYPES = (np.uint8, np.uint16, np.int16, np.float32)


@dataclass(frozen=True)
class Peaks:
    """Local maxima of a frame: integer pixel positions (x, y) and their values.

    Attributes
    ----------
    x, y : ndarray of int64, shape (n,)
        Column and row of each maximum pixel.
    value : ndarray of float64, shape (n,)
        Frame value at the maximum (frame units, from the frame as given).
    """

    x: np.ndarray
    y: np.ndarray
    value: np.ndarray

    def __len__(self):
        return len(self.x)


def _empty_peaks():
    e = np.zeros(0, dtype=np.int64)
    return Peaks(e, e.copy(), np.zeros(0))


def as_search_frame(frame, *, copy: bool = False):
    """The frame in a dtype that OpenCV compares and dilates fast: :data:`NATIVE_SEARCH_DTYPES`, else float32.

    A view when the frame already has such a dtype, unless `copy` (then always
    a new array, e.g. to overwrite bad pixels without touching the frame).
    """
    if frame.dtype in NATIVE_SEARCH_DTYPES:
        return frame.copy() if copy else frame
    return frame.astype(np.float32)


def _above_mask(frame, level):
    """uint8 mask (255 where frame > level), computed in the frame's dtype."""
    if np.ndim(level) == 0:
        level = float(level)
        if not np.isfinite(level):
            return None
        if np.issubdtype(frame.dtype, np.integer):
            info = np.iinfo(frame.dtype)
            thr = math.floor(level)  # integer v > level  <=>  v > floor(level)
            if thr >= info.max:
                return None
            thr = max(thr, info.min - 1)
            if thr < info.min:
                return np.full(frame.shape, 255, np.uint8)
            return cv2.compare(frame, float(thr), cv2.CMP_GT)
        return cv2.compare(frame, level, cv2.CMP_GT)
    level = np.asarray(level)
    if level.shape != frame.shape:
        raise ShapeError(f"`level` map must have the frame's shape {frame.shape}, got {level.shape}")
    # Compare in float32 (uint8/uint16/int16 values are exact in float32).
    f32 = frame if frame.dtype == np.float32 else frame.astype(np.float32)
    return cv2.compare(f32, np.ascontiguousarray(level, dtype=np.float32), cv2.CMP_GT)


def find_maxima(frame, level, *, radius: int = 2, edge_margin: int = 0, method: str = "auto",
                max_gather: int = 200_000) -> Peaks:
    """Local maxima of `frame` above `level`, one per plateau.

    A pixel is a maximum when its value exceeds `level` and no pixel within
    Chebyshev distance `radius` is larger: the test ``frame == dilate(frame,
    ones(2 radius + 1))`` on the pixels above the level. Maxima that tie
    within `radius` of each other (a plateau: a saturated core, equal integer
    values) are merged into one, the member nearest the group's mean
    position. Surviving maxima are therefore more than `radius` apart.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        Frame values (any real dtype; NaN/inf must already be replaced).
        uint8, uint16, int16 and float32 are searched in place; other dtypes
        through a float32 copy (values equal in float32 then count as a
        plateau).
    level : float or ndarray of shape (H, W)
        Detection level in frame units (e.g. :func:`threshold_level`).
    radius : int
        Half-size of the maximum filter, pixels (>= 1; default 2, a 5 x 5
        window, so that noise in the wings of bright stars does not make
        secondary maxima).
    edge_margin : int
        Drop maxima closer than this to the frame border, pixels (default 0).
    method : {"auto", "gather", "dilate"}
        "dilate" runs ``cv2.dilate`` over the whole frame; "gather" compares
        only the candidate pixels above the level with their neighbours
        (faster when they are few); "auto" gathers when there are at most
        `max_gather` candidates. Both give the same maxima.

    Returns
    -------
    Peaks
        Integer positions and values, in no particular order; empty when
        nothing is above the level.
    """
    frame = check_frame(frame)
    check_choice("method", method, ("auto", "gather", "dilate"))
    radius = int(check_positive("radius", radius))
    edge_margin = int(check_nonnegative("edge_margin", edge_margin))
    if frame.size == 0:
        return _empty_peaks()
    sf = as_search_frame(frame)
    above = _above_mask(sf, level)
    if above is None:
        return _empty_peaks()
    pts = cv2.findNonZero(above)
    if pts is None:
        return _empty_peaks()
    pts = pts.reshape(-1, 2)
    cx = pts[:, 0].astype(np.int64)
    cy = pts[:, 1].astype(np.int64)
    vals = sf[cy, cx]
    h, w = sf.shape
    if method == "dilate" or (method == "auto" and len(cx) > max_gather):
        kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
        dil = cv2.dilate(sf, kernel, borderType=cv2.BORDER_REPLICATE)
        is_max = vals >= dil[cy, cx]
    else:
        # Neighbourhood maxima of the candidates only; out-of-frame neighbours are
        # clipped onto in-window frame pixels, which leaves the maximum unchanged.
        offs = np.arange(-radius, radius + 1)
        rows = np.clip(cy[:, None] + offs, 0, h - 1)
        cols = np.clip(cx[:, None] + offs, 0, w - 1)
        nb = sf[rows[:, :, None], cols[:, None, :]].reshape(len(cx), -1)
        is_max = vals >= nb.max(axis=1)
    cx, cy, vals = cx[is_max], cy[is_max], vals[is_max]
    if len(cx) > 1:
        cx, cy, vals = _merge_plateaus(cx, cy, vals, radius)
    if edge_margin:
        keep = (cx >= edge_margin) & (cy >= edge_margin) & (cx < w - edge_margin) & (cy < h - edge_margin)
        cx, cy = cx[keep], cy[keep]
    return Peaks(cx, cy, frame[cy, cx].astype(np.float64))


def _merge_plateaus(cx, cy, vals, radius):
    """Merge maxima within `radius` of each other (they are equal-valued) into one each.

    Groups are the connected components of the "within `radius`" graph, found
    by min-label propagation over the pairs (vectorised; a few rounds, as
    plateau groups are small); each group keeps the member nearest its mean
    position.
    """
    xy = np.stack([cx, cy], axis=1)
    pairs = cKDTree(xy).query_pairs(radius, p=np.inf, output_type="ndarray")
    if len(pairs) == 0:
        return cx, cy, vals
    n = len(cx)
    lab = np.arange(n)
    i, j = pairs[:, 0], pairs[:, 1]
    while True:
        m = np.minimum(lab[i], lab[j])
        new = lab.copy()
        np.minimum.at(new, i, m)
        np.minimum.at(new, j, m)
        new = new[new]  # pointer jumping
        if np.array_equal(new, lab):
            break
        lab = new
    _, lab = np.unique(lab, return_inverse=True)
    ncomp = lab.max() + 1
    cnt = np.bincount(lab, minlength=ncomp)
    mx = np.bincount(lab, weights=cx, minlength=ncomp) / cnt
    my = np.bincount(lab, weights=cy, minlength=ncomp) / cnt
    d2 = (cx - mx[lab]) ** 2 + (cy - my[lab]) ** 2
    order = np.lexsort((np.arange(n), d2, lab))  # by group, then distance to the group mean
    first = np.ones(n, bool)
    first[1:] = lab[order][1:] != lab[order][:-1]
    keep = np.sort(order[first])
    return cx[keep], cy[keep], vals[keep]
