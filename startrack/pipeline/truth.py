"""Truth matching: detections to true stars, the truth columns of a star table, and the accuracy summary.

Positions in pixels (x, y) = (column, row), 0-based, integers at pixel
centres; ``err_arcsec`` in arcsec.
"""

from __future__ import annotations

__all__ = ["TRUTH_COLUMNS", "check_truth", "truth_in_frame", "match_to_truth", "add_truth_columns", "accuracy"]

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_positive
from startrack.acquire import roi_offsets
from startrack.errors import ParameterError
from startrack.flags import EXCLUDE_SCORING, Flag
from startrack.table import Table
from startrack.units import ARCSEC_PER_RAD

#: the columns matching to truth adds to a star table (``err_arcsec`` too with a camera)
TRUTH_COLUMNS = ("truth_id", "truth_x", "truth_y", "truth_flux_e", "err_x", "err_y", "roi_offset")


def check_truth(truth):
    """`truth` as a Table with columns ``x`` and ``y`` (None stays None); ParameterError names missing columns.

    An astropy ``Table`` / ``QTable`` (quantities in pixels, electrons, ...) or a
    pandas ``DataFrame`` is converted (:meth:`startrack.table.Table.from_astropy`).
    """
    if truth is None:
        return None
    if not isinstance(truth, Table) and type(truth).__module__.startswith("astropy.table"):
        truth = Table.from_astropy(truth)  # an astropy Table or QTable: quantities converted to px, e-, rad
    elif not isinstance(truth, Table) and type(truth).__module__.startswith("pandas"):
        truth = Table.from_pandas(truth)
    if not isinstance(truth, Table):
        try:
            truth = Table(dict(truth))
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"`truth` must be a Table with columns x, y, got {type(truth).__name__}") from exc
    missing = [c for c in ("x", "y") if c not in truth]
    if missing:
        raise ParameterError(f"`truth` table lacks required column(s) {missing}; it has {truth.colnames}")
    return truth


def truth_in_frame(truth, shape):
    """Truth rows that count: finite, centre on a frame of `shape` (H, W) when given, and not OUTSIDE_FRAME."""
    tx = np.asarray(truth["x"], dtype=float)
    ty = np.asarray(truth["y"], dtype=float)
    ok = np.isfinite(tx) & np.isfinite(ty)
    if shape is not None:
        h, w = shape
        with np.errstate(invalid="ignore"):
            ok &= (tx >= -0.5) & (tx <= w - 0.5) & (ty >= -0.5) & (ty <= h - 0.5)
    if "flags" in truth:
        ok &= (np.asarray(truth["flags"]).astype(np.int64) & int(Flag.OUTSIDE_FRAME)) == 0
    return ok


def match_to_truth(xy, truth, *, radius: float = 2.0, shape=None):
    """Mutual-nearest matching of measured positions to true ones.

    Parameters
    ----------
    xy : ndarray of shape (n, 2)
        Measured (x, y) positions, pixels (NaN rows never match).
    truth : Table
        With columns ``x``, ``y`` (pixels).
    radius : float
        Largest distance of a match, pixels.
    shape : (H, W), optional
        Only truth stars whose centre is on a frame of this shape count.

    Returns
    -------
    det_to_truth : ndarray of int64 (n,)
        Row of `truth` matched to each measurement, -1 for none.
    found : ndarray of bool (len(truth),)
        True for truth rows that were matched.
    usable : ndarray of bool (len(truth),)
        Truth rows that count for completeness (on the frame, not OUTSIDE_FRAME).
    """
    truth = check_truth(truth)
    check_positive("radius", radius)
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = len(xy)
    usable = truth_in_frame(truth, shape)
    tidx = np.flatnonzero(usable)
    det_to_truth = np.full(n, -1, dtype=np.int64)
    found = np.zeros(len(truth), dtype=bool)
    fin = np.all(np.isfinite(xy), axis=1)
    if n == 0 or len(tidx) == 0 or not fin.any():
        return det_to_truth, found, usable
    txy = np.stack([np.asarray(truth["x"], float)[tidx], np.asarray(truth["y"], float)[tidx]], axis=1)
    didx = np.flatnonzero(fin)
    dtree = cKDTree(xy[didx])
    ttree = cKDTree(txy)
    d1, near_t = ttree.query(xy[didx], distance_upper_bound=radius)  # detection -> truth
    d2, near_d = dtree.query(txy, distance_upper_bound=radius)  # truth -> detection
    ok = np.isfinite(d1)
    mutual = np.zeros(len(didx), dtype=bool)
    mutual[ok] = near_d[near_t[ok]] == np.flatnonzero(ok)
    det_to_truth[didx[mutual]] = tidx[near_t[mutual]]
    found[det_to_truth[det_to_truth >= 0]] = True
    return det_to_truth, found, usable


