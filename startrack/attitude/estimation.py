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

__all__ = ["RAYLEIGH_MEDIAN", "wahba", "wahba_batch", "solve_attitude"]

import numpy as np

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
