"""Matching catalogue stars to detections: prediction on the frame, one-to-one matching, false-match probability.

Under a wrong attitude hypothesis each of the n predicted stars finds a
detection within the match radius r by chance with probability
p = 1 - exp(-rho pi r^2) (rho the detection density per pixel), so the chance
of k or more matches is the binomial tail P(X >= k; n, p); times the number
of hypotheses tested (a Bonferroni bound) it is the false-match probability
of :func:`false_match_probability`.

A cluster (the Pleiades: seven bright stars within 90 px) breaks the even
density this assumes: a wrong attitude that puts the cluster's predicted
stars onto its neighbours matches far more easily there.
:func:`local_false_match_probability` therefore gives each predicted star
its own chance p_i from the detections around it (excluding the one it
matched), and takes the exact tail of the sum of these unequal Bernoulli
variables (a Poisson-binomial distribution).
"""

from __future__ import annotations

__all__ = ["predict_stars", "match_stars", "false_match_probability", "local_false_match_probability",
           "binomial_tail", "check_detections"]

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import bdtrc

from startrack.attitude.reference import ReferenceStars
from startrack.camera import Camera
from startrack.errors import ShapeError

#: predicted x detected pairs up to which :func:`match_stars` computes all distances instead of querying a tree
_BRUTE_FORCE_PAIRS = 20000


def predict_stars(stars: ReferenceStars, R, camera: Camera, margin: float = 0.0):
    """Catalogue stars that land on the frame under attitude `R` through `camera`.

    Parameters
    ----------
    stars : ReferenceStars
        The catalogue.
    R : ndarray (3, 3)
        Attitude matrix, ``v_cam = R @ v_icrs``.
    camera : Camera
        The camera (its frame shape and distortion included).
    margin : float, optional
        Pixels a position must be inside the frame edge.

    Returns
    -------
    rows : ndarray of int64
        Rows of `stars` on the frame.
    xy : ndarray (len(rows), 2)
        Their (x, y) pixel positions.
    """
    radius = camera.half_diagonal() * 1.02 + 1e-3
    idx = np.asarray(stars.tree.query_ball_point(R[2], 2.0 * np.sin(radius / 2.0)), dtype=np.int64)
    if len(idx) == 0:
        return idx, np.zeros((0, 2))
    c = stars.vectors[idx] @ np.asarray(R, dtype=float).T
    dc = camera.dist_coeffs
    if dc is None or not dc[1:].any():
        # pinhole with at most k1 (the attitude code's camera): the projection inline, as Camera does it
        if radius < 1.5:  # every star within `radius` of the boresight is in front of the camera (z > 0.07)
            x, y, on = _project_k1(c, c[:, 2], camera, dc, margin)
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                x, y, on = _project_k1(c, np.where(c[:, 2] > 0, c[:, 2], np.nan), camera, dc, margin)
        xy = np.empty((int(np.count_nonzero(on)), 2))
        xy[:, 0] = x[on]
        xy[:, 1] = y[on]
        return idx[on], xy
    xy = camera.vectors_to_pixels(c)
    on = camera.contains(xy, margin)
    return idx[on], xy[on]


def _project_k1(c, z, camera: Camera, dc, margin):
    """Pixels (x, y) of camera-frame vectors `c` (depths `z`) through a pinhole with at most k1, and which are on
    the frame (`margin` px inside its edges)."""
    u, v = c[:, 0] / z, c[:, 1] / z
    d = 1.0 if dc is None else 1.0 + float(dc[0]) * (u * u + v * v)
    x, y = camera.cx + camera.fx * u * d, camera.cy + camera.fy * v * d
    h, w = camera.shape
    on = (x >= -0.5 + margin) & (x <= w - 0.5 - margin) & (y >= -0.5 + margin) & (y <= h - 0.5 - margin)
    return x, y, on


