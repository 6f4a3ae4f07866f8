"""Quaternions and attitude matrices: the scalar-first convention, normalisation, signs and bad input."""

import numpy as np
import pytest

from startrack.errors import ParameterError, ShapeError
from startrack.sky import as_attitude_matrix, attitude_matrix, matrix_to_quaternion, quaternion_to_matrix


def _reference_matrix(q):
    """The rotation matrix of a unit quaternion (w, x, y, z), written out (v_cam = R @ v_icrs)."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_quaternion_to_matrix_is_the_scalar_first_hamilton_matrix():
    rng = np.random.default_rng(3)
    for q in rng.normal(size=(200, 4)) * rng.uniform(0.1, 10.0, (200, 1)):  # not unit: normalised inside
        R = quaternion_to_matrix(q)
        assert np.abs(R - _reference_matrix(q)).max() < 4e-15
        assert np.abs(quaternion_to_matrix(np.roll(q, -1), scalar_first=False) - R).max() == 0.0
        assert np.abs(quaternion_to_matrix(-q) - R).max() < 4e-15
        assert np.abs(R @ R.T - np.eye(3)).max() < 1e-14 and np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)


def test_known_rotation_about_z():
    # 90 deg about +z: (w, x, y, z) = (cos 45, 0, 0, sin 45) maps x to y
    q = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    R = quaternion_to_matrix(q)
    assert np.allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    assert np.allclose(matrix_to_quaternion(R), q, atol=1e-15)
    assert np.allclose(matrix_to_quaternion(R, scalar_first=False), np.roll(q, -1), atol=1e-15)


def test_matrix_to_quaternion_has_nonnegative_scalar_and_round_trips():
    rng = np.random.default_rng(4)
    for ra, dec, roll in zip(rng.uniform(0, 360, 50), rng.uniform(-90, 90, 50), rng.uniform(-180, 540, 50)):
        R = attitude_matrix(ra, dec, roll)
        q = matrix_to_quaternion(R)
        assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        assert np.abs(quaternion_to_matrix(q) - R).max() < 1e-14


def test_as_attitude_matrix_accepts_every_form():
    R = attitude_matrix(10.0, -20.0, 30.0)
    q = matrix_to_quaternion(R)
    for form in (R, q, (10.0, -20.0, 30.0), {"quaternion": q.tolist()},
                 {"ra_deg": 10.0, "dec_deg": -20.0, "roll_deg": 30.0}):
        assert np.abs(as_attitude_matrix(form) - R).max() < 1e-14


@pytest.mark.parametrize(
    "q, exc",
    [([0.0, 0.0, 0.0, 0.0], ParameterError), ([1.0, 0.0, np.nan, 0.0], ParameterError),
     ([1.0, 0.0, 0.0], ShapeError), (np.eye(2), ShapeError)],
)
def test_quaternion_bad_input(q, exc):
    with pytest.raises(exc):
        quaternion_to_matrix(q)


def test_attitude_bad_input():
    with pytest.raises(ParameterError):
        as_attitude_matrix({"ra_deg": 1.0})
    with pytest.raises(ShapeError):
        as_attitude_matrix(np.zeros(5))
    with pytest.raises(ParameterError):
        as_attitude_matrix(np.diag([1.0, 1.0, -1.0]))  # a reflection, not a rotation
