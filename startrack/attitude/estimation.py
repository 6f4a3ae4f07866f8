"""Attitude from matched unit vectors: Wahba's problem by the SVD, and iterative outlier clipping.

Examples
--------
>>> import numpy as np
>>> from startrack.sky.rotations import attitude_matrix
>>> R = attitude_matrix(10.0, 20.0, 30.0)
>>> ref = np.eye(3)
>>> bool(np.allclose(wahba(ref @ R.T, ref), R))
True

References
----------
Wahba, G., "A Least Squares Estimate of Satellite Attitude", SIAM Review 7 (3), 409, 1965.
Markley, F. L., "Attitude Determination using Vector Observations and the
Singular Value Decomposition", J. Astronaut. Sci. 36 (3), 245-258, 1988.
"""

from __future__ import annotations

__all__ = ["RAYLEIGH_MEDIAN", "wahba", "wahba_batch", "solve_attitude", "attitude_covariance", "weighted_attitude",
           "WeightedAttitude", "tangent_information"]

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from startrack._validate import check_finite, check_nonnegative, check_points
from startrack.errors import ShapeError, SolveError
from startrack.sky import angular_separation

#: Median of the norm of a 2-D isotropic Gaussian with unit per-axis sigma (sqrt(2 ln 2) = 1.1774): a residual
#: norm's median divided by it is a robust per-axis sigma (used by every clipping step of the attitude fits).
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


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
        matrix of :func:`startrack.sky.rotations.attitude_matrix`.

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


def wahba_batch(body, ref):
    """Unweighted Wahba SVD solutions of a stack of problems: body, ref (m, n, 3) -> R (m, 3, 3).

    No checks (the caller's vectors are unit vectors of non-degenerate triangles); see :func:`wahba`.
    """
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
        sig = np.median(res[inl]) / RAYLEIGH_MEDIAN
        new = res <= max(clip * sig, clip_floor)
        if np.count_nonzero(new & (w > 0)) < 3 or np.array_equal(new, inl):
            break
        inl = new
        R = wahba(b, r, w * inl)
    res = angular_separation(b, r @ R.T)
    return R, inl, res


def attitude_covariance(body, sigma_rad) -> np.ndarray:
    """Covariance of the attitude error of a weighted Wahba / QUEST solution (Shuster's measurement model).

    Parameters
    ----------
    body : array_like of shape (n, 3)
        Measured unit vectors in the body (camera) frame.
    sigma_rad : array_like of shape (n,)
        Per-axis angular uncertainty of each measured direction, radians
        (the centroid uncertainty in pixels over the focal length in pixels);
        the weights of the fit are ``1 / sigma_rad**2``.

    Returns
    -------
    ndarray of shape (3, 3)
        ``P = [sum_i (I - b_i b_i^T) / sigma_i^2]^-1``, rad^2: the covariance
        of the small rotation vector ``e`` with ``R_est = exp([e]x) R_true``,
        in the body frame (x, y across the boresight, z about it).

    Raises
    ------
    SolveError
        Fewer than two vectors with finite sigma, or all of them parallel.

    Notes
    -----
    Each measured direction b_i is the true one turned by a small random
    angle, isotropic with variance sigma_i^2 per axis in the plane normal to
    b_i (the QUEST measurement model, Shuster and Oh 1981). The Fisher
    information of the attitude is then ``sum_i (I - b_i b_i^T) / sigma_i^2``
    and the weighted least-squares solution reaches its inverse to first
    order. Stars spread over a field of half-width theta constrain the roll
    (z) about 1 / theta times more weakly than the two cross-boresight axes.
    """
    b = check_points("body", body, 3)
    s = np.asarray(sigma_rad, dtype=float)
    if s.shape != (len(b),):
        raise ShapeError(f"`sigma_rad` must have shape ({len(b)},), got {s.shape}")
    ok = np.isfinite(s) & (s > 0) & np.all(np.isfinite(b), axis=1)
    if np.count_nonzero(ok) < 2:
        raise SolveError(f"the attitude covariance needs at least 2 vectors with a finite sigma > 0, "
                         f"got {np.count_nonzero(ok)}")
    bb = b[ok] / np.linalg.norm(b[ok], axis=1, keepdims=True)
    w = 1.0 / s[ok] ** 2
    F = np.eye(3) * w.sum() - (bb * w[:, None]).T @ bb
    ev = np.linalg.eigvalsh(F)
    if ev[0] <= 1e-12 * ev[-1]:
        raise SolveError("the vectors are all parallel: the rotation about them is undetermined")
    return np.linalg.inv(F)


