"""The camera fit: attitude, focal length, k1 and principal point by least squares on pixel residuals.

Model
-----
Pinhole with OpenCV's radial term k1 only (a :class:`startrack.camera.Camera`
with ``dist_coeffs = (k1, 0, 0, 0)`` and square pixels): normalised
undistorted coordinates (u, v) = (X/Z, Y/Z), r^2 = u^2 + v^2, pixel
x = cx + f u (1 + k1 r^2), y = cy + f v (1 + k1 r^2). Per frame a small
rotation (``R -> Rodrigues(delta) @ R``, camera axes), shared by the frames
of one camera the relative focal-length change, k1 and the principal point.
The fit is Levenberg-Marquardt with the analytic Jacobian (the derivatives of
the projection with respect to the rotation, f, k1, cx and cy), numpy only:
2-4 Jacobians for a frame. Outliers are rejected by iterative clipping of the residual norm at
`clip` times the robust per-axis sigma (median norm / 1.1774, the Rayleigh
median, :data:`startrack.attitude.estimation.RAYLEIGH_MEDIAN`), with a floor
of `clip_floor_px`.

:func:`fit_camera` fits one frame (principal point fixed);
:func:`calibrate_camera` fits several frames of one camera jointly (one focal
length, one k1 and optionally one principal point for all, one attitude per
frame, one pooled sigma) with parameter uncertainties from the Jacobian.
"""

from __future__ import annotations

__all__ = ["fit_camera", "calibrate_camera", "CameraCalibration", "check_attitude_camera"]

import dataclasses
import logging
import math

import numpy as np

from startrack._validate import check_finite, check_frame_shape, check_nonnegative, check_points, check_positive
from startrack.attitude.estimation import RAYLEIGH_MEDIAN, solve_attitude
from startrack.attitude.reference import ReferenceStars, reference_stars
from startrack.attitude.result import SolveResult
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError, SolveError
from startrack.sky import angular_separation
from startrack.sky.rotations import radecroll_from_matrix
from startrack.units import RAD_PER_ARCSEC

log = logging.getLogger(__name__)


def check_attitude_camera(lens, shape=None, name: str = "lens") -> Camera:
    """`lens` if it is a camera the attitude fit can use (for frames of `shape` (H, W) if given); else an error.

    The attitude code models a camera as a :class:`startrack.camera.Camera`
    with square pixels (fx == fy) and at most the radial term k1
    (``dist_coeffs`` (k1, 0, 0, 0)), e.g. ``calibrate_camera(...).lens``.

    Raises
    ------
    ParameterError
        Not a Camera, or one with fx != fy or other distortion terms.
    ShapeError
        A camera for frames of another shape.
    """
    if not isinstance(lens, Camera):
        raise ParameterError(f"`{name}` must be a startrack.camera.Camera (e.g. calibrate_camera(...).lens), got "
                             f"{type(lens).__name__}")
    if lens.fx != lens.fy:
        raise ParameterError(f"`{name}` must have square pixels (fx == fy) for the attitude fit, got fx={lens.fx!r}, "
                             f"fy={lens.fy!r}")
    if lens.dist_coeffs is not None and np.any(lens.dist_coeffs[1:]):
        raise ParameterError(f"`{name}` may have only the radial distortion term k1 (dist_coeffs (k1, 0, 0, 0)), got "
                             f"dist_coeffs={lens.dist_coeffs.tolist()}")
    if shape is not None and tuple(int(v) for v in lens.shape) != tuple(shape):
        raise ShapeError(f"`{name}` is for frames of shape {tuple(lens.shape)}, the frame has shape {tuple(shape)}")
    return lens


