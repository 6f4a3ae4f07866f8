"""Star-pattern search on unit vectors: the pair table and triangle candidates.

Lost-in-space identification (:func:`startrack.attitude.identify`) now looks
4-star patterns up in the pattern database
(:mod:`startrack.attitude.patterns`); the triangle search here stays
available for other uses. Everything here works on unit vectors and angles,
so it knows nothing of pixels or cameras.

Pair table
----------
All pairs of catalogue stars closer than a maximum angle (the field of view
diagonal plus a margin), sorted by their angular separation. A lookup of the
measured angle +- a tolerance is two binary searches. It is built from the
catalogue on first use with a k-d tree on the unit vectors (about 0.1 s for
the 8400 BSC stars brighter than V 6.5 and a 15 deg limit: about 600 000
pairs) and cached in memory by :func:`pair_table`, so nothing large is stored
in the repository.

Triangle candidates
-------------------
For three detections i, j, k with measured separations t_ij, t_ik, t_jk, the
catalogue triples (a, b, c) with every side inside its window are found by a
vectorised join: directed pairs (a, b) from the t_ij window joined on a with
directed pairs (a, c) from the t_ik window (a counting sort on a), then the
angle (b, c) is computed and kept if it lies in the t_jk window. The
survivors must agree with one common scale factor (the field of view may be
off by up to `scale_tolerance`, which stretches every angle alike, but the
shape of the triangle must match to the centroid tolerance) and with the
handedness of the detected triangle (the sky is seen, not mirrored). This is
the triangle step of Mortari's pyramid algorithm.

References
----------
Mortari, D., Samaan, M. A., Bruccoleri, C. and Junkins, J. L., "The Pyramid
Star Identification Technique", Navigation 51 (3), 171-183, 2004.
"""

from __future__ import annotations

import hashlib

import numpy as np
from scipy.spatial import cKDTree

from startrack.sky import angular_separation

__all__ = ["PairTable", "pair_table", "triangle_candidates"]


class PairTable:
    """Sorted table of catalogue star pairs closer than `max_angle`.

    Parameters
    ----------
    vectors : ndarray of shape (n, 3)
        Unit vectors of the catalogue stars (ICRS).
    max_angle : float
        Largest pair separation kept, radians.

    Attributes
    ----------
    i, j : ndarray of int32, shape (m,)
        Star indices (rows of `vectors`) of each pair, i < j.
    angle : ndarray of float64, shape (m,)
        Pair separation, radians, ascending.
    """

    def __init__(self, vectors, max_angle: float):
        v = np.asarray(vectors, dtype=float)
        self.vectors = v
        self.n_stars = len(v)
        self.max_angle = float(max_angle)
        if len(v) < 2:
            pairs = np.zeros((0, 2), dtype=np.int64)
        else:
            tree = cKDTree(v)
            pairs = tree.query_pairs(2.0 * np.sin(self.max_angle / 2.0), output_type="ndarray")
        ang = angular_separation(v[pairs[:, 0]], v[pairs[:, 1]]) if len(pairs) else np.zeros(0)
        order = np.argsort(ang, kind="stable")
        self.angle = ang[order]
        self.i = pairs[order, 0].astype(np.int32)
        self.j = pairs[order, 1].astype(np.int32)

    def __len__(self) -> int:
        return len(self.angle)

    def window(self, lo: float, hi: float) -> slice:
        """Slice of the table rows with ``lo <= angle <= hi`` (radians)."""
        a = int(np.searchsorted(self.angle, lo, side="left"))
        b = int(np.searchsorted(self.angle, hi, side="right"))
        return slice(a, b)

    def directed(self, lo: float, hi: float):
        """Both orientations (p, q) of the pairs with separation in [lo, hi]: arrays of int64."""
        s = self.window(lo, hi)
        i = self.i[s].astype(np.int64)
        j = self.j[s].astype(np.int64)
        return np.concatenate([i, j]), np.concatenate([j, i])


_CACHE: dict = {}
_CACHE_SIZE = 4


