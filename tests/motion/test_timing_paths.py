"""Exposure timing, frame times, star paths and streaks: rolling-shutter row times, streak vectors, bad input."""

import numpy as np
import pytest

from startrack.camera import Camera
from startrack.errors import ParameterError
from startrack.motion import Exposure, LinearPaths, SkyPaths, Trajectory, frame_exposures, frame_times, image_streaks

CAM = Camera.from_fov(8.0, (400, 600))


def test_exposure_row_times():
    e = Exposure(0.1, start_s=2.0, readout_s=0.04)
    assert e.rolling and e.mid_s == 2.05 and e.end_s == pytest.approx(2.1)
    assert e.line_time_s(400) == pytest.approx(1e-4)
    np.testing.assert_allclose(e.row_start_s([0, 10, 399], 400), [2.0, 2.001, 2.0399])
    np.testing.assert_allclose(e.row_mid_s(10.0, 400), 2.051)
    assert e.last_end_s(400) == pytest.approx(2.0399 + 0.1)
    assert not Exposure(0.1).rolling
    assert Exposure.from_dict(e.describe()) == e
    assert e.replace(start_s=3.0).start_s == 3.0


def test_frame_times_and_exposures():
    np.testing.assert_allclose(frame_times(4, 20.0, t0_s=1.0), [1.0, 1.05, 1.1, 1.15])
    assert frame_times(0, 5.0).shape == (0,)
    ex = frame_exposures(3, 10.0, 0.05, readout_s=0.02)
    assert [e.start_s for e in ex] == pytest.approx([0.0, 0.1, 0.2])
    assert all(e.frame_interval_s == pytest.approx(0.1) and e.readout_s == 0.02 for e in ex)


@pytest.mark.parametrize("kwargs,match", [
    ({"length_s": 0.0}, "length_s"),
    ({"length_s": -0.1}, "length_s"),
    ({"length_s": np.nan}, "length_s"),
    ({"length_s": 0.1, "readout_s": -1e-3}, "readout_s"),
    ({"length_s": 0.2, "frame_interval_s": 0.1}, "longer than the frame interval"),
    ({"length_s": 0.05, "readout_s": 0.2, "frame_interval_s": 0.1}, "readout_s.*longer than the frame interval"),
])
def test_exposure_bad_input(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        Exposure(**kwargs)


def test_frame_exposures_bad_input():
    with pytest.raises(ParameterError, match="longer than the frame interval"):
        frame_exposures(3, 10.0, 0.2)
    with pytest.raises(ParameterError, match="readout_s"):
        frame_exposures(3, 10.0, 0.05, readout_s=0.15)
    with pytest.raises(ParameterError, match="fps"):
        frame_times(3, 0.0)


def test_linear_paths():
    p = LinearPaths([10.0, 20.0], [5.0, 6.0], [4.0, 0.0], [0.0, -2.0], Exposure(0.2, start_s=1.0))
    s = p.streaks(100)
    np.testing.assert_allclose(s["x_start"], [8.0, 20.0])
    np.testing.assert_allclose(s["y_end"], [5.0, 5.0])
    np.testing.assert_allclose(s["t_mid_s"], [1.1, 1.1])
    np.testing.assert_allclose(s["length_px"], [4.0, 2.0])
    with pytest.raises(ParameterError, match="n_rows"):
        LinearPaths([1.0], [1.0], 1.0, 0.0, Exposure(0.1, readout_s=0.01))
    with pytest.raises(ParameterError, match="finite"):
        LinearPaths([1.0], [1.0], np.nan, 0.0)


def test_sky_streak_matches_finite_rotation():
    """Streak end points are the projections at t_mid -/+ T/2 (independent: explicit matrices)."""
    att = (100.0, 10.0, 40.0)
    rate = (0.4, -0.9, 1.5)
    tr = Trajectory.constant_rate(att, rate)
    exp = Exposure(0.15, start_s=0.3)
    rng = np.random.default_rng(1)
    xy = rng.uniform([50, 50], [550, 350], (5, 2))
    ra, dec = CAM.pixels_to_radec(xy, tr.at(exp.mid_s).as_matrix())
    s = image_streaks(CAM, tr, exp, ra, dec)
    np.testing.assert_allclose(np.column_stack([s["x"], s["y"]]), xy, atol=1e-9)
    start, _ = CAM.project(ra, dec, tr.at(exp.start_s).as_matrix(), margin=-1e9)
    end, _ = CAM.project(ra, dec, tr.at(exp.end_s).as_matrix(), margin=-1e9)
    np.testing.assert_allclose(np.column_stack([s["dx"], s["dy"]]), end - start, atol=1e-9)
    assert np.all(s["length_px"] >= np.hypot(s["dx"], s["dy"]) - 1e-12)


def test_rolling_shutter_mid_exposure_is_self_consistent():
    """With a rolling shutter each star's position is the trajectory's at its own row's mid-exposure time."""
    tr = Trajectory.constant_rate((30.0, 0.0, 0.0), (2.0, 1.0, 0.0))  # fast: stars move ~ +y and -x
    exp = Exposure(0.05, readout_s=0.03)
    xy0 = np.array([[300.0, 20.0], [300.0, 200.0], [300.0, 380.0]])
    ra, dec = CAM.pixels_to_radec(xy0, tr.at(0.0).as_matrix())
    s = SkyPaths(CAM, tr, exp, ra, dec).streaks(CAM.shape[0])
    for y, t in zip(s["y"], s["t_mid_s"]):
        assert t == pytest.approx(exp.start_s + y * 0.03 / 400 + 0.025, abs=1e-12)
    pos = np.vstack([CAM.project(ra[i:i + 1], dec[i:i + 1], tr.at(s["t_mid_s"][i]).as_matrix(), margin=-1e9)[0]
                     for i in range(3)])
    np.testing.assert_allclose(np.column_stack([s["x"], s["y"]]), pos, atol=1e-8)
    # later rows are exposed later: the star lower on the frame has moved further
    assert np.all(np.diff(s["t_mid_s"]) > 0)


def test_sky_paths_outside_trajectory_samples():
    tr = Trajectory.from_quaternions([0.0, 0.1], [[1, 0, 0, 0], [1, 0, 0, 0]])
    with pytest.raises(ParameterError, match="not within the trajectory"):
        SkyPaths(CAM, tr, Exposure(0.05, start_s=0.06), [0.0], [0.0])
