"""Star identification (lost in space, tracking) and attitude from star centroids.

Our own, self-contained solver: no external plate solver is needed. It turns
centroids (x, y) in pixels into an attitude (RA, Dec, roll in the tetra3
convention of :mod:`startrack.camera`), a refined focal length and one radial
distortion term, with per-star residuals and a false-match probability.

Method
------
Reference stars
    The Yale Bright Star Catalogue (the packaged copy, :func:`startrack.catalog.read_bsc5`)
    brighter than `mag_limit` (default V 6.5, about 8400 stars), moved by
    proper motion to the frame epoch (:func:`startrack.catalog.apply_proper_motion`).

Lost in space (:func:`identify`)
    1. The detections, brightest first, become camera-frame unit vectors
       with the nominal focal length f0 = (W/2) / tan(FOV/2) and no distortion.
    2. A pair table of all catalogue pairs closer than the field diagonal
       (plus the FOV tolerance), sorted by separation, is built on first use
       (about 0.1 s) and cached (:mod:`startrack._starid`).
    3. Triangles of the `n_brightest` detections are tried, those with the
       brightest stars first. Each side is looked up in the pair table within
       ``abs_tol + fov_tolerance * angle``, where ``abs_tol = sqrt(2) *
       centroid_tolerance_px / f0`` covers the two centroid errors and
       `fov_tolerance` a wrong nominal field of view. Consistent catalogue
       triples must share one scale factor and the handedness of the detected
       triangle (the triangle step of Mortari's pyramid algorithm).
    4. Each candidate (the attitudes of all candidates of a triangle come
       from one batched SVD) must first place a fourth distinct catalogue
       star on one of the 3 x `n_brightest` brightest detections (the
       pyramid star, checked for all candidates at once with the k-d tree).
       Survivors are verified against the whole field: the focal length is
       rescaled by the triangle's scale, the attitude solved (Wahba,
       :func:`wahba`), every catalogue star in the field predicted and
       matched to the nearest detection within
       `match_radius_px` (one to one). Under a wrong hypothesis each of the
       n other predicted stars finds a detection by chance with probability
       p = 1 - exp(-rho pi r^2) (rho the detection density per pixel, r the
       match radius), so the chance of k or more matches is the binomial tail
       P(X >= k; n, p). Multiplied by the number of hypotheses tested so far
       (a Bonferroni bound) it is the false-match probability; a candidate is
       accepted when it is below `false_alarm` (default 1e-6) and at least
       `min_matches` stars match. Otherwise the result says "not solved" and
       why: a frame with too few catalogue stars, a wrong field of view or
       too few detections never yields an invented solution.
    5. The accepted hypothesis is refined by :func:`track`.

Tracking (:func:`track`)
    Given an approximate attitude and camera: predict the catalogue stars on
    the frame, match them to the detections within the match radius, fit,
    repeat (the radius shrinks to a few times the residual RMS).

Fit (:func:`fit_camera`)
    Least squares (:func:`scipy.optimize.least_squares`) of the pixel
    residuals over a small rotation (3 parameters), the focal length f (px)
    when at least `min_focal` stars match, and one radial distortion term
    k1 when at least `min_distortion` match. The lens model is OpenCV's with
    only k1 (``dist_coeffs = (k1, 0, 0, 0)``): normalised undistorted
    coordinates (u, v) = (X/Z, Y/Z), r^2 = u^2 + v^2, pixel
    x = cx + f u (1 + k1 r^2), y = cy + f v (1 + k1 r^2), principal point at
    the frame centre. Outliers are rejected by iterative clipping of the
    residual norm at `clip` times the robust per-axis sigma
    (median norm / 1.1774, the Rayleigh median), with a floor of
    `clip_floor_px`. With the camera fixed, :func:`solve_attitude` does the
    same with Wahba's problem on unit vectors.

Joint camera calibration (:func:`calibrate_camera`)
    The same model and residuals for several frames of one camera: one
    focal length, one k1 and (optionally) a free principal point shared by
    all frames, one attitude per frame, clipping with one pooled sigma, and
    parameter uncertainties from the Jacobian. Its ``lens`` can be given back
    to :func:`solve_frame` / :func:`identify` / :func:`track` (``lens=``):
    identification through the calibrated camera, then only the attitude is
    fitted. With a principal point off the frame centre, RA/Dec/roll are
    those of the optical axis through it.

The field of view reported is the true angle across the frame width through
the principal point (outer pixel edges), distortion included: this is how
tetra3 defines its FOV (its distortion model leaves the horizontal edge fixed).

Not modelled: annual aberration (up to 20 arcsec, nearly a common shift plus
a 1e-4 scale change, absorbed by the attitude and the focal length),
refraction (the tetra3 frames were taken from the ground at 40-60 deg
altitude: a few arcsec of differential refraction, partly absorbed by the
focal length), parallax.

References
----------
Wahba, G., "A Least Squares Estimate of Satellite Attitude", SIAM Review 7 (3), 409, 1965.
Markley, F. L., "Attitude Determination using Vector Observations and the
Singular Value Decomposition", J. Astronaut. Sci. 36 (3), 245-258, 1988.
Mortari, D. et al., "The Pyramid Star Identification Technique", Navigation 51 (3), 2004.

Examples
--------
>>> import numpy as np
>>> from startrack.camera import attitude_matrix
>>> R = attitude_matrix(10.0, 20.0, 30.0)
>>> ref = np.eye(3)
>>> np.allclose(wahba(ref @ R.T, ref), R)
True
"""

from __future__ import annotations

__all__ = ['wahba', 'solve_attitude', 'ReferenceStars', 'reference_stars', 'Lens', 'SolveResult', 'identify', 'track', 'fit_camera', 'calibrate_camera', 'CameraCalibration', 'match_stars', 'predict_catalogue', 'false_match_probability']

import dataclasses
import itertools
import logging
import time

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_finite, check_frame_shape, check_nonnegative, check_points, check_positive
from startrack.attitude import starid as _starid
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError, SolveError
from startrack.sky.catalog import angular_separation, apply_proper_motion, radec_to_vectors, read_bsc5
from startrack.sky.rotations import radecroll_from_matrix
from startrack.table import Table
from startrack.units import RAD_PER_ARCSEC

log = logging.getLogger(__name__)



#: Median of the norm of a 2-D isotropic Gaussian with unit per-axis sigma (sqrt(2 ln 2)).
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


# ---------------------------------------------------------------------------
# Wahba's problem
# ---------------------------------------------------------------------------
def wahba(body, ref, weights=None) -> np.ndarray:
    """Rotation minimising Wahba's loss: sum_i w_i |b_i - R r_i|^2 (SVD method).

    Parameters
    ----------
    body : array_like of shape (n, 3)
        Measured unit vectors in the body (camera) frame.
    ref : array_like of shape (n, 3)
        The same stars' unit vectors in the reference (ICRS) frame.
    weights : array_like of shape (n,), optional
        Non-negative weights (e.g. 1 / sigma_i^2); default all 1.

    Returns
    -------
    ndarray of shape (3, 3)
        The proper rotation R with ``body ~ R @ ref``, i.e. the attitude
        matrix of :func:`startrack.camera.attitude_matrix`.

    Raises
    ------
    ShapeError
        `body` and `ref` are not (n, 3) arrays of one length.
    SolveError
        Fewer than two vectors with positive weight, or all of them parallel
        (the rotation about them is undetermined).

    Notes
    -----
    With B = sum_i w_i b_i r_i^T = U S V^T, the optimum is
    R = U diag(1, 1, det U det V) V^T (Markley 1988). It is unique when the
    second-smallest singular value plus the sign-corrected smallest is > 0.
    """
    b = check_points("body", body, 3)
    r = check_points("ref", ref, 3)
    if b.shape != r.shape:
        raise ShapeError(f"`body` and `ref` must have the same shape, got {b.shape} and {r.shape}")
    check_finite("body", b)
    check_finite("ref", r)
    if weights is None:
        w = np.ones(len(b))
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (len(b),):
            raise ShapeError(f"`weights` must have shape ({len(b)},), got {w.shape}")
        check_nonnegative("weights", w)
    if np.count_nonzero(w) < 2:
        raise SolveError(f"Wahba's problem needs at least 2 vectors with weight > 0, got {np.count_nonzero(w)}")
    B = (b * w[:, None]).T @ r
    U, S, Vt = np.linalg.svd(B)
    d = np.linalg.det(U) * np.linalg.det(Vt)
    if S[1] + d * S[2] <= 1e-12 * max(S[0], 1e-300):
        raise SolveError("the vectors are all parallel: the rotation about them is undetermined")
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def _wahba_batch(body, ref):
    """Wahba SVD solutions for a stack of problems: body, ref (m, n, 3) -> R (m, 3, 3)."""
    B = np.einsum("mni,mnj->mij", body, ref)
    U, _, Vt = np.linalg.svd(B)
    d = np.linalg.det(U) * np.linalg.det(Vt)
    D = np.zeros((len(B), 3, 3))
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    return U @ D @ Vt


