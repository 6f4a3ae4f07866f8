"""Angular rate from consecutive attitudes: a weighted constant-rate fit over a short window.

Conventions: an attitude is the matrix R with ``v_cam = R @ v_icrs``
(:func:`startrack.sky.attitude_matrix`); the rate omega is the body's angular
velocity in the body (camera) frame, so that ``dR/dt = -[omega]x R`` and at a
constant rate ``R(t) = exp(-[omega (t - t0)]x) R(t0)``.
"""

from __future__ import annotations

__all__ = ["fit_rate", "propagate"]

import numpy as np
from scipy.spatial.transform import Rotation

from startrack.errors import ParameterError, ShapeError


def propagate(R, rate_rad_s, dt_s: float) -> np.ndarray:
    """The attitude `dt_s` seconds later at a constant body rate: ``exp(-[omega dt]x) @ R``.

    Parameters
    ----------
    R : ndarray (3, 3)
        Attitude matrix, ``v_cam = R @ v_icrs``.
    rate_rad_s : array_like (3,)
        Body-frame angular rate, rad/s.
    dt_s : float
        Time step, s (may be negative).

    Returns
    -------
    ndarray (3, 3)
    """
    w = np.asarray(rate_rad_s, dtype=float)
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ParameterError(f"`rate_rad_s` must be 3 finite numbers, got {rate_rad_s!r}")
    return Rotation.from_rotvec(-w * float(dt_s)).as_matrix() @ np.asarray(R, dtype=float)


def fit_rate(times_s, rotations, covariances):
    """Body rate and its covariance from attitudes at several times, by a weighted constant-rate fit.

    Parameters
    ----------
    times_s : array_like (m,)
        Times, s, increasing; m >= 2.
    rotations : array_like (m, 3, 3)
        Attitude matrices at those times.
    covariances : array_like (m, 3, 3)
        Each attitude's error covariance in the body frame, rad^2
        (:func:`startrack.attitude.estimation.attitude_covariance`).

    Returns
    -------
    rate_rad_s : ndarray (3,)
        Body-frame angular rate at the last time, rad/s.
    covariance : ndarray (3, 3)
        Its covariance, (rad/s)^2.

    Notes
    -----
    The small rotations ``theta_k = log(R_k R_m^T)`` of each attitude from the
    last one (m) follow ``theta_k = a - omega (t_k - t_m)`` at a constant
    rate; a and omega are fitted by generalised least squares with weights
    ``P_k^-1``, and the covariance of omega is the matching block of the
    inverse normal matrix. Each attitude's error enters every theta_k through
    the common reference R_m; fitting the offset a absorbs it exactly, so the
    errors of the theta_k stay independent. Of all linear unbiased estimators
    of a constant rate from these attitudes this one has the smallest
    variance: for m equally spaced frames of spacing dt and equal errors
    sigma per axis, ``sigma_omega = sigma sqrt(12 / (m (m^2 - 1))) / dt``.
    """
    t = np.asarray(times_s, dtype=float)
    Rs = np.asarray(rotations, dtype=float)
    Ps = np.asarray(covariances, dtype=float)
    m = len(t)
    if t.ndim != 1 or Rs.shape != (m, 3, 3) or Ps.shape != (m, 3, 3):
        raise ShapeError(f"`times_s` (m,), `rotations` and `covariances` (m, 3, 3) must agree, got {t.shape}, "
                         f"{Rs.shape} and {Ps.shape}")
    if m < 2:
        raise ParameterError(f"a rate needs at least 2 attitudes, got {m}")
    if not np.all(np.diff(t) > 0):
        raise ParameterError("`times_s` must be strictly increasing")
    theta = Rotation.from_matrix(Rs @ Rs[-1].T).as_rotvec()
    tau = t - t[-1]
    W = np.linalg.inv(Ps)
    N = np.zeros((6, 6))
    rhs = np.zeros(6)
    # unknowns (a, b) with theta_k = a + b tau_k, b = -omega
    N[:3, :3] = W.sum(axis=0)
    N[:3, 3:] = np.einsum("k,kij->ij", tau, W)
    N[3:, :3] = N[:3, 3:]
    N[3:, 3:] = np.einsum("k,kij->ij", tau ** 2, W)
    Wt = np.einsum("kij,kj->ki", W, theta)
    rhs[:3] = Wt.sum(axis=0)
    rhs[3:] = (tau[:, None] * Wt).sum(axis=0)
    C = np.linalg.inv(N)
    sol = C @ rhs
    return -sol[3:], C[3:, 3:]
