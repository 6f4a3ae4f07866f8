"""Sequences on disk: rendering with truth and sidecar, reading in time order, and the run against the truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from startrack.motion import Trajectory
from startrack.sequence import Tracker, read_sequence, read_trajectory, render_sequence, track_sequence
from startrack.sequence.files import TRAJECTORY_COLUMNS


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("seq")
    traj = Trajectory.constant_rate((84.0, -5.0, 30.0), [0.0, 0.5, 0.2])
    render_sequence(d, traj, n_frames=8, fps=10.0, exposure_s=0.05, fov_deg=11.4, seed=4, blank_frames=[5])
    return d, traj


def test_render_writes_frames_truth_and_trajectory(seq_dir):
    d, traj = seq_dir
    side = json.loads((d / "sequence.json").read_text())
    assert side["frames"] == [f"frame_{k:04d}.png" for k in range(8)]
    np.testing.assert_allclose(side["t_s"], np.arange(8) / 10.0 + 0.025)
    assert side["smear"] and side["blank_frames"] == [5]
    assert all((d / f"frame_{k:04d}.truth.csv").is_file() for k in range(8))
    t = read_trajectory(d / "trajectory.csv")
    assert tuple(t.colnames) == TRAJECTORY_COLUMNS
    # the quaternion and the angles are those of the trajectory at mid-exposure (independent conversion)
    q = np.column_stack([t["qw"], t["qx"], t["qy"], t["qz"]])
    R = traj.at(np.asarray(t["t_s"])).as_matrix()
    from startrack.sky import attitude_matrix, quaternion_to_matrix

    for k in range(8):
        np.testing.assert_allclose(quaternion_to_matrix(q[k]), R[k], atol=1e-12)
        np.testing.assert_allclose(attitude_matrix(t["ra_deg"][k], t["dec_deg"][k], t["roll_deg"][k]), R[k],
                                   atol=1e-9)
    np.testing.assert_allclose(np.column_stack([t["wx_deg_s"], t["wy_deg_s"], t["wz_deg_s"]]),
                               np.tile([0.0, 0.5, 0.2], (8, 1)))


def test_read_sequence_sources(seq_dir, tmp_path):
    d, _ = seq_dir
    seq = read_sequence(d)
    assert len(seq) == 8 and seq.truth is not None and seq.sidecar["fps"] == 10.0
    files = sorted(d.glob("frame_*.png"))
    seq2 = read_sequence(files, fps=5.0)
    np.testing.assert_allclose(seq2.t_s, np.arange(8) / 5.0)
    with pytest.raises(ValueError, match="fps"):
        read_sequence(files)
    with pytest.raises(ValueError, match="no frames"):
        read_sequence(tmp_path)
    with pytest.raises(ValueError, match="fps"):
        read_sequence(d, fps=float("nan"))


def test_track_sequence_against_truth(seq_dir, tmp_path):
    d, _ = seq_dir
    side = json.loads((d / "sequence.json").read_text())
    seq = read_sequence(d)
    seq.paths[6] = tmp_path / "gone.png"  # a missing frame: that frame only is not solved
    tr = Tracker(fov_deg=11.4, saturation=side["saturation_adu"], exposure_s=0.05)
    recs, summ = track_sequence(tr, seq)
    assert [r["solved"] for r in recs] == [True] * 5 + [False, False, True]
    assert "not read" in recs[6]["reason"] and recs[5]["reason"].startswith("lost in space")
    assert recs[7]["mode"] == "lost_in_space"
    for r in recs:
        assert {"frame", "t_s", "mode", "solved", "ra_deg", "dec_deg", "roll_deg", "q", "rate_deg_s",
                "sigma_cross_arcsec", "sigma_roll_arcsec", "n_stars", "time_ms", "err_cross_arcsec",
                "err_roll_arcsec", "err_rate_deg_s", "nees"} <= set(r)
        if r["solved"]:
            assert r["err_cross_arcsec"] < 10 * r["sigma_cross_arcsec"] + 1.0
        else:
            assert np.isnan(r["ra_deg"]) and np.isnan(r["err_cross_arcsec"])
    assert summ["n_frames"] == 8 and summ["n_solved"] == 6 and summ["n_false_attitudes"] == 0
    assert 0 < summ["fraction_tracked"] < 1 and np.isfinite(summ["mean_nees"])