def solve_attitude(body, ref, weights=None, *, clip: float = 4.0, clip_floor: float = 0.0, max_iter: int = 10):
    """Wahba's problem with outlier rejection by iterative clipping.

    Parameters
    ----------
    body, ref : array_like of shape (n, 3)
        Measured (camera) and reference (ICRS) unit vectors of matched stars.
    weights : array_like of shape (n,), optional
        Weights; default all 1.
    clip : float, optional
        Reject a star whose angular residual exceeds `clip` times the robust
        per-axis sigma (median residual / 1.1774); default 4. ``inf`` keeps all.
    clip_floor : float, optional
        Never reject a residual below this, radians; default 0.
    max_iter : int, optional
        Largest number of reject-and-refit rounds.

    Returns
    -------
    R : ndarray of shape (3, 3)
        Attitude matrix, ``body ~ R @ ref``.
    inliers : ndarray of bool, shape (n,)
        Stars kept in the final fit.
    residual : ndarray of shape (n,)
        Angle between each ``body`` vector and ``R @ ref``, radians.
    """
    b = check_points("body", body, 3)
    r = check_points("ref", ref, 3)
    w = np.ones(len(b)) if weights is None else np.asarray(weights, dtype=float)
    inl = np.ones(len(b), dtype=bool)
    R = wahba(b, r, w)
    for _ in range(max_iter):
        res = angular_separation(b, r @ R.T)
        sig = np.median(res[inl]) / _RAYLEIGH_MEDIAN
        new = res <= max(clip * sig, clip_floor)
        if np.count_nonzero(new & (w > 0)) < 3 or np.array_equal(new, inl):
            break
        inl = new
        R = wahba(b, r, w * inl)
    res = angular_separation(b, r @ R.T)
    return R, inl, res


# ---------------------------------------------------------------------------
# reference stars
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceStars:
    """Catalogue stars prepared for identification.

    Attributes
    ----------
    ids : ndarray of int64 (m,)
        Catalogue ids (HR numbers for the BSC).
    vectors : ndarray (m, 3)
        ICRS unit vectors at `epoch`.
    mag : ndarray (m,)
        Magnitudes (V).
    epoch : float
        Epoch of the positions, years.
    mag_limit : float
        Faintest magnitude kept.
    """

    ids: np.ndarray
    vectors: np.ndarray
    mag: np.ndarray
    epoch: float
    mag_limit: float

    @property
    def tree(self) -> cKDTree:
        """k-d tree on the unit vectors (built once)."""
        t = self.__dict__.get("_tree")
        if t is None:
            t = cKDTree(self.vectors)
            object.__setattr__(self, "_tree", t)
        return t

    def __len__(self) -> int:
        return len(self.ids)


_REF_CACHE: dict = {}


def reference_stars(catalog=None, *, mag_limit: float = 6.5, epoch=None) -> ReferenceStars:
    """Catalogue stars brighter than `mag_limit`, moved to `epoch`, as unit vectors.

    Parameters
    ----------
    catalog : Table, optional
        Columns ``id``, ``ra``, ``dec`` (rad), ``mag`` and, for a change of
        epoch, ``pm_ra`` (mu_alpha*), ``pm_dec`` (rad/yr). Default the packaged
        Yale Bright Star Catalogue (:func:`startrack.catalog.read_bsc5`); that
        one is cached per (mag_limit, epoch).
    mag_limit : float, optional
        Faintest magnitude kept; default 6.5 (where the BSC is complete).
    epoch : float, optional
        Epoch of the frame, decimal years (e.g. 2019.57); default the
        catalogue's own (2000.0 for the BSC: no proper motion applied).

    Returns
    -------
    ReferenceStars
    """
    check_finite("mag_limit", mag_limit)
    if epoch is not None:
        check_finite("epoch", epoch)
    key = (float(mag_limit), None if epoch is None else float(epoch))
    if catalog is None and key in _REF_CACHE:
        return _REF_CACHE[key]
    cat = read_bsc5() if catalog is None else catalog
    for col in ("id", "ra", "dec", "mag"):
        if col not in cat:
            raise ParameterError(f"`catalog` needs a column {col!r}; it has {cat.colnames}")
    cat = cat[np.flatnonzero(np.asarray(cat["mag"], dtype=float) <= mag_limit)]
    cat_epoch = float(cat.meta.get("epoch", 2000.0))
    if epoch is not None and float(epoch) != cat_epoch:
        if "pm_ra" not in cat or "pm_dec" not in cat:
            raise ParameterError(f"`catalog` needs pm_ra and pm_dec columns to move it to `epoch`={epoch!r}")
        cat = apply_proper_motion(cat, float(epoch))
        cat_epoch = float(epoch)
    ref = ReferenceStars(
        ids=np.asarray(cat["id"]).astype(np.int64),
        vectors=radec_to_vectors(cat["ra"], cat["dec"]),
        mag=np.asarray(cat["mag"], dtype=float),
        epoch=cat_epoch,
        mag_limit=float(mag_limit),
    )
    if catalog is None:
        if len(_REF_CACHE) >= 8:
            _REF_CACHE.pop(next(iter(_REF_CACHE)))
        _REF_CACHE[key] = ref
    return ref