def match_stars(pred_xy, det_xy, radius_px: float, *, det_tree=None):
    """One-to-one nearest-neighbour matching of predicted to detected positions.

    Parameters
    ----------
    pred_xy : array_like (m, 2)
        Predicted (x, y), pixels.
    det_xy : array_like (n, 2)
        Detected (x, y), pixels (finite).
    radius_px : float
        Largest distance of a match, pixels.
    det_tree : cKDTree, optional
        A tree on `det_xy`, if one exists already.

    Returns
    -------
    pred_index, det_index : ndarray of int64
        Matched pairs. Each detection is used once, by its closest prediction.
    distance : ndarray
        Their distances, pixels.
    """
    pred_xy = np.asarray(pred_xy, dtype=float).reshape(-1, 2)
    e = np.zeros(0, dtype=np.int64)
    if len(pred_xy) == 0 or len(det_xy) == 0:
        return e, e, np.zeros(0)
    det_xy = np.asarray(det_xy, dtype=float)
    if len(pred_xy) * len(det_xy) <= _BRUTE_FORCE_PAIRS and np.isfinite(pred_xy).all() and np.isfinite(det_xy).all():
        # few pairs: all distances at once are cheaper than the tree's per-query overhead
        d2 = (pred_xy[:, 0, None] - det_xy[None, :, 0]) ** 2 + (pred_xy[:, 1, None] - det_xy[None, :, 1]) ** 2
        j = np.argmin(d2, axis=1)
        d = np.sqrt(d2[np.arange(len(j)), j])
        ok = d < radius_px
    else:
        tree = cKDTree(det_xy) if det_tree is None else det_tree
        d, j = tree.query(pred_xy, k=1, distance_upper_bound=radius_px)
        ok = np.isfinite(d)
    pi, dj, dd = np.flatnonzero(ok), j[ok].astype(np.int64), d[ok]
    order = np.argsort(dd, kind="stable")
    pi, dj, dd = pi[order], dj[order], dd[order]
    # each detection's first (closest) pair: the first of each run of equal detections in a stable sort
    o = np.argsort(dj, kind="stable")
    s = dj[o]
    lead = np.empty(len(s), dtype=bool)
    lead[:1] = True
    np.not_equal(s[1:], s[:-1], out=lead[1:])
    first = np.sort(o[lead])
    return pi[first], dj[first], dd[first]


def false_match_probability(n_matched: int, n_predicted: int, n_detections: int, area_px: float,
                            radius_px: float, *, n_fixed: int = 0, n_trials: int = 1) -> float:
    """Probability that a wrong attitude hypothesis matches this many stars by chance.

    Parameters
    ----------
    n_matched, n_predicted : int
        Catalogue stars matched / predicted on the frame.
    n_detections : int
        Detections on the frame.
    area_px : float
        Frame area, pixels^2.
    radius_px : float
        Match radius, pixels.
    n_fixed : int, optional
        Stars matched by construction (the hypothesis' own triangle: 3).
    n_trials : int, optional
        Hypotheses tested (Bonferroni factor).

    Returns
    -------
    float
        min(1, n_trials * P(X >= n_matched - n_fixed)), X ~ Binomial(n_predicted - n_fixed, p),
        p = 1 - exp(-rho pi r^2), rho = n_detections / area_px.
    """
    k = int(n_matched) - int(n_fixed)
    n = int(n_predicted) - int(n_fixed)
    if k <= 0:
        return 1.0
    p = -np.expm1(-n_detections / area_px * np.pi * radius_px**2)
    tail = binomial_tail(k, max(n, k), min(p, 1.0))
    return float(min(1.0, n_trials * tail))


