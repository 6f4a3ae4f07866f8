"""Trajectory: the body-rate convention against finite differences of the image, SLERP, sidecars, bad input."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import startrack
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError
from startrack.motion import Exposure, Trajectory, image_streaks
from startrack.sky import attitude_matrix, radec_to_vectors

CAM = Camera.from_fov(10.0, (512, 512))


def _boresight_star(att):
    """(ra, dec) radians of the boresight of attitude (ra, dec, roll) deg."""
    return np.radians(att[0]), np.radians(att[1])


def test_attitude_matches_sky_convention_at_t0():
    tr = Trajectory.constant_rate((10.0, 20.0, 30.0), (0.3, -0.2, 0.1), t0_s=5.0)
    np.testing.assert_allclose(tr.at(5.0).as_matrix(), attitude_matrix(10.0, 20.0, 30.0), atol=1e-15)
    tr2 = Trajectory.constant_rate(Rotation.from_matrix(attitude_matrix(10.0, 20.0, 30.0)), (0, 0, 0))
    np.testing.assert_allclose(tr2.at(123.0).as_matrix(), attitude_matrix(10.0, 20.0, 30.0), atol=1e-15)
    assert startrack.Trajectory is Trajectory


@pytest.mark.parametrize("axis,sign_xy", [(0, (0, +1)), (1, (-1, 0))])
def test_rate_about_x_and_y_moves_stars_at_f_omega(axis, sign_xy):
    """w about camera x moves a boresight star along +y, about y along -x, at f w px/s."""
    w_deg = 0.5
    rate = np.zeros(3)
    rate[axis] = w_deg
    att = (40.0, -30.0, 77.0)
    tr = Trajectory.constant_rate(att, rate)
    ra, dec = _boresight_star(att)
    v = radec_to_vectors(ra, dec)
    dt = 1e-4
    xy = np.array([CAM.vectors_to_pixels(tr.at(t).apply(v)) for t in (-dt, dt)])[:, 0]
    vel = (xy[1] - xy[0]) / (2 * dt)
    expected = CAM.focal_length_px * np.radians(w_deg) * np.array(sign_xy, float)
    np.testing.assert_allclose(vel, expected, rtol=1e-6, atol=1e-6)


def test_rate_about_boresight_rolls_the_image_counter_clockwise():
    att = (200.0, 45.0, 10.0)
    tr = Trajectory.constant_rate(att, (0.0, 0.0, 2.0))
    rdr = tr.radecroll([0.0, 1.0, 2.5])
    np.testing.assert_allclose(rdr, [[200, 45, 10], [200, 45, 12], [200, 45, 15]], atol=1e-9)
    # a star right of the centre moves up (towards y = 0): counter-clockwise as displayed, y down
    xy0 = np.array([[CAM.principal_point[0] + 100.0, CAM.principal_point[1]]])
    ra, dec = CAM.pixels_to_radec(xy0, tr.at(0.0).as_matrix())
    s = image_streaks(CAM, tr, Exposure(0.2, start_s=-0.1), ra, dec)
    assert abs(s["dx"][0]) < 0.1 and s["dy"][0] < 0
    np.testing.assert_allclose(s["dy"][0], -100.0 * np.radians(2.0) * 0.2, rtol=1e-3)


def test_rate_and_quaternion_series_agree():
    tr = Trajectory.constant_rate((10.0, -60.0, 5.0), (0.7, -1.1, 2.3), t0_s=1.0)
    t = np.linspace(0.0, 2.0, 9)
    q = np.roll(tr.at(t).as_quat(), 1, axis=1)  # scalar first
    q[::2] *= -1  # q and -q are the same attitude
    sq = Trajectory.from_quaternions(t, q)
    tt = np.linspace(0.0, 2.0, 37)
    np.testing.assert_allclose(sq.matrices(tt), tr.matrices(tt), atol=1e-12)
    np.testing.assert_allclose(sq.rate_deg_s(tt), np.tile([0.7, -1.1, 2.3], (37, 1)), atol=1e-9)
    assert sq.at(0.5).single and len(sq.at(tt)) == 37
    assert sq.rate_deg_s(2.0).shape == (1, 3) and sq.radecroll(tt).shape == (37, 3)


def test_slerp_body_rate_between_samples():
    """Two samples 90 deg apart about camera x in 3 s: rate (30, 0, 0) deg/s."""
    r0 = Rotation.from_matrix(attitude_matrix(0.0, 0.0, 0.0))
    r1 = Rotation.from_rotvec([-np.pi / 2, 0, 0]) * r0
    q = np.roll(np.vstack([r0.as_quat(), r1.as_quat()]), 1, axis=1)
    sq = Trajectory.from_quaternions([0.0, 3.0], q)
    np.testing.assert_allclose(sq.rate_deg_s([0.0, 1.5, 3.0]), [[30, 0, 0]] * 3, atol=1e-12)
    mid = Rotation.from_rotvec([-np.pi / 4, 0, 0]) * r0
    np.testing.assert_allclose(sq.at(1.5).as_matrix(), mid.as_matrix(), atol=1e-14)


@pytest.mark.parametrize("make", [
    lambda: Trajectory.constant_rate((1.0, 2.0, 3.0), (0.1, 0.2, -0.3), t0_s=0.25),
    lambda: Trajectory.from_quaternions([0.0, 1.0, 2.5],
                                        [[1, 0, 0, 0], [0.8, 0.6, 0, 0], [0.6, 0, 0.8, 0]]),
])
def test_describe_round_trips_bit_for_bit(make):
    tr = make()
    back = Trajectory.from_dict(json.loads(json.dumps(tr.describe())))
    t = np.linspace(*(0.0, 2.5), 11)
    assert np.array_equal(back.matrices(t), tr.matrices(t))
    assert back == tr and hash(back) == hash(tr)
    with pytest.raises(AttributeError):
        tr._kind = "x"
    assert "Trajectory" in repr(tr)


def test_bad_input():
    q = [[1, 0, 0, 0], [1, 0, 0, 0]]
    with pytest.raises(ParameterError, match="at least 2"):
        Trajectory.from_quaternions([0.0], [[1, 0, 0, 0]])
    with pytest.raises(ParameterError, match="strictly increasing"):
        Trajectory.from_quaternions([1.0, 1.0], q)
    with pytest.raises(ParameterError, match="strictly increasing"):
        Trajectory.from_quaternions([1.0, 0.5], q)
    with pytest.raises(ParameterError, match="unit quaternions"):
        Trajectory.from_quaternions([0.0, 1.0], [[1, 0, 0, 0], [1.01, 0, 0, 0]])
    with pytest.raises(ParameterError, match="finite"):
        Trajectory.from_quaternions([0.0, 1.0], [[1, 0, 0, 0], [np.nan, 0, 0, 0]])
    with pytest.raises(ParameterError, match="finite"):
        Trajectory.from_quaternions([0.0, np.nan], q)
    with pytest.raises(ShapeError):
        Trajectory.from_quaternions([0.0, 1.0], [[1, 0, 0], [1, 0, 0]])
    with pytest.raises(ParameterError, match="finite"):
        Trajectory.constant_rate((0, 0, 0), (np.inf, 0, 0))
    with pytest.raises(ShapeError):
        Trajectory.constant_rate((0, 0, 0), (1, 0))
    with pytest.raises(ParameterError, match="outside"):
        Trajectory.from_quaternions([0.0, 1.0], q).at(1.5)
    with pytest.raises(ParameterError, match="finite"):
        Trajectory.constant_rate((0, 0, 0), (0, 0, 0)).at(np.nan)
    with pytest.raises(TypeError):
        Trajectory()
    with pytest.raises(ParameterError):
        Trajectory.from_dict({"type": "spline"})


def test_pickle_and_copy():
    import copy
    import pickle

    from startrack.motion import Exposure

    for tr in (Trajectory.constant_rate((1.0, 2.0, 3.0), (0.1, 0.2, 0.3)),
               Trajectory.from_quaternions([0.0, 1.0], [[1, 0, 0, 0], [0.8, 0.6, 0, 0]])):
        back = pickle.loads(pickle.dumps(tr))
        assert back == tr and np.array_equal(back.matrices([0.0, 0.5]), tr.matrices([0.0, 0.5]))
        assert copy.deepcopy(tr) == tr
    e = Exposure(0.1, 0.5, 0.02, 0.2)
    assert pickle.loads(pickle.dumps(e)) == e and copy.copy(e) == e