# ---------------------------------------------------------------------------
# lens model: pinhole + one radial term (OpenCV with dist_coeffs (k1, 0, 0, 0))
# ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Lens:
    """Pinhole camera with one radial distortion term, square pixels.

    Parameters
    ----------
    focal_length_px : float
        Focal length f, pixels.
    k1 : float
        Radial distortion: x_d = x_u (1 + k1 r_u^2) in normalised coordinates
        (OpenCV's k1; dimensionless, r_u = tan of the off-axis angle).
    cx, cy : float
        Principal point, pixels.
    shape : (int, int)
        Frame shape (H, W).
    """

    focal_length_px: float
    k1: float
    cx: float
    cy: float
    shape: tuple

    @classmethod
    def from_fov(cls, fov_deg: float, shape) -> Lens:
        """Undistorted lens of horizontal field of view `fov_deg` (outer pixel edges) for `shape` (H, W)."""
        h, w = shape
        f = (w / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
        return cls(float(f), 0.0, (w - 1) / 2.0, (h - 1) / 2.0, (int(h), int(w)))

    def replace(self, **kw) -> Lens:
        return dataclasses.replace(self, **kw)

    def project(self, v) -> np.ndarray:
        """Pixels (n, 2) of camera-frame vectors (n, 3); NaN behind the camera."""
        v = np.asarray(v, dtype=float)
        z = np.where(v[:, 2] > 0, v[:, 2], np.nan)
        u = v[:, 0] / z
        w = v[:, 1] / z
        d = 1.0 + self.k1 * (u * u + w * w)
        f = self.focal_length_px
        return np.column_stack([self.cx + f * u * d, self.cy + f * w * d])

    def unproject(self, xy) -> np.ndarray:
        """Camera-frame unit vectors (n, 3) of pixel positions (n, 2) (Newton on the radius)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        f = self.focal_length_px
        ud = (xy[:, 0] - self.cx) / f
        vd = (xy[:, 1] - self.cy) / f
        if self.k1 != 0.0:
            rd = np.hypot(ud, vd)
            ru = rd.copy()
            for _ in range(8):
                g = ru * (1.0 + self.k1 * ru * ru) - rd
                ru = ru - g / (1.0 + 3.0 * self.k1 * ru * ru)
            with np.errstate(invalid="ignore", divide="ignore"):
                s = np.where(rd > 0, ru / rd, 1.0)
            ud, vd = ud * s, vd * s
        v = np.column_stack([ud, vd, np.ones(len(ud))])
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def fov_deg(self) -> float:
        """True angle across the frame width through the principal point (outer pixel edges), degrees."""
        h, w = self.shape
        edges = np.array([[-0.5, self.cy], [w - 0.5, self.cy]])
        v = self.unproject(edges)
        return float(np.degrees(angular_separation(v[0], v[1])))

    def half_diagonal(self) -> float:
        """Largest angle from the boresight to a frame corner, radians."""
        h, w = self.shape
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
        v = self.unproject(corners)
        return float(np.max(np.arccos(np.clip(v[:, 2], -1, 1))))

    def camera(self, **kwargs) -> Camera:
        """The same model as a :class:`startrack.camera.Camera` (OpenCV dist_coeffs (k1, 0, 0, 0))."""
        return Camera(
            shape=self.shape,
            focal_length_px=self.focal_length_px,
            principal_point=(self.cx, self.cy),
            dist_coeffs=[self.k1, 0.0, 0.0, 0.0],
            **kwargs,
        )


# ---------------------------------------------------------------------------
# prediction, matching, false-match probability
# ---------------------------------------------------------------------------
def _predict(stars: ReferenceStars, R, lens: Lens, margin: float = 0.0):
    """Catalogue rows and pixel positions of the stars that land on the frame."""
    h, w = lens.shape
    radius = lens.half_diagonal() * 1.02 + 1e-3
    idx = np.asarray(stars.tree.query_ball_point(R[2], 2.0 * np.sin(radius / 2.0)), dtype=np.int64)
    if len(idx) == 0:
        return idx, np.zeros((0, 2))
    xy = lens.project(stars.vectors[idx] @ R.T)
    with np.errstate(invalid="ignore"):
        on = (
            (xy[:, 0] >= -0.5 + margin) & (xy[:, 0] <= w - 0.5 - margin)
            & (xy[:, 1] >= -0.5 + margin) & (xy[:, 1] <= h - 0.5 - margin)
        )
    return idx[on], xy[on]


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
    tree = cKDTree(det_xy) if det_tree is None else det_tree
    d, j = tree.query(pred_xy, k=1, distance_upper_bound=radius_px)
    ok = np.isfinite(d)
    pi, dj, dd = np.flatnonzero(ok), j[ok].astype(np.int64), d[ok]
    order = np.argsort(dd, kind="stable")
    pi, dj, dd = pi[order], dj[order], dd[order]
    _, first = np.unique(dj, return_index=True)
    first = np.sort(first)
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
    from scipy.stats import binom

    k = int(n_matched) - int(n_fixed)
    n = int(n_predicted) - int(n_fixed)
    if k <= 0:
        return 1.0
    p = -np.expm1(-n_detections / area_px * np.pi * radius_px**2)
    tail = float(binom.sf(k - 1, max(n, k), min(p, 1.0)))
    return float(min(1.0, n_trials * tail))


# ---------------------------------------------------------------------------
# the fit: rotation + focal length + k1
# ---------------------------------------------------------------------------
def _rotvec_matrix(w):
    """Rotation matrix of a rotation vector (Rodrigues)."""
    th = float(np.linalg.norm(w))
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def _camera_model(R0s, lens: Lens):
    """Parameter vector -> (rotations, lens) for frames sharing one camera.

    The vector is ``[w_1, ..., w_m, df, k1, dcx, dcy]``: a small rotation vector
    per frame (camera axes, radians; ``R_j = Rodrigues(w_j) @ R0_j``), the
    relative focal-length change (f = f0 (1 + df)), k1 itself and the shift of
    the principal point from `lens`'s (pixels). Shared by :func:`fit_camera`
    (one frame) and :func:`calibrate_camera` (several).
    """
    f0 = lens.focal_length_px
    m = len(R0s)

    def model(p):
        Rs = [_rotvec_matrix(p[3 * j:3 * j + 3]) @ R0s[j] for j in range(m)]
        q = p[3 * m:]
        return Rs, lens.replace(focal_length_px=float(f0 * (1.0 + q[0])), k1=float(q[1]), cx=float(lens.cx + q[2]),
                                cy=float(lens.cy + q[3]))

    p0 = np.zeros(3 * m + 4)
    p0[3 * m + 1] = lens.k1
    return model, p0


def _stacked_residuals(model, p, frames, masks):
    """Predicted minus detected (x, y) of the masked stars of every frame, flattened (the least-squares vector)."""
    Rs, ln = model(p)
    return np.concatenate([(ln.project(ref[mk] @ R.T) - xy[mk]).ravel()
                           for (xy, ref), R, mk in zip(frames, Rs, masks)])


def _fit_frames(frames, R0s, lens: Lens, allowed, *, fit_focal: bool, fit_distortion: bool,
                fit_principal_point: bool, clip: float, clip_floor_px: float, max_iter: int):
    """Least squares of one camera and one attitude per frame, with iterative clipping (pooled robust sigma).

    `frames` is a list of (det_xy (n_j, 2), ref (n_j, 3)); `allowed` a list of bool masks. Loops over frames
    in Python (a handful). Returns (rotations, lens, inliers, residuals, p, free, model).
    """
    from scipy.optimize import least_squares

    model, p = _camera_model(R0s, lens)
    m = len(frames)
    free = np.concatenate([np.ones(3 * m, dtype=bool),
                           [fit_focal, fit_distortion, fit_principal_point, fit_principal_point]])
    inl = [a.copy() for a in allowed]

    def solve(masks, p_start):
        def fun(q):
            pp = p_start.copy()
            pp[free] = q
            return _stacked_residuals(model, pp, frames, masks)

        n_res = 2 * sum(int(mk.sum()) for mk in masks)
        sol = least_squares(fun, p_start[free], method="lm" if n_res >= free.sum() else "trf", x_scale="jac")
        out = p_start.copy()
        out[free] = sol.x
        return out

    def residuals(p):
        Rs, ln = model(p)
        return [xy - ln.project(ref @ R.T) for (xy, ref), R in zip(frames, Rs)]

    for _ in range(max_iter):
        n_in = sum(int(k.sum()) for k in inl)
        if 2 * n_in < free.sum():
            raise SolveError(f"too few stars to fit: {n_in} for {int(free.sum())} parameters")
        p = solve(inl, p)
        res = residuals(p)
        norm = [np.hypot(r[:, 0], r[:, 1]) for r in res]
        if not np.isfinite(clip):
            break
        sig = np.median(np.concatenate([nm[k] for nm, k in zip(norm, inl)])) / _RAYLEIGH_MEDIAN
        new = [a & (nm <= max(clip * sig, clip_floor_px)) for a, nm in zip(allowed, norm)]
        if min(int(k.sum()) for k in new) < 3 or all(np.array_equal(a, b) for a, b in zip(new, inl)):
            break
        inl = new
    Rs, ln = model(p)
    return Rs, ln, inl, residuals(p), p, free, model


def fit_camera(det_xy, ref_vectors, R0, lens: Lens, *, fit_focal: bool = True, fit_distortion: bool = True,
               clip: float = 4.0, clip_floor_px: float = 0.0, max_iter: int = 10, fit_mask=None):
    """Least-squares fit of attitude, focal length and k1 to matched stars.

    Parameters
    ----------
    det_xy : array_like (n, 2)
        Detected (x, y) of the matched stars, pixels.
    ref_vectors : array_like (n, 3)
        Their catalogue unit vectors (ICRS).
    R0 : ndarray (3, 3)
        Starting attitude.
    lens : Lens
        Starting lens (focal length, k1, principal point, shape).
    fit_focal, fit_distortion : bool
        Free the focal length / k1 (else they stay at `lens`'s values).
    clip : float
        Reject stars whose residual norm exceeds `clip` times the robust
        per-axis sigma; ``inf`` keeps every star.
    clip_floor_px : float
        Never reject a residual below this, pixels.
    max_iter : int
        Largest number of reject-and-refit rounds.
    fit_mask : array_like of bool (n,), optional
        Stars allowed in the fit (others get residuals but no say).

    Returns
    -------
    R : ndarray (3, 3)
    lens : Lens
    inliers : ndarray of bool (n,)
    residual_px : ndarray (n, 2)
        Detected minus predicted (dx, dy), pixels.

    Notes
    -----
    The one-frame case of :func:`calibrate_camera` (same model and residuals,
    principal point fixed).
    """
    det_xy = np.asarray(det_xy, dtype=float).reshape(-1, 2)
    ref = check_points("ref_vectors", ref_vectors, 3)
    n = len(det_xy)
    allowed = np.ones(n, dtype=bool) if fit_mask is None else np.asarray(fit_mask, dtype=bool)
    Rs, ln, inl, res, _, _, _ = _fit_frames([(det_xy, ref)], [np.asarray(R0, dtype=float)], lens, [allowed],
                                            fit_focal=fit_focal, fit_distortion=fit_distortion,
                                            fit_principal_point=False, clip=clip, clip_floor_px=clip_floor_px,
                                            max_iter=max_iter)
    return Rs[0], ln, inl[0], res[0]


# ---------------------------------------------------------------------------
# result
# ---------------------------------------------------------------------------
@dataclasses.dataclass
class SolveResult:
    """Result of a star identification / attitude solve. Failure is data: check `solved`.

    Attributes
    ----------
    solved : bool
        True when an attitude was found with a false-match probability below
        the threshold.
    reason : str
        Why not (or "solved").
    ra_deg, dec_deg, roll_deg : float
        Boresight RA, Dec (J2000 / ICRS) and roll (tetra3 convention), degrees; NaN if not solved.
    fov_deg : float
        True horizontal field of view (outer pixel edges, distortion included), degrees.
    focal_length_px, k1 : float
        Fitted focal length (px) and radial distortion term (OpenCV k1).
    rms_arcsec : float
        RMS angular residual of the stars in the fit, arcsec.
    rms_px : (float, float)
        RMS residual per axis (x, y) of the stars in the fit, pixels.
    n_matches : int
        Catalogue stars matched to a detection within the match radius.
    n_fit : int
        Matched stars in the final fit (not flagged, not rejected as outliers).
    n_detections, n_predicted : int
        Detections used; catalogue stars predicted on the frame.
    p_false : float
        False-match probability of the solution (binomial tail times trials).
    matches : Table
        One row per matched star: ``det_index`` (row of the input detections),
        ``cat_id``, ``mag``, ``x``, ``y`` (detected), ``x_pred``, ``y_pred``,
        ``dx_px``, ``dy_px`` (detected minus predicted), ``residual_arcsec``,
        ``inlier``.
    rotation : ndarray (3, 3) or None
        Attitude matrix, ``v_cam = R @ v_icrs``.
    shape : (int, int)
        Frame (H, W).
    principal_point : (float, float)
    epoch : float
        Catalogue epoch used.
    n_hypotheses : int
        Attitude hypotheses tested.
    time_s : float
        Solve time, seconds.
    ref_vectors : ndarray (n_matches, 3) or None
        ICRS unit vectors of the matched catalogue stars, rows as `matches`
        (what :func:`calibrate_camera` fits; not in :meth:`to_dict`).
    """

    solved: bool
    reason: str
    ra_deg: float = float("nan")
    dec_deg: float = float("nan")
    roll_deg: float = float("nan")
    fov_deg: float = float("nan")
    focal_length_px: float = float("nan")
    k1: float = float("nan")
    rms_arcsec: float = float("nan")
    rms_px: tuple = (float("nan"), float("nan"))
    n_matches: int = 0
    n_fit: int = 0
    n_detections: int = 0
    n_predicted: int = 0
    p_false: float = 1.0
    matches: Table = dataclasses.field(default_factory=lambda: Table({}))
    rotation: np.ndarray | None = None
    shape: tuple = (0, 0)
    principal_point: tuple = (float("nan"), float("nan"))
    epoch: float = 2000.0
    n_hypotheses: int = 0
    time_s: float = 0.0
    ref_vectors: np.ndarray | None = None

    def __bool__(self) -> bool:
        return bool(self.solved)

    @property
    def lens(self) -> Lens | None:
        """The fitted :class:`Lens` (None if not solved)."""
        if not self.solved:
            return None
        return Lens(self.focal_length_px, self.k1, *self.principal_point, tuple(self.shape))

    def camera(self) -> Camera | None:
        """The fitted camera as a :class:`startrack.camera.Camera` (None if not solved)."""
        return None if not self.solved else self.lens.camera()

    def to_dict(self, *, matches: bool = True) -> dict:
        """Plain Python types for ``json.dumps``; NaN becomes None."""

        def num(v):
            v = float(v)
            return v if np.isfinite(v) else None

        d = {
            "solved": bool(self.solved),
            "reason": self.reason,
            "ra_deg": num(self.ra_deg),
            "dec_deg": num(self.dec_deg),
            "roll_deg": num(self.roll_deg),
            "fov_deg": num(self.fov_deg),
            "focal_length_px": num(self.focal_length_px),
            "k1": num(self.k1),
            "rms_arcsec": num(self.rms_arcsec),
            "rms_px": [num(self.rms_px[0]), num(self.rms_px[1])],
            "n_matches": int(self.n_matches),
            "n_fit": int(self.n_fit),
            "n_detections": int(self.n_detections),
            "n_predicted": int(self.n_predicted),
            "p_false": float(self.p_false),
            "shape": [int(s) for s in self.shape],
            "principal_point": [num(self.principal_point[0]), num(self.principal_point[1])],
            "epoch": float(self.epoch),
            "n_hypotheses": int(self.n_hypotheses),
            "time_s": float(self.time_s),
            "rotation": None if self.rotation is None else np.asarray(self.rotation).tolist(),
        }
        if matches:
            rows = []
            m = self.matches
            for i in range(len(m)):
                row = {}
                for c in m.colnames:
                    v = m[c][i]
                    if isinstance(v, (np.bool_, bool)):
                        row[c] = bool(v)
                    elif np.issubdtype(np.asarray(v).dtype, np.integer):
                        row[c] = int(v)
                    else:
                        row[c] = num(v)
                rows.append(row)
            d["matches"] = rows
        return d


def predict_catalogue(result: SolveResult, stars: ReferenceStars | None = None, *, mag_limit=None) -> Table:
    """Catalogue stars that land on the frame under a solution: ``cat_id``, ``mag``, ``x``, ``y`` (px).

    `stars` defaults to the BSC at the result's epoch (V <= `mag_limit`, default 6.5).
    """
    if not result.solved:
        return Table({"cat_id": np.zeros(0, np.int64), "mag": np.zeros(0), "x": np.zeros(0), "y": np.zeros(0)})
    if stars is None:
        stars = reference_stars(mag_limit=6.5 if mag_limit is None else mag_limit, epoch=result.epoch)
    rows, xy = _predict(stars, np.asarray(result.rotation), result.lens)
    return Table({"cat_id": stars.ids[rows], "mag": stars.mag[rows], "x": xy[:, 0], "y": xy[:, 1]})


def _not_solved(reason, **kw) -> SolveResult:
    log.info("not solved: %s", reason)
    return SolveResult(False, reason, **kw)


def _check_xy(xy):
    xy = np.asarray(xy, dtype=float)
    if xy.ndim == 1 and xy.size == 0:
        xy = xy.reshape(0, 2)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ShapeError(f"`xy` must have shape (n, 2) with (x, y) columns, got {xy.shape}")
    return xy


def _check_lens(lens, shape) -> Lens:
    """`lens` as a Lens for frames of `shape` (H, W), or ParameterError / ShapeError naming it."""
    if not isinstance(lens, Lens):
        raise ParameterError(f"`lens` must be an attitude.Lens (e.g. calibrate_camera(...).lens), got "
                             f"{type(lens).__name__}")
    check_positive("lens.focal_length_px", lens.focal_length_px)
    for name in ("k1", "cx", "cy"):
        check_finite(f"lens.{name}", getattr(lens, name))
    if tuple(int(v) for v in lens.shape) != tuple(shape):
        raise ShapeError(f"`lens` is for frames of shape {tuple(lens.shape)}, the frame has shape {tuple(shape)}")
    return lens


def _result(R, lens, det_xy, det_index, ref_rows, stars, inl, res, radius, n_pred, n_det, n_trials, n_fixed,
            min_matches, false_alarm, t0, n_hyp) -> SolveResult:
    """Assemble a SolveResult from a fit."""
    v_det = lens.unproject(det_xy)
    v_pred = stars.vectors[ref_rows] @ R.T
    ang = angular_separation(v_det, v_pred) / RAD_PER_ARCSEC
    pred_xy = det_xy - res
    matches = Table(
        {
            "det_index": np.asarray(det_index, dtype=np.int64),
            "cat_id": stars.ids[ref_rows],
            "mag": stars.mag[ref_rows],
            "x": det_xy[:, 0],
            "y": det_xy[:, 1],
            "x_pred": pred_xy[:, 0],
            "y_pred": pred_xy[:, 1],
            "dx_px": res[:, 0],
            "dy_px": res[:, 1],
            "residual_arcsec": ang,
            "inlier": np.asarray(inl, dtype=bool),
        }
    )
    n_in = int(np.count_nonzero(inl))
    n_match = len(det_xy)
    p_false = false_match_probability(n_match, n_pred, n_det, lens.shape[0] * lens.shape[1], radius,
                                      n_fixed=n_fixed, n_trials=n_trials)
    ra, dec, roll = radecroll_from_matrix(R)
    solved = n_match >= min_matches and p_false <= false_alarm and n_in >= 3
    if solved:
        reason = "solved"
    elif n_match < min_matches:
        reason = f"only {n_match} catalogue stars matched; at least `min_matches`={min_matches} are needed"
    elif n_in < 3:
        reason = f"only {n_in} matched stars are usable for the fit (the others are flagged or outliers)"
    else:
        reason = f"false-match probability {p_false:.3g} is above `false_alarm`={false_alarm:g}"
    rms_px = (float(np.sqrt(np.mean(res[inl, 0] ** 2))), float(np.sqrt(np.mean(res[inl, 1] ** 2)))) if n_in else (
        float("nan"), float("nan"))
    kw = dict(
        ra_deg=ra, dec_deg=dec, roll_deg=roll, fov_deg=lens.fov_deg(), focal_length_px=lens.focal_length_px,
        k1=lens.k1, rms_arcsec=float(np.sqrt(np.mean(ang[inl] ** 2))) if n_in else float("nan"), rms_px=rms_px,
        n_matches=n_match, n_fit=n_in, n_detections=n_det, n_predicted=int(n_pred), p_false=p_false, matches=matches,
        rotation=R, shape=tuple(lens.shape), principal_point=(lens.cx, lens.cy), epoch=stars.epoch,
        n_hypotheses=n_hyp, time_s=time.perf_counter() - t0, ref_vectors=stars.vectors[ref_rows],
    )
    if not solved:
        log.info("not solved: %s", reason)
    return SolveResult(solved, reason, **kw)


# ---------------------------------------------------------------------------
# tracking
# ---------------------------------------------------------------------------
def track(xy, shape, attitude, *, fov_deg=None, focal_length_px=None, k1=None, principal_point=None,
          lens: Lens | None = None, stars: ReferenceStars | None = None, mag_limit: float = 6.5, epoch=None, match_radius_px: float = 3.0,
          iterations: int = 4, fit_focal: bool = True, fit_distortion=None, min_focal: int = 5,
          min_distortion: int = 8, clip: float = 4.0, clip_floor_px: float = 0.5, min_matches: int = 6,
          false_alarm: float = 1e-6, fit_mask=None, _n_trials: int = 1, _n_fixed: int = 0, _n_hyp: int = 0,
          _t0=None) -> SolveResult:
    """Attitude from an approximate attitude: predict, match, fit, repeat.

    Parameters
    ----------
    xy : array_like of shape (n, 2)
        Detected (x, y), pixels (rows with NaN are ignored; indices refer to `xy`).
    shape : (int, int)
        Frame shape (H, W).
    attitude : ndarray (3, 3), quaternion or (ra_deg, dec_deg, roll_deg)
        Approximate attitude (see :func:`startrack.camera.as_attitude_matrix`).
    fov_deg, focal_length_px : float
        The camera: horizontal field of view (degrees) or focal length (px); one is required
        unless `lens` is given.
    k1 : float, optional
        Starting radial distortion (OpenCV k1); default 0.
    principal_point : (float, float), optional
        Default the frame centre.
    lens : Lens, optional
        A fixed camera (focal length, k1, principal point), e.g.
        ``calibrate_camera(...).lens``: it is used as is and only the attitude
        is fitted. Excludes `fov_deg`, `focal_length_px`, `k1` and
        `principal_point`.
    stars : ReferenceStars, optional
        Default :func:`reference_stars` (BSC, `mag_limit`, `epoch`).
    match_radius_px : float, optional
        Match radius of the first iteration, pixels; later iterations use
        min(this, max(1 px, 5 x the RMS residual)).
    iterations : int, optional
        Predict-match-fit rounds.
    fit_focal : bool, optional
        Fit the focal length when at least `min_focal` stars match.
    fit_distortion : bool or None, optional
        Fit k1; None (default) when at least `min_distortion` stars match.
    clip, clip_floor_px : float, optional
        Outlier rejection (see :func:`fit_camera`).
    min_matches : int, optional
        Fewest inlier matches for a solution.
    false_alarm : float, optional
        Largest accepted false-match probability.
    fit_mask : array_like of bool (n,), optional
        Detections allowed in the fit (e.g. not saturated); others can match
        but do not pull.

    Returns
    -------
    SolveResult
    """
    from startrack.sky.rotations import as_attitude_matrix

    t0 = time.perf_counter() if _t0 is None else _t0
    h, w = check_frame_shape("shape", shape)
    xy = _check_xy(xy)
    R = as_attitude_matrix(attitude)
    if lens is not None:
        given = [n for n, v in (("fov_deg", fov_deg), ("focal_length_px", focal_length_px), ("k1", k1),
                                ("principal_point", principal_point)) if v is not None]
        if given:
            raise ParameterError(f"`lens` fixes the camera: do not also give {', '.join(f'`{g}`' for g in given)}")
        lens = _check_lens(lens, (h, w))
        fit_focal, fit_distortion = False, False
    elif focal_length_px is None:
        if fov_deg is None:
            raise ParameterError("give `fov_deg`, `focal_length_px` or `lens`, got none")
        check_positive("fov_deg", fov_deg)
        lens = Lens.from_fov(fov_deg, (h, w))
    else:
        check_positive("focal_length_px", focal_length_px)
        lens = Lens(float(focal_length_px), 0.0, (w - 1) / 2.0, (h - 1) / 2.0, (h, w))
    if k1 is not None:
        check_finite("k1", k1)
        lens = lens.replace(k1=float(k1))
    if principal_point is not None:
        cx, cy = (float(v) for v in principal_point)
        lens = lens.replace(cx=cx, cy=cy)
    check_positive("match_radius_px", match_radius_px)
    if stars is None:
        stars = reference_stars(mag_limit=mag_limit, epoch=epoch)
    good = np.all(np.isfinite(xy), axis=1)
    det_index = np.flatnonzero(good)
    det_xy = xy[good]
    mask = np.ones(len(xy), dtype=bool) if fit_mask is None else np.asarray(fit_mask, dtype=bool)
    if mask.shape != (len(xy),):
        raise ShapeError(f"`fit_mask` must have shape ({len(xy)},), got {mask.shape}")
    mask = mask[good]
    n_det = len(det_xy)
    base = dict(n_detections=n_det, shape=(h, w), epoch=stars.epoch, n_hypotheses=_n_hyp)
    if n_det < min_matches:
        return _not_solved(f"only {n_det} stars detected; at least `min_matches`={min_matches} are needed", **base)
    tree = cKDTree(det_xy)
    radius = float(match_radius_px)
    fit = None
    for it in range(max(int(iterations), 1)):
        rows, pred = _predict(stars, R, lens)
        pi, dj, _ = match_stars(pred, det_xy, radius, det_tree=tree)
        if len(pi) < 3:
            return _not_solved(f"only {len(pi)} catalogue stars matched within {radius:.3g} px "
                               f"({len(rows)} predicted on the frame)", **base, n_predicted=len(rows))
        n = len(pi)
        ff = fit_focal and n >= min_focal
        fd = (n >= min_distortion) if fit_distortion is None else (bool(fit_distortion) and n >= min_distortion)
        fm = mask[dj] if mask[dj].sum() >= 3 else None
        R, lens, inl, res = fit_camera(det_xy[dj], stars.vectors[rows[pi]], R, lens, fit_focal=ff,
                                       fit_distortion=fd, clip=clip, clip_floor_px=clip_floor_px, fit_mask=fm)
        fit = (rows, pi, dj, inl, res, radius)
        rms = float(np.sqrt(np.mean(np.sum(res[inl] ** 2, axis=1))))
        radius = min(float(match_radius_px), max(1.0, 5.0 * rms))
    rows, pi, dj, inl, res, radius = fit
    # final statistics on the last match
    return _result(R, lens, det_xy[dj], det_index[dj], rows[pi], stars, inl, res, radius, len(rows), n_det,
                   max(_n_trials, 1), _n_fixed, min_matches, false_alarm, t0, _n_hyp)


# ---------------------------------------------------------------------------
# lost in space
# ---------------------------------------------------------------------------
def _triangle_order(n):
    """Triangles of n stars, those made of the brightest first (largest index ascending)."""
    return sorted(itertools.combinations(range(n), 3), key=lambda t: (t[2], t[1], t[0]))


def identify(xy, shape, fov_deg=None, *, lens: Lens | None = None, stars: ReferenceStars | None = None, mag_limit: float = 6.5,
             epoch=None, n_brightest: int = 12, fov_tolerance: float = 0.01, centroid_tolerance_px: float = 1.0,
             match_radius_px: float = 3.0, min_matches: int = 6, false_alarm: float = 1e-6,
             max_candidates: int = 500, min_side_px: float = 20.0, refine: bool = True, fit_mask=None,
             **track_kw) -> SolveResult:
    """Lost-in-space identification: attitude from detections and a nominal field of view alone.

    Parameters
    ----------
    xy : array_like of shape (n, 2)
        Detected (x, y), pixels, brightest first (rows with NaN are skipped;
        match indices refer to rows of `xy`).
    shape : (int, int)
        Frame shape (H, W).
    fov_deg : float
        Nominal horizontal field of view, degrees (outer pixel edges).
        May be None when `lens` is given.
    lens : Lens, optional
        A calibrated camera (e.g. ``calibrate_camera(...).lens``): the
        detections are unprojected through it (distortion and principal point
        included), and the refinement fits the attitude only (see
        :func:`track`). If `fov_deg` is given too, the two must agree within
        `fov_tolerance`.
    stars : ReferenceStars, optional
        Default :func:`reference_stars` (BSC to `mag_limit` at `epoch`).
    mag_limit : float, optional
        Faintest catalogue magnitude; default 6.5.
    epoch : float, optional
        Frame epoch, decimal years, for proper motion; default none (J2000).
    n_brightest : int, optional
        Detections used to form triangles; default 12.
    fov_tolerance : float, optional
        Relative error of `fov_deg` tolerated; default 0.01 (1%).
    centroid_tolerance_px : float, optional
        Centroid (and distortion) error tolerated on each star in the
        triangle lookup, pixels; default 1.
    match_radius_px : float, optional
        Radius for verification matches, pixels; default 3.
    min_matches : int, optional
        Fewest matched catalogue stars for a solution; default 6.
    false_alarm : float, optional
        Largest accepted false-match probability; default 1e-6.
    max_candidates : int, optional
        Catalogue triples verified per detected triangle, best-fitting first.
    min_side_px : float, optional
        Skip triangles with a side shorter than this, pixels.
    refine : bool, optional
        Run :func:`track` (focal length and distortion fit) on the accepted
        hypothesis; default True.
    fit_mask : array_like of bool (n,), optional
        Detections allowed in the refinement fit.
    **track_kw
        Passed to :func:`track` (iterations, clip, fit_distortion, ...).

    Returns
    -------
    SolveResult
        ``solved`` False with a `reason` when no hypothesis passes: too few
        detections, too few catalogue stars in the field, a wrong field of
        view.

    Raises
    ------
    ParameterError
        A parameter out of range.
    ShapeError
        `xy` is not (n, 2).
    """
    t0 = time.perf_counter()
    h, w = check_frame_shape("shape", shape)
    xy = _check_xy(xy)
    if lens is not None:
        lens = _check_lens(lens, (h, w))
        if fov_deg is None:
            fov_deg = lens.fov_deg()
    elif fov_deg is None:
        raise ParameterError("give `fov_deg` (nominal field of view, degrees) or a calibrated `lens`, got neither")
    check_positive("fov_deg", fov_deg)
    if fov_deg >= 120:
        raise ParameterError(f"`fov_deg` must be < 120 (a narrow-field pinhole camera), got {fov_deg!r}")
    check_nonnegative("fov_tolerance", fov_tolerance)
    if fov_tolerance >= 0.5:
        raise ParameterError(f"`fov_tolerance` must be < 0.5 (relative), got {fov_tolerance!r}")
    check_positive("centroid_tolerance_px", centroid_tolerance_px)
    check_positive("match_radius_px", match_radius_px)
    check_positive("false_alarm", false_alarm)
    if int(min_matches) != min_matches or min_matches < 4:
        raise ParameterError(f"`min_matches` must be an integer >= 4, got {min_matches!r}")
    if int(n_brightest) != n_brightest or n_brightest < 3:
        raise ParameterError(f"`n_brightest` must be an integer >= 3, got {n_brightest!r}")
    if lens is not None and abs(lens.fov_deg() / fov_deg - 1.0) > fov_tolerance:
        raise ParameterError(f"`lens` has a field of view of {lens.fov_deg():.4f} deg, `fov_deg`={fov_deg!r} differs "
                             f"by more than `fov_tolerance`={fov_tolerance!r}")
    if stars is None:
        stars = reference_stars(mag_limit=mag_limit, epoch=epoch)
    good = np.all(np.isfinite(xy), axis=1)
    det_index = np.flatnonzero(good)
    det_xy = xy[good]
    n_det = len(det_xy)
    base = dict(n_detections=n_det, shape=(h, w), epoch=stars.epoch)
    if n_det < 3:
        return _not_solved(f"only {n_det} stars detected: too few to identify (at least 3, better "
                           f"`min_matches`={min_matches})", **base)
    if n_det < min_matches:
        return _not_solved(f"only {n_det} stars detected; at least `min_matches`={min_matches} are needed", **base)
    fixed = lens is not None
    lens0 = lens if fixed else Lens.from_fov(fov_deg, (h, w))
    f0 = lens0.focal_length_px
    det_v = lens0.unproject(det_xy)
    # undistorted normalised coordinates (u, v) of the detections
    det_uv = det_v[:, :2] / det_v[:, 2:] if fixed else (det_xy - [lens0.cx, lens0.cy]) / f0
    max_angle = 2.0 * lens0.half_diagonal() * (1.0 + fov_tolerance) + 4.0 * centroid_tolerance_px / f0
    table = _starid.pair_table(stars.vectors, max_angle)
    abs_tol = np.sqrt(2.0) * centroid_tolerance_px / f0
    tree = cKDTree(det_xy)
    area = float(h * w)
    nb = min(int(n_brightest), n_det)
    n_check = min(3 * int(n_brightest), n_det)
    n_hyp = 0
    best = (0, 0, 1.0)  # matches, predicted, p of the best rejected hypothesis
    cat_v = stars.vectors
    for tri in _triangle_order(nb):
        dv = det_v[list(tri)]
        sides = np.array([angular_separation(dv[0], dv[1]), angular_separation(dv[0], dv[2]),
                          angular_separation(dv[1], dv[2])])
        if sides.min() * f0 < min_side_px or sides.max() > max_angle:
            continue
        triples, scale, _ = _starid.triangle_candidates(table, dv, abs_tol=abs_tol, scale_tolerance=fov_tolerance,
                                                        max_candidates=max_candidates)
        if len(triples) == 0:
            continue
        # Wahba for all candidates at once, the triangle rescaled by each candidate's scale factor
        uv = det_uv[list(tri)]
        body = np.concatenate([uv[None] * scale[:, None, None], np.ones((len(scale), 3, 1))], axis=2)
        body /= np.linalg.norm(body, axis=2, keepdims=True)
        R_all = _wahba_batch(body, cat_v[triples])
        # pyramid check, vectorised over candidates: how many of the 3 n_brightest brightest detections
        # land on a catalogue star; a candidate needs a fourth star beyond its own triangle to be verified
        uv_b = det_uv[:n_check]
        vb = np.concatenate([uv_b[None] * scale[:, None, None], np.ones((len(scale), n_check, 1))], axis=2)
        vb /= np.linalg.norm(vb, axis=2, keepdims=True)
        sky = np.einsum("mji,mnj->mni", R_all, vb)  # R^T b for each candidate m, detection n
        chord = 2.0 * np.sin(0.5 * match_radius_px / f0)
        d_sky, i_sky = stars.tree.query(sky.reshape(-1, 3), k=1, distance_upper_bound=chord)
        # distinct catalogue stars hit per candidate (two detections of one star count once)
        hit = np.where(np.isfinite(d_sky), i_sky, -1).reshape(len(scale), n_check)
        hit = np.sort(hit, axis=1)
        n_bright = ((hit[:, 1:] != hit[:, :-1]) & (hit[:, 1:] >= 0)).sum(axis=1) + (hit[:, 0] >= 0)
        n_hyp_done = n_hyp
        for m in np.flatnonzero(n_bright >= 4):
            n_hyp = n_hyp_done + m + 1
            lens = lens0 if fixed else lens0.replace(focal_length_px=f0 / scale[m])
            R = R_all[m]
            rows, pred = _predict(stars, R, lens)
            pi, dj, _ = match_stars(pred, det_xy, match_radius_px, det_tree=tree)
            k = len(pi)
            if k < 4:
                continue
            # re-solve on every match (scale from the matched pairs), then verify again
            bm = lens.unproject(det_xy[dj])
            rm = cat_v[rows[pi]]
            R2, _, _ = solve_attitude(bm, rm, clip=np.inf)
            rows, pred = _predict(stars, R2, lens)
            pi2, dj2, _ = match_stars(pred, det_xy, match_radius_px, det_tree=tree)
            if len(pi2) >= k:
                R, pi, dj, k = R2, pi2, dj2, len(pi2)
            pf = false_match_probability(k, len(rows), n_det, area, match_radius_px, n_fixed=3, n_trials=n_hyp)
            if (k, -pf) > (best[0], -best[2]):
                best = (k, len(rows), pf)
            if k >= min_matches and pf <= false_alarm:
                log.debug("accepted hypothesis %d: triangle %s, %d matches, p_false %.3g", n_hyp, tri, k, pf)
                if not refine:
                    res = det_xy[dj] - pred[pi]
                    inl = np.ones(k, dtype=bool)
                    return _result(R, lens, det_xy[dj], det_index[dj], rows[pi], stars, inl, res,
                                   match_radius_px, len(rows), n_det, n_hyp, 3, min_matches, false_alarm, t0, n_hyp)
                mask = None if fit_mask is None else np.asarray(fit_mask, dtype=bool)
                kw = dict(match_radius_px=match_radius_px, min_matches=min_matches, false_alarm=false_alarm)
                kw.update(track_kw)
                cam = dict(lens=lens) if fixed else dict(focal_length_px=lens.focal_length_px)
                return track(xy, (h, w), R, stars=stars, fit_mask=mask, _n_trials=n_hyp, _n_fixed=3, _n_hyp=n_hyp,
                             _t0=t0, **cam, **kw)
        n_hyp = n_hyp_done + len(triples)
    if n_hyp == 0:
        reason = (f"no triangle of the {nb} brightest detections matches the catalogue (V <= {stars.mag_limit:g}) "
                  f"at `fov_deg`={fov_deg:g} +- {100 * fov_tolerance:g}%: wrong field of view, or too few "
                  "catalogue stars in the field")
    elif best[0] == 0:
        reason = (f"no attitude hypothesis passed ({n_hyp} tested): none was confirmed by a fourth catalogue star "
                  f"(V <= {stars.mag_limit:g}) among the {n_check} brightest detections. Too few catalogue stars in "
                  "the field, or a wrong field of view")
    else:
        reason = (f"no attitude hypothesis passed ({n_hyp} tested): the best matched {best[0]} of {best[1]} predicted "
                  f"catalogue stars (V <= {stars.mag_limit:g}), false-match probability {best[2]:.3g}; needed "
                  f">= {min_matches} matches and probability <= {false_alarm:g}. Too few catalogue stars in the "
                  "field, or a wrong field of view")
    return _not_solved(reason, **base, n_hypotheses=n_hyp, time_s=time.perf_counter() - t0)


# ---------------------------------------------------------------------------
# joint camera calibration from several frames
# ---------------------------------------------------------------------------
#: finite-difference steps for the covariance: rotation (rad), df (relative), k1, principal point (px)
_COV_STEPS = (1e-6, 1e-6, 1e-4, 1e-2)


@dataclasses.dataclass
class CameraCalibration:
    """One camera fitted to several frames (:func:`calibrate_camera`).

    Attributes
    ----------
    lens : Lens
        The common camera: focal length, k1, principal point (cx, cy), shape.
    sigma : dict
        1-sigma uncertainties of ``focal_length_px`` (px), ``k1``, ``cx``,
        ``cy`` (px) and ``fov_deg``, from the Jacobian at the solution
        (covariance s^2 (J^T J)^-1, s^2 the residual variance per degree of
        freedom); 0 for parameters held fixed.
    correlation : ndarray (4, 4)
        Correlation matrix of (f, k1, cx, cy); NaN rows for fixed ones.
    rotations : list of ndarray (3, 3)
        Attitude matrix per frame, ``v_cam = R @ v_icrs``.
    attitudes_deg : ndarray (m, 3)
        RA, Dec, roll per frame (tetra3 convention), degrees.
    attitude_sigma_arcsec : ndarray (m, 3)
        1-sigma of the rotation about the camera x, y (cross-boresight) and
        z (roll) axes per frame, arcsec.
    residuals : list of ndarray (n_j, 2)
        Detected minus predicted (dx, dy) of every input star, pixels.
    inliers : list of ndarray of bool (n_j,)
        Stars kept in the final fit.
    rms_px : ndarray (m, 2)
        Per-frame RMS residual per axis (x, y) of the inliers, pixels.
    rms_arcsec : ndarray (m,)
        Per-frame RMS angular residual of the inliers, arcsec.
    pooled_rms_px : ndarray (2,)
        RMS per axis over all frames' inliers, pixels.
    pooled_rms_px_dof : ndarray (2,)
        The same scaled by sqrt(2n / (2n - n_params)) for the fitted parameters.
    pooled_rms_arcsec : float
        RMS angular residual over all frames' inliers, arcsec.
    n_fit : ndarray of int (m,)
        Inliers per frame.
    n_params : int
        Parameters fitted (3 per frame plus the free camera terms).
    """

    lens: Lens
    sigma: dict
    correlation: np.ndarray
    rotations: list
    attitudes_deg: np.ndarray
    attitude_sigma_arcsec: np.ndarray
    residuals: list
    inliers: list
    rms_px: np.ndarray
    rms_arcsec: np.ndarray
    pooled_rms_px: np.ndarray
    pooled_rms_px_dof: np.ndarray
    pooled_rms_arcsec: float
    n_fit: np.ndarray
    n_params: int

    @property
    def fov_deg(self) -> float:
        """True horizontal field of view of the fitted lens, degrees (see :meth:`Lens.fov_deg`)."""
        return self.lens.fov_deg()

    def to_dict(self) -> dict:
        """Plain Python types for ``json.dumps``."""
        ln = self.lens
        return {
            "focal_length_px": float(ln.focal_length_px), "k1": float(ln.k1),
            "principal_point": [float(ln.cx), float(ln.cy)], "shape": [int(v) for v in ln.shape],
            "fov_deg": float(self.fov_deg), "sigma": {k: float(v) for k, v in self.sigma.items()},
            "correlation": np.where(np.isfinite(self.correlation), self.correlation, 0.0).tolist(),
            "frames": [
                {"ra_deg": float(a[0]), "dec_deg": float(a[1]), "roll_deg": float(a[2]),
                 "attitude_sigma_arcsec": [float(v) for v in s], "rms_px": [float(v) for v in r],
                 "rms_arcsec": float(ra), "n_stars": int(len(i)), "n_fit": int(nf),
                 "rotation": np.asarray(R).tolist()}
                for a, s, r, ra, i, nf, R in zip(self.attitudes_deg, self.attitude_sigma_arcsec, self.rms_px,
                                                 self.rms_arcsec, self.inliers, self.n_fit, self.rotations)],
            "pooled_rms_px": [float(v) for v in self.pooled_rms_px],
            "pooled_rms_px_dof": [float(v) for v in self.pooled_rms_px_dof],
            "pooled_rms_arcsec": float(self.pooled_rms_arcsec), "n_params": int(self.n_params),
        }


def _calibration_frame(i, item, stars):
    """(det_xy, ref_vectors, R0 or None, lens or None) of one input of :func:`calibrate_camera`."""
    name = f"`frames`[{i}]"
    if isinstance(item, SolveResult):
        if not item.solved:
            raise ParameterError(f"{name} is not solved ({item.reason}): pass solved frames only")
        m = item.matches
        keep = np.asarray(m["inlier"], dtype=bool)
        xy = np.column_stack([m["x"], m["y"]]).astype(float)[keep]
        if item.ref_vectors is not None:
            ref = np.asarray(item.ref_vectors, dtype=float)[keep]
        else:  # a result built by hand: look the stars up by id
            st = reference_stars(epoch=item.epoch) if stars is None else stars
            row = {int(h): j for j, h in enumerate(st.ids)}
            ids = np.asarray(m["cat_id"])[keep]
            missing = [int(c) for c in ids if int(c) not in row]
            if missing:
                raise ParameterError(f"{name}: catalogue ids {missing[:5]} are not in `stars`")
            ref = st.vectors[[row[int(c)] for c in ids]]
        return xy, ref, np.asarray(item.rotation, dtype=float), item.lens
    if not isinstance(item, (tuple, list)) or len(item) not in (2, 3):
        raise ParameterError(f"{name} must be a solved SolveResult or a tuple (xy (n, 2), ref_vectors (n, 3)"
                             f"[, R0 (3, 3)]), got {type(item).__name__}")
    xy = check_points(f"frames[{i}] xy", item[0], 2)
    ref = check_points(f"frames[{i}] ref_vectors", item[1], 3)
    if len(xy) != len(ref):
        raise ShapeError(f"{name}: xy has {len(xy)} rows, ref_vectors {len(ref)}")
    check_finite(f"frames[{i}] xy", xy)
    check_finite(f"frames[{i}] ref_vectors", ref)
    R0 = None
    if len(item) == 3:
        R0 = np.asarray(item[2], dtype=float)
        if R0.shape != (3, 3):
            raise ShapeError(f"{name}: R0 must be (3, 3), got {R0.shape}")
    return xy, ref / np.linalg.norm(ref, axis=1, keepdims=True), R0, None


def calibrate_camera(frames, shape=None, *, lens: Lens | None = None, fov_deg=None, fit_principal_point: bool = True,
                     fit_distortion: bool = True, clip: float = 4.0, clip_floor_px: float = 0.5,
                     max_iter: int = 10, min_stars: int = 5, stars: ReferenceStars | None = None) -> CameraCalibration:
    """One camera (focal length, k1, principal point) and one attitude per frame, fitted to several frames.

    A bundle adjustment over the matched star pairs of frames taken with one
    camera: the same model and residuals as :func:`fit_camera` (pinhole +
    OpenCV k1, :class:`Lens`), with the focal length, k1 and optionally the
    principal point shared by all frames. With 12-20 stars per frame k1 and
    f are poorly determined frame by frame (and the principal point not at
    all); pooled, they are pinned down. The result's ``lens`` can be reused
    with ``solve_frame(..., lens=cal.lens)`` / ``track(..., lens=...)``.

    Parameters
    ----------
    frames : sequence of SolveResult or of tuples
        Per frame either a solved :class:`SolveResult` (its inlier matches
        and attitude are used; its lens is a starting value), or a tuple
        ``(xy, ref_vectors)`` / ``(xy, ref_vectors, R0)``: detected (x, y)
        (n, 2) px, catalogue ICRS unit vectors (n, 3) and a starting
        attitude (3, 3) (default: Wahba on the starting lens). At least 2.
    shape : (int, int), optional
        Frame shape (H, W); default that of the results.
    lens : Lens, optional
        Starting camera. Default: the median focal length and k1 of the
        results with the principal point at the frame centre; with tuples
        only, from `fov_deg`.
    fov_deg : float, optional
        Nominal horizontal field of view for the starting camera (tuples
        without `lens`).
    fit_principal_point : bool, optional
        Free the principal point (cx, cy) (default True); else it stays at
        the starting lens's.
    fit_distortion : bool, optional
        Free k1 (default True).
    clip : float, optional
        Reject stars whose residual norm exceeds `clip` times the robust
        per-axis sigma pooled over the frames (median norm / 1.1774);
        ``inf`` keeps every star. Default 4.
    clip_floor_px : float, optional
        Never reject a residual below this, pixels; default 0.5.
    max_iter : int, optional
        Largest number of reject-and-refit rounds.
    min_stars : int, optional
        Fewest stars per frame (default 5, at least 3).
    stars : ReferenceStars, optional
        Catalogue to look up results that carry no ``ref_vectors``.

    Returns
    -------
    CameraCalibration

    Raises
    ------
    ParameterError
        Fewer than 2 frames, a frame not solved or with fewer than
        `min_stars` stars, results of different frame shapes, no starting
        camera.
    SolveError
        Too few stars left for the parameters after clipping.

    Notes
    -----
    Parameters: a rotation vector per frame (3 m), f, k1, cx, cy; Levenberg-
    Marquardt (:func:`scipy.optimize.least_squares`) on the pixel residuals,
    clipping as in :func:`fit_camera` but with one sigma for all frames (a
    frame must keep 3 stars). Uncertainties from the central-difference
    Jacobian at the solution; they assume white, equal per-axis errors.
    A shift of the principal point is nearly a rotation of every frame; it
    is told apart by the projection's curvature and the distortion, so its
    uncertainty is a few px for ~15 stars per frame at 0.05 px.
    """
    if isinstance(frames, (SolveResult, np.ndarray)) or not hasattr(frames, "__len__"):
        raise ParameterError(f"`frames` must be a sequence of solved frames, got {type(frames).__name__}")
    if len(frames) < 2:
        raise ParameterError(f"`frames` must hold at least 2 frames of one camera, got {len(frames)}")
    if int(min_stars) != min_stars or min_stars < 3:
        raise ParameterError(f"`min_stars` must be an integer >= 3, got {min_stars!r}")
    check_positive("clip", clip, allow_inf=True)
    check_nonnegative("clip_floor_px", clip_floor_px)
    items = [_calibration_frame(i, f, stars) for i, f in enumerate(frames)]
    shapes = {tuple(int(v) for v in it[3].shape) for it in items if it[3] is not None}
    if shape is None:
        if not shapes:
            raise ParameterError("give `shape` (H, W): the frames are matched pairs without a frame shape")
        if len(shapes) > 1:
            raise ParameterError(f"`frames` come from frames of different shapes {sorted(shapes)}: one camera only")
        shape = shapes.pop()
    h, w = check_frame_shape("shape", shape)
    if shapes and shapes != {(h, w)}:
        raise ParameterError(f"`shape`={(h, w)} differs from the results' frame shape(s) {sorted(shapes)}")
    for i, (xy, _, _, _) in enumerate(items):
        if len(xy) < min_stars:
            raise ParameterError(f"`frames`[{i}] has {len(xy)} matched stars; each frame needs at least "
                                 f"`min_stars`={min_stars}")
    if lens is not None:
        lens0 = _check_lens(lens, (h, w))
    elif any(it[3] is not None for it in items):
        lenses = [it[3] for it in items if it[3] is not None]
        lens0 = Lens(float(np.median([ln.focal_length_px for ln in lenses])),
                     float(np.median([ln.k1 for ln in lenses])), (w - 1) / 2.0, (h - 1) / 2.0, (h, w))
    elif fov_deg is not None:
        check_positive("fov_deg", fov_deg)
        lens0 = Lens.from_fov(fov_deg, (h, w))
    else:
        raise ParameterError("give a starting `lens` or `fov_deg`: the frames are matched pairs without a camera")
    R0s = []
    for xy, ref, R0, _ in items:
        if R0 is None:
            R0, _, _ = solve_attitude(lens0.unproject(xy), ref)
        R0s.append(R0)
    data = [(xy, ref) for xy, ref, _, _ in items]
    allowed = [np.ones(len(xy), dtype=bool) for xy, _ in data]
    Rs, ln, inl, res, p, free, model = _fit_frames(
        data, R0s, lens0, allowed, fit_focal=True, fit_distortion=fit_distortion,
        fit_principal_point=fit_principal_point, clip=clip, clip_floor_px=clip_floor_px, max_iter=max_iter)
    m = len(data)
    # covariance from a central-difference Jacobian on the inliers at the solution
    steps = np.concatenate([np.full(3 * m, _COV_STEPS[0]), [_COV_STEPS[1], _COV_STEPS[2], _COV_STEPS[3],
                                                            _COV_STEPS[3]]])
    idx = np.flatnonzero(free)
    J = np.empty((2 * sum(int(k.sum()) for k in inl), len(idx)))
    for c, k in enumerate(idx):  # one column per parameter
        dp = np.zeros_like(p)
        dp[k] = steps[k]
        J[:, c] = (_stacked_residuals(model, p + dp, data, inl) - _stacked_residuals(model, p - dp, data, inl)) / (
            2 * steps[k])
    r = _stacked_residuals(model, p, data, inl)
    dof = len(r) - len(idx)
    s2 = float(r @ r) / dof if dof > 0 else float("nan")
    cov_free = np.linalg.pinv(J.T @ J) * s2
    cov = np.full((len(p), len(p)), np.nan)
    cov[np.ix_(idx, idx)] = cov_free
    lcov = cov[3 * m:, 3 * m:].copy()
    lcov[0, :] *= lens0.focal_length_px  # df -> f in px
    lcov[:, 0] *= lens0.focal_length_px
    sd = np.sqrt(np.diag(lcov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = lcov / np.outer(sd, sd)
    sd = np.where(np.isfinite(sd), sd, 0.0)
    # FOV uncertainty from its gradient with respect to (f, k1) (the principal point barely moves it)
    g = np.array([(ln.replace(focal_length_px=ln.focal_length_px + 1e-3).fov_deg() - ln.fov_deg()) / 1e-3,
                  (ln.replace(k1=ln.k1 + 1e-5).fov_deg() - ln.fov_deg()) / 1e-5])
    c2 = np.nan_to_num(lcov[:2, :2])
    sigma = {"focal_length_px": float(sd[0]), "k1": float(sd[1]), "cx": float(sd[2]), "cy": float(sd[3]),
             "fov_deg": float(np.sqrt(max(g @ c2 @ g, 0.0)))}
    att_sd = np.sqrt(np.diag(cov)[:3 * m]).reshape(m, 3) / RAD_PER_ARCSEC
    rms_px, rms_as, angs = [], [], []
    for (xy, ref), R, r_j, k in zip(data, Rs, res, inl):
        rms_px.append(np.sqrt(np.mean(r_j[k] ** 2, axis=0)))
        ang = angular_separation(ln.unproject(xy[k]), ref[k] @ R.T) / RAD_PER_ARCSEC
        angs.append(ang)
        rms_as.append(float(np.sqrt(np.mean(ang**2))))
    pooled = np.concatenate([r_j[k] for r_j, k in zip(res, inl)])
    n = len(pooled)
    n_params = int(free.sum())
    pooled_rms = np.sqrt(np.mean(pooled**2, axis=0))
    log.info("camera calibration from %d frames: f %.2f +- %.2f px, k1 %.4f +- %.4f, principal point (%.1f, %.1f)",
             m, ln.focal_length_px, sigma["focal_length_px"], ln.k1, sigma["k1"], ln.cx, ln.cy)
    return CameraCalibration(
        lens=ln, sigma=sigma, correlation=corr, rotations=Rs,
        attitudes_deg=np.array([radecroll_from_matrix(R) for R in Rs]), attitude_sigma_arcsec=att_sd,
        residuals=res, inliers=inl, rms_px=np.array(rms_px), rms_arcsec=np.array(rms_as),
        pooled_rms_px=pooled_rms, pooled_rms_px_dof=pooled_rms * np.sqrt(2 * n / max(2 * n - n_params, 1)),
        pooled_rms_arcsec=float(np.sqrt(np.mean(np.concatenate(angs) ** 2))),
        n_fit=np.array([int(k.sum()) for k in inl]), n_params=n_params,
    )