@dataclasses.dataclass(frozen=True)
class WeightedAttitude:
    """A weighted attitude fit and its uncertainty (:func:`weighted_attitude`).

    Attributes
    ----------
    rotation : ndarray (3, 3)
        Attitude matrix, ``body ~ R @ ref``.
    covariance : ndarray (3, 3)
        Attitude error covariance in the body frame, rad^2 (:func:`attitude_covariance`).
    inliers : ndarray of bool (n,)
        Vectors kept in the final fit.
    residual : ndarray (n,)
        Angle between each body vector and ``R @ ref``, radians.
    chi2 : float
        Sum over the inliers of (residual / sigma)^2; its expectation is the
        degrees of freedom ``dof`` when the sigmas are right.
    dof : int
        2 x inliers - 3.
    """

    rotation: np.ndarray
    covariance: np.ndarray
    inliers: np.ndarray
    residual: np.ndarray
    chi2: float
    dof: int


def tangent_information(body, cov_rad2) -> np.ndarray:
    """Information matrices (n, 3, 3) of measured directions with a 2 x 2 covariance each in the image plane.

    Parameters
    ----------
    body : ndarray (n, 3)
        Unit vectors in the camera frame.
    cov_rad2 : ndarray (n, 2, 2)
        Covariance of each direction's error along the camera x and y axes
        (the tangent-plane projection of a pixel covariance divided by the
        focal length squared), rad^2.

    Returns
    -------
    ndarray (n, 3, 3)
        ``A_i = T_i^T C_i^-1 T_i`` with T_i the 2 x 3 basis of the plane
        normal to b_i nearest to the camera x and y axes; for an isotropic
        C = sigma^2 I it is ``(I - b b^T) / sigma^2``.
    """
    b = np.asarray(body, dtype=float)
    ex = np.array([1.0, 0.0, 0.0])
    t1 = ex - b[:, :1] * b
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(b, t1)
    T = np.stack([t1, t2], axis=1)  # (n, 2, 3)
    W = np.linalg.inv(np.asarray(cov_rad2, dtype=float))
    return np.einsum("nai,nab,nbj->nij", T, W, T)


def _cross_matrices(v):
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], axis=1)