def add_truth_columns(stars, truth, camera, radius, shape):
    """Match a star table to `truth` and add the truth columns and the completeness to it.

    Parameters
    ----------
    stars : Table
        A star table (columns ``x``, ``y``, ``roi_x``, ``roi_y``, ``flags``);
        rows without a finite position are matched by their ROI centre.
    truth : Table
        True stars (``x``, ``y``; optional ``id``, ``flux_e``, ``flags``).
    camera : Camera or None
        With a camera, ``err_arcsec`` (the angle between measured and true
        direction, arcsec) is added too.
    radius : float
        Largest distance of a match, px.
    shape : (H, W)
        Frame shape: truth stars off the frame do not count.

    Returns
    -------
    Table
        `stars` with the columns of :data:`TRUTH_COLUMNS` (``truth_id`` -1
        and UNMATCHED for unmatched rows), and ``meta`` entries ``n_truth``,
        ``n_matched``, ``completeness``, ``truth_found``, ``truth_usable``.
    """
    xy = stars.xy()
    fallback = ~np.all(np.isfinite(xy), axis=1)
    xy[fallback] = np.stack([stars["roi_x"], stars["roi_y"]], axis=1)[fallback]
    d2t, found, usable = match_to_truth(xy, truth, radius=radius, shape=shape)
    m = d2t >= 0
    n = len(stars)
    tx = np.full(n, np.nan)
    ty = np.full(n, np.nan)
    tf = np.full(n, np.nan)
    tid = np.full(n, -1, dtype=np.int64)
    tx[m] = np.asarray(truth["x"], float)[d2t[m]]
    ty[m] = np.asarray(truth["y"], float)[d2t[m]]
    if "flux_e" in truth:
        tf[m] = np.asarray(truth["flux_e"], float)[d2t[m]]
    ids = np.asarray(truth["id"]) if "id" in truth else np.arange(len(truth))
    tid[m] = ids[d2t[m]].astype(np.int64)
    stars["truth_id"] = tid
    stars["truth_x"] = tx
    stars["truth_y"] = ty
    stars["truth_flux_e"] = tf
    stars["err_x"] = stars["x"] - tx
    stars["err_y"] = stars["y"] - ty
    off = np.full(n, -1, dtype=np.int64)
    off[m] = roi_offsets(stars["roi_x"][m], stars["roi_y"][m], tx[m], ty[m])
    stars["roi_offset"] = off
    if camera is not None:
        err = np.full(n, np.nan)
        good = m & np.all(np.isfinite(stars.xy()), axis=1)
        if good.any():
            ang = camera.angle_between(stars.xy()[good], np.stack([tx[good], ty[good]], axis=1))
            err[good] = ang * ARCSEC_PER_RAD
        stars["err_arcsec"] = err
    stars["flags"] = stars["flags"] | np.where(m, 0, int(Flag.UNMATCHED))
    n_truth = int(np.count_nonzero(usable))
    stars.meta["n_truth"] = n_truth
    stars.meta["n_matched"] = int(np.count_nonzero(found))
    stars.meta["completeness"] = float(np.count_nonzero(found) / n_truth) if n_truth else float("nan")
    stars.meta["truth_found"] = found
    stars.meta["truth_usable"] = usable
    return stars


def accuracy(stars, *, flux_range=None, exclude_flags=int(EXCLUDE_SCORING)):
    """Summary of a star table made with truth: RMS errors, completeness, ROI offsets.

    Parameters
    ----------
    stars : Table
        Output of :func:`~startrack.pipeline.process_frame` with `truth`.
    flux_range : (float, float), optional
        Only stars whose true flux (e-) lies in [lo, hi) (needs ``truth_flux_e``).
    exclude_flags : int
        Matched stars with any of these bits are left out of the RMS.

    Returns
    -------
    dict
        ``n`` (stars in the RMS), ``rms_x``, ``rms_y`` (px, per axis),
        ``rms_arcsec`` (radial, when the table has ``err_arcsec``),
        ``completeness`` (whole frame, from the table's meta), ``wrong_roi``
        (fraction of matches with ROI offset >= 1).
    """
    if "err_x" not in stars:
        raise ParameterError("`stars` has no truth columns (err_x ...); run process_frame with `truth`")
    m = np.asarray(stars["truth_id"]) >= 0
    m &= (np.asarray(stars["flags"]).astype(np.int64) & int(exclude_flags)) == 0
    if flux_range is not None:
        f = np.asarray(stars["truth_flux_e"], float)
        m &= (f >= flux_range[0]) & (f < flux_range[1])
    ex = np.asarray(stars["err_x"])[m]
    ey = np.asarray(stars["err_y"])[m]
    fin = np.isfinite(ex) & np.isfinite(ey)
    ex, ey = ex[fin], ey[fin]
    out = {
        "n": int(len(ex)),
        "rms_x": float(np.sqrt(np.mean(ex**2))) if len(ex) else float("nan"),
        "rms_y": float(np.sqrt(np.mean(ey**2))) if len(ey) else float("nan"),
        "completeness": float(stars.meta.get("completeness", float("nan"))),
        "wrong_roi": float(np.mean(np.asarray(stars["roi_offset"])[m][fin] >= 1)) if len(ex) else float("nan"),
    }
    if "err_arcsec" in stars:
        ea = np.asarray(stars["err_arcsec"])[m][fin]
        out["rms_arcsec"] = float(np.sqrt(np.mean(ea**2))) if len(ea) else float("nan")
    return out