def binomial_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p), exact (the regularised incomplete beta function I_p(k, n - k + 1))."""
    k, n = int(k), int(n)
    if k <= 0:
        return 1.0
    if k > n:
        return 0.0
    return float(bdtrc(k - 1, n, float(p)))


def local_false_match_probability(pred_xy, det_xy, radius_px: float, local_radius_px: float, *,
                                  matched_det=None, fixed=None, area_px: float, n_trials: int = 1,
                                  det_tree=None, threshold: float | None = None) -> float:
    """False-match probability with a local detection density for each predicted star (cluster-robust).

    Parameters
    ----------
    pred_xy : array_like (m, 2)
        Predicted (x, y) of the catalogue stars on the frame, px.
    det_xy : array_like (n, 2)
        Detections (finite), px.
    radius_px : float
        Match radius, px.
    local_radius_px : float
        Radius around each predicted star in which the detections are counted, px.
    matched_det : array_like of int (m,), optional
        Detection matched to each predicted star, -1 for none; that detection
        is not counted in its own neighbourhood.
    fixed : array_like of bool (m,), optional
        Predicted stars matched by construction (the hypothesis' own pattern):
        left out of the test.
    area_px : float
        Frame area, px^2 (the global density n / area is the floor of each local one).
    n_trials : int, optional
        Hypotheses tested (Bonferroni factor).
    det_tree : cKDTree, optional
        A tree on `det_xy`.
    threshold : float, optional
        Only whether the probability is at most this matters: when the
        binomial tail with the largest p_i (which bounds the Poisson-binomial
        tail from above) is already at most `threshold`, that bound is
        returned instead of the exact value. Default none: always exact.

    Returns
    -------
    float
        min(1, n_trials * P(X >= k)) with X the sum of independent Bernoulli(p_i)
        over the predicted stars not fixed, k the matched ones among them,
        p_i = 1 - exp(-rho_i pi r^2) and rho_i = max(n / area, (c_i - 1) / (pi R^2)),
        c_i the other detections within R = `local_radius_px` of star i (one is
        subtracted: a single neighbour is what an even field gives).
    """
    pred_xy = np.asarray(pred_xy, dtype=float).reshape(-1, 2)
    det_xy = np.asarray(det_xy, dtype=float).reshape(-1, 2)
    m = len(pred_xy)
    matched_det = np.full(m, -1) if matched_det is None else np.asarray(matched_det)
    fixed = np.zeros(m, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    free = ~fixed
    k = int(np.count_nonzero((matched_det >= 0) & free))
    if k == 0:
        return 1.0
    pf = pred_xy[free]
    if len(pf) * len(det_xy) <= _BRUTE_FORCE_PAIRS and np.isfinite(pf).all():
        d2 = (pf[:, 0, None] - det_xy[None, :, 0]) ** 2 + (pf[:, 1, None] - det_xy[None, :, 1]) ** 2
        c = np.count_nonzero(d2 <= local_radius_px**2, axis=1).astype(float)
    else:
        tree = cKDTree(det_xy) if det_tree is None else det_tree
        c = np.asarray(tree.query_ball_point(pf, local_radius_px, return_length=True), dtype=float)
    c -= (matched_det[free] >= 0)
    rho = np.maximum(len(det_xy) / float(area_px), (c - 1.0) / (np.pi * local_radius_px**2))
    p = -np.expm1(-rho * np.pi * radius_px**2)
    if threshold is not None:
        # X is stochastically below Binomial(n, max p_i): that tail bounds P(X >= k)
        bound = min(1.0, n_trials * binomial_tail(k, len(p), float(p.max())))
        if bound <= threshold:
            return float(bound)
    # Poisson-binomial distribution of the number of chance matches, by recursion over the stars
    dist = np.zeros(len(p) + 1)
    dist[0] = 1.0
    for i, pi in enumerate(p):
        dist[1 : i + 2] = dist[1 : i + 2] * (1.0 - pi) + dist[: i + 1] * pi
        dist[0] *= 1.0 - pi
    tail = float(np.clip(dist[k:].sum(), 0.0, 1.0))
    return float(min(1.0, n_trials * tail))


def check_detections(xy) -> np.ndarray:
    """Detections `xy` as a float (n, 2) array of (x, y) (an empty sequence gives (0, 2)); ShapeError otherwise."""
    xy = np.asarray(xy, dtype=float)
    if xy.ndim == 1 and xy.size == 0:
        xy = xy.reshape(0, 2)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ShapeError(f"`xy` must have shape (n, 2) with (x, y) columns, got {xy.shape}")
    return xy
