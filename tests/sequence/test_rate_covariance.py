"""Weighted attitude covariance and the constant-rate fit against Monte Carlo and exact answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from startrack.attitude.estimation import attitude_covariance, weighted_attitude
from startrack.errors import SolveError
from startrack.sequence import fit_rate, propagate


def _field(rng, n=15, half_deg=5.0):
    th = np.radians(rng.uniform(0, half_deg, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])


def _perturb(rng, b, sig):
    e = rng.normal(size=b.shape) * sig[:, None]
    e -= np.sum(e * b, axis=1)[:, None] * b
    out = b + e
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def test_weighted_attitude_covariance_matches_monte_carlo():
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=2).as_matrix()
    bt = _field(rng)
    ref = bt @ R  # R @ ref = bt
    sig = 1e-5 * rng.uniform(0.5, 2.0, len(bt))
    errs, nees = [], []
    for _ in range(1500):
        f = weighted_attitude(_perturb(rng, bt, sig), ref, sig)
        e = Rotation.from_matrix(f.rotation @ R.T).as_rotvec()
        errs.append(e)
        nees.append(e @ np.linalg.solve(f.covariance, e))
    mc = np.sqrt(np.mean(np.square(errs), axis=0))
    np.testing.assert_allclose(mc, np.sqrt(np.diag(f.covariance)), rtol=0.06)
    assert abs(np.mean(nees) - 3.0) < 0.2  # chi-square(3) mean, 1500 draws: 3 +- 0.06
    assert np.sqrt(f.covariance[2, 2]) > 5 * np.sqrt(f.covariance[0, 0])  # roll is weak in a narrow field


def test_weighted_attitude_clips_an_outlier():
    rng = np.random.default_rng(3)
    R = Rotation.random(random_state=4).as_matrix()
    bt = _field(rng)
    sig = np.full(len(bt), 1e-5)
    b = _perturb(rng, bt, sig)
    b[0] = Rotation.from_rotvec([1e-3, 0, 0]).apply(b[0])  # 100 sigma off
    f = weighted_attitude(b, bt @ R, sig)
    assert not f.inliers[0] and f.inliers[1:].all()
    e = Rotation.from_matrix(f.rotation @ R.T).as_rotvec()
    assert e @ np.linalg.solve(f.covariance, e) < 16.3  # chi-square(3) 99.9 %: the outlier does not pull


def test_covariance_refuses_degenerate_input():
    with pytest.raises(SolveError):
        attitude_covariance([[0, 0, 1.0]], [1e-5])
    with pytest.raises(SolveError):
        attitude_covariance([[0, 0, 1.0], [0, 0, 1.0]], [1e-5, 1e-5])


def test_propagate_follows_the_motion_convention():
    from startrack.motion import Trajectory

    traj = Trajectory.constant_rate((10.0, 20.0, 30.0), [0.3, -1.0, 2.0])
    R0 = traj.at(0.0).as_matrix()
    np.testing.assert_allclose(propagate(R0, np.radians([0.3, -1.0, 2.0]), 0.7), traj.at(0.7).as_matrix(),
                               atol=1e-12)


def test_fit_rate_exact_and_its_covariance():
    w = np.radians([0.2, -1.0, 0.5])
    R0 = Rotation.random(random_state=5).as_matrix()
    t = np.arange(10) * 0.1
    Rs = np.array([propagate(R0, w, tk) for tk in t])
    P = np.tile(np.diag([1e-11, 1e-11, 1e-9]), (10, 1, 1))
    est, C = fit_rate(t, Rs, P)
    np.testing.assert_allclose(est, w, atol=1e-12)
    # equal errors sigma per axis, m frames of spacing dt: sigma_w = sigma sqrt(12 / (m (m^2 - 1))) / dt
    expect = np.sqrt(np.diag(P[0]) * 12 / (10 * 99)) / 0.1
    np.testing.assert_allclose(np.sqrt(np.diag(C)), expect, rtol=1e-9)
    rng = np.random.default_rng(6)
    ests = []
    for _ in range(800):
        noisy = np.array([Rotation.from_rotvec(rng.normal(size=3) * np.sqrt(np.diag(P[0]))).as_matrix() @ R
                          for R in Rs])
        ests.append(fit_rate(t, noisy, P)[0])
    np.testing.assert_allclose(np.std(ests, axis=0), expect, rtol=0.08)


def test_fit_rate_refuses_bad_input():
    R = np.tile(np.eye(3), (2, 1, 1))
    P = np.tile(np.eye(3) * 1e-10, (2, 1, 1))
    with pytest.raises(ValueError, match="increasing"):
        fit_rate([0.1, 0.1], R, P)
    with pytest.raises(ValueError, match="at least 2"):
        fit_rate([0.1], R[:1], P[:1])


def test_weighted_attitude_with_streak_covariances():
    """Anisotropic (streak) covariances: the Gauss-Newton solution's covariance matches Monte Carlo."""
    rng = np.random.default_rng(7)
    R = Rotation.random(random_state=8).as_matrix()
    bt = _field(rng, n=12)
    ref = bt @ R
    along, across = 8e-5, 1e-5  # a streak along the image x axis
    cov = np.tile(np.diag([along ** 2, across ** 2]), (len(bt), 1, 1))
    errs, nees = [], []
    for _ in range(800):
        e = rng.normal(size=(len(bt), 2)) * [along, across]
        b = bt + e[:, :1] * np.array([1.0, 0, 0]) + e[:, 1:] * np.array([0, 1.0, 0])
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        f = weighted_attitude(b, ref, cov)
        d = Rotation.from_matrix(f.rotation @ R.T).as_rotvec()
        errs.append(d)
        nees.append(d @ np.linalg.solve(f.covariance, d))
    np.testing.assert_allclose(np.sqrt(np.mean(np.square(errs), axis=0)), np.sqrt(np.diag(f.covariance)), rtol=0.1)
    assert abs(np.mean(nees) - 3.0) < 0.3
    # the isotropic fit with the mean sigma is worse across the streak's axis (y rotation moves stars along x)
    f_iso = weighted_attitude(b, ref, np.full(len(bt), np.sqrt((along ** 2 + across ** 2) / 2)))
    assert f_iso.covariance[0, 0] > 1.5 * f.covariance[0, 0]