def pair_table(vectors, max_angle: float) -> PairTable:
    """A :class:`PairTable`, cached in memory per (catalogue vectors, max angle).

    The cache key is a hash of the vectors' bytes, so repeated solves with the
    same catalogue selection reuse the table. `max_angle` is rounded up to a
    multiple of 0.1 deg so that nearby fields of view share one table. At most
    four tables are kept.
    """
    v = np.ascontiguousarray(vectors, dtype=np.float64)
    step = np.radians(0.1)
    max_angle = float(np.ceil(max_angle / step - 1e-9) * step)
    key = (hashlib.sha1(v.tobytes()).hexdigest(), v.shape, round(max_angle, 12))
    table = _CACHE.get(key)
    if table is None:
        table = PairTable(v, max_angle)
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = table
    return table


def _join(a1, b1, a2, c2, n_stars):
    """All (a, b, c) with (a, b) in the first list and (a, c) in the second (vectorised join on a).

    A counting sort of the second list on a (star ids are < `n_stars`) gives each a its run of
    partners without a binary search.
    """
    counts = np.bincount(a2, minlength=n_stars)
    # stable sort; on int16 numpy uses a radix sort
    order = np.argsort(a2.astype(np.int16) if n_stars < 2**15 else a2, kind="stable")
    c2s = c2[order]
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    cnt = counts[a1]
    total = int(cnt.sum())
    if total == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, e
    rep = np.repeat(np.arange(len(a1)), cnt)
    # position inside each run: global index minus the run's start
    run_start = np.cumsum(cnt) - cnt
    idx = np.repeat(starts[a1] - run_start, cnt) + np.arange(total)
    return a1[rep], b1[rep], c2s[idx]


def triangle_candidates(table: PairTable, det_vectors, *, abs_tol: float, scale_tolerance: float,
                        max_candidates: int | None = None):
    """Catalogue triples matching a detected triangle.

    Parameters
    ----------
    table : PairTable
        Pairs of the catalogue stars (``table.vectors`` are their unit vectors).
    det_vectors : ndarray of shape (3, 3)
        Unit vectors (camera frame) of the three detections i, j, k (rows).
    abs_tol : float
        Tolerance on each separation from centroid errors, radians.
    scale_tolerance : float
        Largest relative error of the assumed focal length (field of view):
        every measured angle may be off by this fraction, all in the same sense.
    max_candidates : int, optional
        Keep at most this many candidates, the best-fitting first.

    Returns
    -------
    triples : ndarray of int64, shape (m, 3)
        Catalogue indices (a, b, c) for detections (i, j, k), best fit first.
    scale : ndarray of shape (m,)
        Common scale factor catalogue angle / measured angle of each triple.
    misfit : ndarray of shape (m,)
        Largest side mismatch after the common scale, radians.
    """
    d = np.asarray(det_vectors, dtype=float)
    t = np.array([angular_separation(d[0], d[1]), angular_separation(d[0], d[2]), angular_separation(d[1], d[2])])
    tol = abs_tol + scale_tolerance * t
    a1, b1 = table.directed(t[0] - tol[0], t[0] + tol[0])
    a2, c2 = table.directed(t[1] - tol[1], t[1] + tol[1])
    a, b, c = _join(a1, b1, a2, c2, table.n_stars)
    empty = (np.zeros((0, 3), dtype=np.int64), np.zeros(0), np.zeros(0))
    if len(a) == 0:
        return empty
    # the third side, computed directly (cheaper than a lookup in the table)
    v = table.vectors
    t_bc = angular_separation(v[b], v[c])
    ok = np.abs(t_bc - t[2]) <= tol[2]
    a, b, c, t_bc = a[ok], b[ok], c[ok], t_bc[ok]
    if len(a) == 0:
        return empty
    tc = np.stack([angular_separation(v[a], v[b]), angular_separation(v[a], v[c]), t_bc], axis=1)
    # one common scale s = catalogue / measured (least squares), then the shape misfit
    s = (tc @ t) / (t @ t)
    misfit = np.abs(tc - s[:, None] * t[None, :]).max(axis=1)
    keep = (misfit <= abs_tol) & (np.abs(s - 1.0) <= scale_tolerance + abs_tol / t.max())
    # handedness: a rotation keeps the sign of the triple product
    det_sign = np.sign(np.linalg.det(d))
    cat_sign = np.sign(np.einsum("ij,ij->i", v[a], np.cross(v[b], v[c])))
    keep &= cat_sign == det_sign
    triples = np.stack([a, b, c], axis=1)[keep]
    s, misfit = s[keep], misfit[keep]
    order = np.argsort(misfit, kind="stable")
    if max_candidates is not None:
        order = order[:max_candidates]
    return triples[order], s[order], misfit[order]
