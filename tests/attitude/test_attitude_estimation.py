"""Wahba's problem and attitude with outlier clipping (startrack.attitude.estimation)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from startrack.attitude import solve_attitude, wahba
from startrack.errors import ParameterError, ShapeError, SolveError
from startrack.sky.rotations import attitude_matrix


def test_wahba_recovers_rotation_exactly():
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=rng).as_matrix()
    ref = rng.normal(size=(10, 3))
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    body = ref @ R.T
    got = wahba(body, ref)
    assert np.allclose(got, R, atol=1e-12)
    assert np.linalg.det(got) == pytest.approx(1.0)


def test_wahba_weights_against_brute_force_minimum():
    # with noise, the SVD optimum has a lower weighted loss than any nearby rotation
    rng = np.random.default_rng(2)
    R = Rotation.random(random_state=rng).as_matrix()
    ref = rng.normal(size=(6, 3))
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    body = ref @ R.T + rng.normal(0, 1e-3, (6, 3))
    w = rng.uniform(0.1, 3.0, 6)

    def loss(M):
        return float(np.sum(w * np.sum((body - ref @ M.T) ** 2, axis=1)))

    best = wahba(body, ref, w)
    L = loss(best)
    for _ in range(200):
        d = Rotation.from_rotvec(rng.normal(0, 2e-3, 3)).as_matrix()
        assert loss(d @ best) >= L - 1e-15
    # weights matter: a different weighting gives a different optimum
    assert not np.allclose(wahba(body, ref), best, atol=1e-9)


def test_wahba_two_vectors_and_bad_input():
    R = attitude_matrix(30.0, -20.0, 100.0)
    ref = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    assert np.allclose(wahba(ref @ R.T, ref), R, atol=1e-12)
    with pytest.raises(SolveError, match="at least 2"):
        wahba(ref[:1] @ R.T, ref[:1])
    with pytest.raises(SolveError, match="parallel"):
        wahba(np.array([[1.0, 0, 0], [1.0, 0, 0]]), np.array([[0, 1.0, 0], [0, 1.0, 0]]))
    with pytest.raises(ShapeError, match="`body`"):
        wahba(np.zeros((3, 2)), ref)
    with pytest.raises(ShapeError, match="`weights`"):
        wahba(ref, ref, weights=[1.0])
    with pytest.raises(ParameterError, match="`weights`"):
        wahba(ref, ref, weights=[1.0, -1.0])


def test_solve_attitude_rejects_outliers():
    rng = np.random.default_rng(4)
    R = Rotation.random(random_state=rng).as_matrix()
    ref = rng.normal(size=(20, 3))
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    body = ref @ R.T + rng.normal(0, 1e-5, (20, 3))
    body[[3, 11]] += 0.01  # two gross mismatches
    body /= np.linalg.norm(body, axis=1, keepdims=True)
    got, inl, res = solve_attitude(body, ref)
    assert not inl[3] and not inl[11] and inl.sum() == 18
    err = np.degrees(np.arccos((np.trace(got @ R.T) - 1) / 2)) * 3600
    assert err < 5.0  # arcsec; 1e-5 rad noise on 18 stars