def _rotvec_matrix(w):
    """Rotation matrix of a rotation vector (Rodrigues), in scalar arithmetic (a 3-vector: numpy's overhead
    would dominate)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-15:
        return np.eye(3)
    x, y, z = x / th, y / th, z / th
    s, c = math.sin(th), 1.0 - math.cos(th)
    # I + sin(th) K + (1 - cos(th)) K^2, K the cross-product matrix of the unit axis (K^2 = k k^T - I)
    return np.array([[1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
                     [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
                     [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)]])


def _project_jacobian(ref, R, f, k1, cx, cy, f0, jac: bool = True):
    """Predicted (x, y) of catalogue vectors `ref` (n, 3) under `R` and the camera (f, k1, cx, cy), and the Jacobian.

    Returns ``pred`` (n, 2) px and, with `jac`, ``J`` (n, 2, 7): the derivatives of (x, y) with respect to a
    small rotation ``delta`` of the camera (``R -> Rodrigues(delta) @ R``, radians; columns 0-2) and to
    (df, k1, cx, cy) with f = f0 (1 + df) (columns 3-6). Vectors behind the camera give NaN, as
    :meth:`startrack.camera.Camera.vectors_to_pixels` does.
    """
    c = ref @ R.T
    z = c[:, 2]
    if not z.min(initial=np.inf) > 0:  # (NaN compares False)
        z = np.where(z > 0, z, np.nan)
    u, v = c[:, 0] / z, c[:, 1] / z
    uu, vv, uxv = u * u, v * v, u * v
    r2 = uu + vv
    d = 1.0 + k1 * r2
    fd = f * d
    pred = np.empty((len(c), 2))
    pred[:, 0] = u * fd + cx
    pred[:, 1] = v * fd + cy
    if not jac:
        return pred, None
    # d(x, y)/d(u, v): [[xu, xv], [xv, yv]]; d(u, v)/d(delta) from dc/d(delta) = -[c]x (dX = (0, Z, -Y),
    # dY = (-Z, 0, X), dZ = (Y, -X, 0)) and du/dc = (1, 0, -u) / Z, dv/dc = (0, 1, -v) / Z:
    # du = (-u v, 1 + u^2, -v), dv = (-(1 + v^2), u v, u)
    fk2 = 2.0 * f * k1
    xu, xv, yv = fd + fk2 * uu, fk2 * uxv, fd + fk2 * vv
    a, b = 1.0 + uu, 1.0 + vv
    J = np.empty((len(c), 2, 7))
    J[:, 0, 0] = -xu * uxv - xv * b
    J[:, 0, 1] = xu * a + xv * uxv
    J[:, 0, 2] = xv * u - xu * v
    J[:, 1, 0] = -xv * uxv - yv * b
    J[:, 1, 1] = xv * a + yv * uxv
    J[:, 1, 2] = yv * u - xv * v
    g = f0 * d
    J[:, 0, 3] = u * g
    J[:, 1, 3] = v * g
    h = f * r2
    J[:, 0, 4] = u * h
    J[:, 1, 4] = v * h
    J[:, :, 5:] = 0.0
    J[:, 0, 5] = 1.0
    J[:, 1, 6] = 1.0
    return pred, J


class _CameraModel:
    """One camera (f = f0 (1 + df), k1, cx, cy) and one attitude per frame: residuals and analytic Jacobian.

    The state is the list of rotations and ``cam = [df, k1, cx, cy]``; a step is a small rotation vector per
    frame (camera axes, radians; ``R_j -> Rodrigues(delta_j) @ R_j``) and a change of `cam`. `free` (3 m + 4,)
    selects the parameters fitted. Shared by :func:`fit_camera` (one frame) and :func:`calibrate_camera`.
    """

    def __init__(self, frames, lens: Camera, free):
        self.frames = frames
        self.lens0 = lens
        self.f0 = lens.focal_length_px
        self.free = free
        self.m = len(frames)

    def start(self):
        """The starting camera vector [df, k1, cx, cy]."""
        return np.array([0.0, self.lens0.k1, self.lens0.cx, self.lens0.cy])

    def lens(self, cam) -> Camera:
        """The Camera of a camera vector."""
        return self.lens0.replace(focal_length_px=float(self.f0 * (1.0 + cam[0])), k1=float(cam[1]),
                                  cx=float(cam[2]), cy=float(cam[3]))

    def residuals(self, Rs, cam, masks, jac: bool = True):
        """Predicted minus detected (x, y) of the masked stars, flattened, and the Jacobian on the free parameters."""
        f = self.f0 * (1.0 + cam[0])
        m = self.m
        if m == 1:  # one frame: its Jacobian's columns are the model's (3 rotation, then the camera)
            (xy, ref), mk = self.frames[0], masks[0]
            every = bool(mk.all())
            pred, Jj = _project_jacobian(ref if every else ref[mk], Rs[0], f, cam[1], cam[2], cam[3], self.f0, jac)
            r = (pred - (xy if every else xy[mk])).ravel()
            return r, (Jj.reshape(-1, 7)[:, self.free] if jac else None)
        rs = []
        counts = [np.count_nonzero(mk) for mk in masks]
        J = np.zeros((2 * sum(counts), 3 * m + 4)) if jac else None
        row = 0
        for j, ((xy, ref), R, mk) in enumerate(zip(self.frames, Rs, masks)):
            every = counts[j] == len(mk)
            pred, Jj = _project_jacobian(ref if every else ref[mk], R, f, cam[1], cam[2], cam[3], self.f0, jac)
            rs.append((pred - (xy if every else xy[mk])).ravel())
            if jac:
                n2 = 2 * len(pred)
                Jj = Jj.reshape(n2, 7)
                J[row:row + n2, 3 * j:3 * j + 3] = Jj[:, :3]
                J[row:row + n2, 3 * m:] = Jj[:, 3:]
                row += n2
        r = rs[0] if len(rs) == 1 else np.concatenate(rs)
        return r, (J[:, self.free] if jac else None)

    def step(self, Rs, cam, dp):
        """The state after a step `dp` of the free parameters."""
        full = np.zeros(3 * self.m + 4)
        full[self.free] = dp
        Rs = [_rotvec_matrix(full[3 * j:3 * j + 3]) @ R for j, R in enumerate(Rs)]
        return Rs, cam + full[3 * self.m:]


def _levenberg_marquardt(model: _CameraModel, Rs, cam, masks, max_steps: int = 50, extrapolate: bool = True):
    """Minimise the sum of squared residuals by Levenberg-Marquardt with the analytic Jacobian.

    Marquardt's scaling (the damping is proportional to diag(J^T J)), so the step does not depend on the
    parameters' units. Stops when the step's predicted lowering of the cost is below 1e-12 of it (the
    minimum to rounding), when the next step extrapolated from the last two accepted ones (their relative
    lowerings of the cost r_k, as r_k^2 / r_(k-1)) would lower it by less than that (the step to it is then
    not taken: this saves one Jacobian and one solve on a fit started close to its minimum, where the
    iteration converges fast; only with `extrapolate`: a poorly constrained parameter such as the principal
    point still moves), when the cost is zero to rounding, or after `max_steps` Jacobians. Trial
    steps are evaluated without the Jacobian; it is computed only for an accepted step.
    Returns (rotations, camera vector, residual vector).
    """
    r, J = model.residuals(Rs, cam, masks)
    cost = float(r @ r)
    lam = 1e-6
    prev_rel = None
    for _ in range(max_steps):
        if not np.isfinite(cost) or cost <= 1e-28 * len(r):
            break
        A = J.T @ J
        g = J.T @ r
        dA = np.diag(A).copy()
        dA[dA <= 0] = 1.0
        improved = False
        while lam <= 1e12:
            try:
                dp = -np.linalg.solve(A + lam * np.diag(dA), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            # predicted lowering of |r + J dp|^2
            predicted = -(2.0 * float(g @ dp) + float(dp @ A @ dp))
            if predicted <= 1e-12 * cost:
                return Rs, cam, r
            Rs_new, cam_new = model.step(Rs, cam, dp)
            r_new, _ = model.residuals(Rs_new, cam_new, masks, jac=False)
            cost_new = float(r_new @ r_new)
            if cost_new <= cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        # converged when the next step, extrapolated at the rate of this one (its relative lowering of the cost
        # over the previous step's), would lower the cost by less than 1e-12 of it: as the test above
        rel = (cost - cost_new) / cost_new if cost_new > 0 else 0.0
        if extrapolate and prev_rel is not None and rel * rel <= 1e-12 * prev_rel:
            return Rs_new, cam_new, r_new
        prev_rel = rel
        Rs, cam, cost = Rs_new, cam_new, cost_new
        r, J = model.residuals(Rs, cam, masks)
        lam = max(lam * 0.1, 1e-12)
    return Rs, cam, r


def _median(a) -> float:
    """The median of a non-empty 1-D array (as numpy's, without its overhead for a few dozen values)."""
    s = np.sort(a)
    h = len(s) // 2
    return float(s[h]) if len(s) % 2 else 0.5 * float(s[h - 1] + s[h])


def _fit_frames(frames, R0s, lens: Camera, allowed, *, fit_focal: bool, fit_distortion: bool,
                fit_principal_point: bool, clip: float, clip_floor_px: float, max_iter: int):
    """Least squares of one camera and one attitude per frame, with iterative clipping (pooled robust sigma).

    `frames` is a list of (det_xy (n_j, 2), ref (n_j, 3)); `allowed` a list of bool masks. Loops over frames
    in Python (a handful). Returns (rotations, lens, inliers, residuals, model, camera vector).
    """
    m = len(frames)
    free = np.concatenate([np.ones(3 * m, dtype=bool),
                           [fit_focal, fit_distortion, fit_principal_point, fit_principal_point]])
    model = _CameraModel(frames, lens, free)
    Rs, cam = [np.asarray(R, dtype=float) for R in R0s], model.start()
    inl = [a.copy() for a in allowed]
    everything = [np.ones(len(xy), dtype=bool) for xy, _ in frames]

    def residuals(Rs, cam):
        r, _ = model.residuals(Rs, cam, everything, jac=False)
        out, k = [], 0
        for xy, _ in frames:
            out.append(-r[k:k + 2 * len(xy)].reshape(-1, 2))
            k += 2 * len(xy)
        return out

    behind = [int(np.count_nonzero(ref @ R[2] <= 0)) for (_, ref), R in zip(frames, Rs)]
    if any(behind):
        raise ParameterError(f"{sum(behind)} of the matched catalogue stars are behind the camera under the starting "
                             "attitude `R0`: it must point the camera near the stars")
    for _ in range(max_iter):
        n_in = sum(int(k.sum()) for k in inl)
        if 2 * n_in < free.sum():
            raise SolveError(f"too few stars to fit: {n_in} for {int(free.sum())} parameters")
        Rs, cam, r_fit = _levenberg_marquardt(model, Rs, cam, inl, extrapolate=not fit_principal_point)
        if all(np.count_nonzero(k) == len(k) for k in inl):  # the fit's residuals are those of every star
            res, k0 = [], 0
            for xy, _ in frames:
                res.append(-r_fit[k0:k0 + 2 * len(xy)].reshape(-1, 2))
                k0 += 2 * len(xy)
        else:
            res = residuals(Rs, cam)
        norm = [np.hypot(r[:, 0], r[:, 1]) for r in res]
        if not np.isfinite(clip):
            break
        sig = _median(np.concatenate([nm[k] for nm, k in zip(norm, inl)])) / RAYLEIGH_MEDIAN
        new = [a & (nm <= max(clip * sig, clip_floor_px)) for a, nm in zip(allowed, norm)]
        if min(int(k.sum()) for k in new) < 3 or all(np.array_equal(a, b) for a, b in zip(new, inl)):
            break
        inl = new
    return Rs, model.lens(cam), inl, res, model, cam


def fit_camera(det_xy, ref_vectors, R0, lens: Camera, *, fit_focal: bool = True, fit_distortion: bool = True,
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
    lens : Camera
        Starting camera (focal length, k1, principal point, shape), square
        pixels and at most the radial term k1 (:func:`check_attitude_camera`).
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
    lens : Camera
    inliers : ndarray of bool (n,)
    residual_px : ndarray (n, 2)
        Detected minus predicted (dx, dy), pixels.

    Notes
    -----
    The one-frame case of :func:`calibrate_camera` (same model and residuals,
    principal point fixed).
    """
    lens = check_attitude_camera(lens)
    det_xy = np.asarray(det_xy, dtype=float).reshape(-1, 2)
    ref = check_points("ref_vectors", ref_vectors, 3)
    check_finite("det_xy", det_xy)
    check_finite("ref_vectors", ref)
    n = len(det_xy)
    allowed = np.ones(n, dtype=bool) if fit_mask is None else np.asarray(fit_mask, dtype=bool)
    Rs, ln, inl, res, _, _ = _fit_frames([(det_xy, ref)], [np.asarray(R0, dtype=float)], lens, [allowed],
                                         fit_focal=fit_focal, fit_distortion=fit_distortion,
                                         fit_principal_point=False, clip=clip, clip_floor_px=clip_floor_px,
                                         max_iter=max_iter)
    return Rs[0], ln, inl[0], res[0]


@dataclasses.dataclass
class CameraCalibration:
    """One camera fitted to several frames (:func:`calibrate_camera`).

    Attributes
    ----------
    lens : Camera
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

    lens: Camera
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
        """True horizontal field of view of the fitted camera (outer pixel edges, distortion included), degrees.

        See :meth:`startrack.camera.Camera.fov_deg` with ``distortion=True``.
        """
        return self.lens.fov_deg(distortion=True)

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


def calibrate_camera(frames, shape=None, *, lens: Camera | None = None, fov_deg=None, fit_principal_point: bool = True,
                     fit_distortion: bool = True, clip: float = 4.0, clip_floor_px: float = 0.5,
                     max_iter: int = 10, min_stars: int = 5, stars: ReferenceStars | None = None) -> CameraCalibration:
    """One camera (focal length, k1, principal point) and one attitude per frame, fitted to several frames.

    A bundle adjustment over the matched star pairs of frames taken with one
    camera: the same model and residuals as :func:`fit_camera` (pinhole +
    OpenCV k1, a :class:`startrack.camera.Camera`), with the focal length, k1 and optionally the
    principal point shared by all frames. With 12-20 stars per frame k1 and
    f are poorly determined frame by frame (and the principal point not at
    all); pooled, they are pinned down. The result's ``lens`` can be reused
    with :func:`startrack.pipeline.solve_frame` / :func:`identify` / :func:`track` (``lens=cal.lens``).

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
    lens : Camera, optional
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
    Parameters: a small rotation per frame (3 m), f, k1, cx, cy;
    Levenberg-Marquardt with the analytic Jacobian on the pixel residuals,
    clipping as in :func:`fit_camera` but with one sigma for all frames (a
    frame must keep 3 stars). Uncertainties from the same Jacobian at the
    solution; they assume white, equal per-axis errors.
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
        lens0 = check_attitude_camera(lens, (h, w))
    elif any(it[3] is not None for it in items):
        lenses = [it[3] for it in items if it[3] is not None]
        lens0 = Camera(shape=(h, w), focal_length_px=float(np.median([ln.focal_length_px for ln in lenses])),
                       dist_coeffs=[float(np.median([ln.k1 for ln in lenses])), 0.0, 0.0, 0.0])
    elif fov_deg is not None:
        check_positive("fov_deg", fov_deg)
        lens0 = Camera.from_fov(fov_deg, (h, w))
    else:
        raise ParameterError("give a starting `lens` or `fov_deg`: the frames are matched pairs without a camera")
    R0s = []
    for xy, ref, R0, _ in items:
        if R0 is None:
            R0, _, _ = solve_attitude(lens0.pixels_to_vectors(xy), ref)
        R0s.append(R0)
    data = [(xy, ref) for xy, ref, _, _ in items]
    allowed = [np.ones(len(xy), dtype=bool) for xy, _ in data]
    Rs, ln, inl, res, model, cam = _fit_frames(
        data, R0s, lens0, allowed, fit_focal=True, fit_distortion=fit_distortion,
        fit_principal_point=fit_principal_point, clip=clip, clip_floor_px=clip_floor_px, max_iter=max_iter)
    m = len(data)
    free = model.free
    # covariance from the analytic Jacobian on the inliers at the solution
    idx = np.flatnonzero(free)
    r, J = model.residuals(Rs, cam, inl)
    dof = len(r) - len(idx)
    s2 = float(r @ r) / dof if dof > 0 else float("nan")
    cov_free = np.linalg.pinv(J.T @ J) * s2
    cov = np.full((len(free), len(free)), np.nan)
    cov[np.ix_(idx, idx)] = cov_free
    lcov = cov[3 * m:, 3 * m:].copy()
    lcov[0, :] *= lens0.focal_length_px  # df -> f in px
    lcov[:, 0] *= lens0.focal_length_px
    sd = np.sqrt(np.diag(lcov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = lcov / np.outer(sd, sd)
    sd = np.where(np.isfinite(sd), sd, 0.0)
    # FOV uncertainty from its gradient with respect to (f, k1) (the principal point barely moves it)
    fov = ln.fov_deg(distortion=True)
    g = np.array([(ln.replace(focal_length_px=ln.focal_length_px + 1e-3).fov_deg(distortion=True) - fov) / 1e-3,
                  (ln.replace(k1=ln.k1 + 1e-5).fov_deg(distortion=True) - fov) / 1e-5])
    c2 = np.nan_to_num(lcov[:2, :2])
    sigma = {"focal_length_px": float(sd[0]), "k1": float(sd[1]), "cx": float(sd[2]), "cy": float(sd[3]),
             "fov_deg": float(np.sqrt(max(g @ c2 @ g, 0.0)))}
    att_sd = np.sqrt(np.diag(cov)[:3 * m]).reshape(m, 3) / RAD_PER_ARCSEC
    rms_px, rms_as, angs = [], [], []
    for (xy, ref), R, r_j, k in zip(data, Rs, res, inl):
        rms_px.append(np.sqrt(np.mean(r_j[k] ** 2, axis=0)))
        ang = angular_separation(ln.pixels_to_vectors(xy[k]), ref[k] @ R.T) / RAD_PER_ARCSEC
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