def weighted_attitude(body, ref, sigma_rad, *, clip: float = 5.0, max_iter: int = 5) -> WeightedAttitude:
    """Weighted Wahba solution with weights ``1 / sigma^2``, chi-square clipping and the attitude covariance.

    Parameters
    ----------
    body, ref : array_like of shape (n, 3)
        Measured (camera) and reference (ICRS) unit vectors of matched stars.
    sigma_rad : array_like of shape (n,) or (n, 2, 2)
        Per-axis angular uncertainty of each measurement, radians (NaN, inf
        or <= 0 leaves the star out); or each measurement's 2 x 2 covariance
        along the camera x and y axes, rad^2 (a streaked star is less certain
        along its streak), for which the SVD solution is refined by
        Gauss-Newton steps on the full weights (:func:`tangent_information`).
    clip : float, optional
        Reject a star whose residual exceeds ``clip`` x its own sigma x
        sqrt(2 / (1 - 3 / (2 n))) (its expected 2-D residual norm allowing for
        the 3 fitted parameters; the Mahalanobis norm with covariances);
        default 5. ``inf`` keeps all.
    max_iter : int, optional
        Largest number of reject-and-refit rounds.

    Returns
    -------
    WeightedAttitude

    Raises
    ------
    ShapeError
        Mismatched shapes.
    SolveError
        Fewer than two usable vectors, or all of them parallel.

    Notes
    -----
    The weighted SVD solution (:func:`wahba`) minimises the same loss as
    QUEST (Shuster and Oh 1981) with ``a_i = 1 / sigma_i^2``; the covariance is
    that of :func:`attitude_covariance` over the inliers. With covariances,
    the loss is sum_i r_i^T A_i r_i (r_i = b_i - R ref_i); near the optimum
    r_i = -[R ref_i]x e for a small rotation e, so each Gauss-Newton step
    solves (sum_i J_i^T A_i J_i) e = sum_i J_i^T A_i r_i with J_i = -[R ref_i]x,
    and the covariance is the inverse of that normal matrix.
    """
    b = check_points("body", body, 3)
    r = check_points("ref", ref, 3)
    if b.shape != r.shape:
        raise ShapeError(f"`body` and `ref` must have the same shape, got {b.shape} and {r.shape}")
    s = np.asarray(sigma_rad, dtype=float)
    full = s.ndim == 3
    if s.shape != ((len(b), 2, 2) if full else (len(b),)):
        raise ShapeError(f"`sigma_rad` must have shape ({len(b)},) or ({len(b)}, 2, 2), got {s.shape}")
    if full:
        det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
        sig_iso = np.sqrt(np.abs(s[:, 0, 0] + s[:, 1, 1]) / 2.0)
        ok_s = np.all(np.isfinite(s), axis=(1, 2)) & (det > 0) & (s[:, 0, 0] > 0)
    else:
        sig_iso = s
        ok_s = np.isfinite(s) & (s > 0)
    usable = ok_s & np.all(np.isfinite(b), axis=1) & np.all(np.isfinite(r), axis=1)
    if np.count_nonzero(usable) < 2:
        raise SolveError(f"the weighted attitude needs at least 2 usable vectors, got {np.count_nonzero(usable)}")
    s_u = np.where(usable, sig_iso, 1.0)
    w = np.where(usable, 1.0 / s_u ** 2, 0.0)
    b0, r0 = np.where(usable[:, None], b, 0.0), np.where(usable[:, None], r, 0.0)
    b0[~usable, 2] = 1.0
    r0[~usable, 2] = 1.0
    A = None
    if full:
        cov = np.where(usable[:, None, None], s, np.eye(2))
        A = tangent_information(b0, cov)

    def solve(mask):
        R = wahba(b0, r0, w * mask)
        if A is None:
            return R
        for _ in range(3):
            c = r0 @ R.T
            X = _cross_matrices(c)
            Am = A * mask[:, None, None]
            H = -np.einsum("nij,njk,nkl->il", X, Am, X)
            g = np.einsum("nij,njk,nk->i", X, Am, b0 - c)
            e = np.linalg.solve(H, g)
            R = Rotation.from_rotvec(e).as_matrix() @ R
            if np.linalg.norm(e) < 1e-12:
                break
        return R

    def norm_res(R):
        d = b0 - r0 @ R.T
        if A is None:
            return angular_separation(b0, r0 @ R.T) / s_u
        return np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", d, A, d), 0.0))

    inl = usable.copy()
    R = solve(inl.astype(float))
    for _ in range(max(int(max_iter), 0)):
        z = norm_res(R)
        n = max(np.count_nonzero(inl), 2)
        scale = np.sqrt(2.0 / max(1.0 - 3.0 / (2.0 * n), 0.25))
        new = usable & (z <= clip * scale)
        if np.count_nonzero(new) < 3 or np.array_equal(new, inl):
            break
        inl = new
        R = solve(inl.astype(float))
    res = np.where(usable, angular_separation(b0, r0 @ R.T), np.nan)
    z = norm_res(R)
    if A is None:
        P = attitude_covariance(b0[inl], s_u[inl])
    else:
        X = _cross_matrices(r0[inl] @ R.T)
        H = -np.einsum("nij,njk,nkl->il", X, A[inl], X)
        if np.linalg.eigvalsh(H)[0] <= 1e-12 * np.abs(H).max():
            raise SolveError("the vectors are all parallel: the rotation about them is undetermined")
        P = np.linalg.inv(H)
    chi2 = float(np.sum(z[inl] ** 2))
    return WeightedAttitude(R, P, inl, res, chi2, int(2 * np.count_nonzero(inl) - 3))
