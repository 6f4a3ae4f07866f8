"""The star-tracker loop on short synthetic sequences: accuracy, honest uncertainties, rate, recovery, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from startrack.camera import Camera
from startrack.detector import Detector
from startrack.motion import Trajectory
from startrack.psf import PixelGaussian
from startrack.rendering import render_sky
from startrack.sequence import Tracker
from startrack.sequence.evaluate import attitude_errors
from startrack.sky import read_bsc5

SHAPE = (768, 1024)
FOV = 11.4
FPS = 10.0


@pytest.fixture(scope="module")
def sky():
    cam = Camera.from_fov(FOV, SHAPE)
    det = Detector(SHAPE, read_noise_e=10.0, exposure_s=0.05, bit_depth=12)
    return read_bsc5(), cam, det, PixelGaussian(0.7)


def render_frames(sky, traj, n, seed, blank=(), slew_at=None):
    cat, cam, det, psf = sky
    times = (np.arange(n) + 0.5 * 0.05 * FPS) / FPS
    frames, truths = [], []
    for k, t in enumerate(times):
        R = traj.at(t).as_matrix()
        if slew_at is not None and k >= slew_at:
            R = Rotation.from_rotvec([np.radians(10.0), 0.0, 0.0]).as_matrix() @ R
        c = cat[np.zeros(len(cat), dtype=bool)] if k in blank else cat
        f, _ = render_sky(c, cam, R, psf, det, aperture_mm=20.0, rng=seed * 1000 + k)
        frames.append(f)
        truths.append(R)
    return times, frames, truths


@pytest.fixture(scope="module")
def across(sky):
    """20 frames at 1 deg/s across the boresight, with the tracker's results."""
    traj = Trajectory.constant_rate((84.0, -5.0, 30.0), [0.6, 0.8, 0.0])
    times, frames, truths = render_frames(sky, traj, 20, seed=3)
    tr = Tracker(fov_deg=FOV, saturation=sky[2].saturation_adu)
    res = [tr.step(f, t) for f, t in zip(frames, times)]
    return traj, times, truths, res


def test_lost_in_space_then_tracking(across):
    _, _, truths, res = across
    assert all(r.solved for r in res)
    modes = [r.mode for r in res]
    assert modes[:2] == ["lost_in_space", "lost_in_space"]  # the second solve gives the first rate
    assert modes[2:] == ["tracking"] * 18
    for r, R in zip(res, truths):
        err = attitude_errors(r.rotation, r.covariance, R)
        assert err["err_cross_arcsec"] < 10.0  # no false attitude (1 px = 40 arcsec)
        assert np.isclose(np.linalg.norm(r.q), 1.0) and r.q[0] >= 0
        assert r.sigma_roll_arcsec > 3 * r.sigma_cross_arcsec  # roll is the weak axis


def test_uncertainties_are_honest(across):
    _, _, truths, res = across
    errs = [attitude_errors(r.rotation, r.covariance, R) for r, R in zip(res, truths)]
    nees = np.array([e["nees"] for e in errs])
    # mean of 20 chi-square(3) draws: 3 +- 0.55 (1 sigma)
    assert 1.6 < nees.mean() < 4.8, nees
    rms_cross = np.sqrt(np.mean([e["err_cross_arcsec"] ** 2 for e in errs]))
    sig_cross = np.sqrt(np.mean([r.sigma_cross_arcsec ** 2 for r in res]))
    assert 0.6 < rms_cross / sig_cross < 1.5, (rms_cross, sig_cross)


def test_rate_after_ten_frames(across):
    traj, times, _, res = across
    true = traj.rate_deg_s(times)
    err = np.array([np.linalg.norm(r.rate_deg_s - w) for r, w in zip(res, true)])
    assert np.isnan(res[0].rate_deg_s).all() and res[0].rate_source == "none"
    assert np.sqrt(np.mean(err[11:] ** 2)) < 0.01
    # the reported rate sigma is of the right size (within a factor 3 per frame of the error norm's scale)
    sig = np.array([np.linalg.norm(r.rate_sigma_deg_s) for r in res[11:]])
    assert 0.2 < np.sqrt(np.mean(err[11:] ** 2)) / np.sqrt(np.mean(sig ** 2)) < 3.0


def test_tracking_faster_than_lost_in_space(sky, across):
    traj, times, _, res = across
    _, frames, _ = render_frames(sky, traj, 3, seed=3)
    lis = Tracker(fov_deg=FOV, saturation=sky[2].saturation_adu)
    lis_ms = []
    for f, t in zip(frames, times):
        lis.reset()
        lis_ms.append(lis.step(f, t).time_ms)
    trk = np.median([r.time_ms for r in res[2:]])
    # at least 10x on an idle machine (docs/tracking.md); 2x leaves room for a loaded test machine
    assert trk * 2 < np.median(lis_ms[1:])


def test_identities_carried_and_new_stars_picked_up(across):
    _, _, _, res = across
    # the field moves by 0.1 deg a frame: stars leave and enter, the common ones keep their ids
    ids = [set(r.star_ids.tolist()) for r in res]
    assert any(r.n_new > 0 for r in res[3:]) or any(r.n_dropped > 0 for r in res[3:])
    for a, b in zip(ids[2:], ids[3:]):
        assert len(a & b) >= 3


def test_recovery_after_blank_frames_and_slew(sky):
    traj = Trajectory.constant_rate((200.0, 40.0, 0.0), [0.0, 0.3, 0.1])
    times, frames, truths = render_frames(sky, traj, 16, seed=5, blank=range(6, 11))
    tr = Tracker(fov_deg=FOV, saturation=sky[2].saturation_adu)
    res = [tr.step(f, t) for f, t in zip(frames, times)]
    for k in range(6, 11):
        assert not res[k].solved and res[k].mode == "lost_in_space" and res[k].reason
        assert np.isnan(res[k].q).all() and np.isnan(res[k].ra_deg)
    assert res[6].notes and "lock lost" in res[6].notes[0]
    assert res[11].solved and res[11].mode == "lost_in_space"  # the first good frame after
    assert res[13].mode == "tracking" and res[13].solved
    assert attitude_errors(res[11].rotation, res[11].covariance, truths[11])["err_cross_arcsec"] < 10

    times, frames, truths = render_frames(sky, traj, 10, seed=6, slew_at=6)
    tr = Tracker(fov_deg=FOV, saturation=sky[2].saturation_adu)
    res = [tr.step(f, t) for f, t in zip(frames, times)]
    assert [r.mode for r in res[4:6]] == ["tracking", "tracking"]
    assert res[6].mode == "lost_in_space" and res[6].solved  # lock lost and found again on the same frame
    assert attitude_errors(res[6].rotation, res[6].covariance, truths[6])["err_cross_arcsec"] < 10
    assert res[8].mode == "tracking"


def test_bad_input_per_frame(sky, tmp_path):
    traj = Trajectory.constant_rate((84.0, -5.0, 30.0), [0.0, 0.5, 0.0])
    times, frames, _ = render_frames(sky, traj, 5, seed=7)
    tr = Tracker(fov_deg=FOV, saturation=sky[2].saturation_adu)
    assert tr.step(frames[0], times[0]).solved
    assert tr.step(frames[1], times[1]).solved
    r = tr.step(frames[2][:, :1000], times[2])  # another shape
    assert not r.solved and "shape" in r.reason and np.isnan(r.q).all()
    r = tr.step(frames[2], times[1])  # not after the previous frame
    assert not r.solved and "not after" in r.reason
    r = tr.step(frames[2], float("nan"))
    assert not r.solved and "finite" in r.reason
    r = tr.step(tmp_path / "missing.png", times[2])
    assert not r.solved and "not read" in r.reason
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    r = tr.step(bad, times[2])
    assert not r.solved and "not read" in r.reason
    r = tr.step(frames[2], times[2], rate_hint=[np.nan, 0.0, 0.0])  # ignored, said so, frame still solved
    assert r.solved and r.mode == "tracking" and "rate_hint ignored" in r.notes[0]
    r = tr.step(np.full(SHAPE, 100, dtype=np.uint16), times[3])  # no stars at all
    assert not r.solved and r.mode == "lost_in_space" and "stars" in r.reason
    r = tr.step(frames[4], times[4])
    assert r.solved
    r = tr.step(frames[4] > 200, times[4] + 0.1)  # a mask, not an image
    assert not r.solved and "bool" in r.reason and np.isnan(r.q).all()
    r = tr.step(frames[4].astype(complex), times[4] + 0.2)
    assert not r.solved and r.reason


def test_rate_hint_starts_tracking_at_once(sky):
    traj = Trajectory.constant_rate((84.0, -5.0, 30.0), [0.0, 2.0, 0.0])
    times, frames, truths = render_frames(sky, traj, 4, seed=8)
    tr = Tracker(fov_deg=FOV, saturation=sky[2].saturation_adu)
    res = [tr.step(f, t, rate_hint=[0.0, 2.0, 0.0]) for f, t in zip(frames, times)]
    assert [r.mode for r in res] == ["lost_in_space", "tracking", "tracking", "tracking"]
    assert res[0].rate_source == "hint" and res[1].rate_source == "fit"
    assert all(attitude_errors(r.rotation, r.covariance, R)["err_cross_arcsec"] < 10 for r, R in zip(res, truths))


def test_tracker_settings_refused():
    with pytest.raises(ValueError, match="fov_deg"):
        Tracker()
    with pytest.raises(ValueError, match="min_stars"):
        Tracker(fov_deg=FOV, min_stars=2)


def test_fast_rate_streaks(sky):
    """3 deg/s across the boresight (13.5 px streaks): matched-filter acquisition, smeared fits, honest sigmas."""
    from startrack.sequence.files import sequence_frames

    _, cam, det, psf = sky
    traj = Trajectory.constant_rate((84.0, -5.0, 30.0), [1.8, 2.4, 0.0])
    frames = list(sequence_frames(traj, n_frames=6, fps=FPS, camera=cam, detector=det, psf=psf, seed=9))
    tr = Tracker(fov_deg=FOV, saturation=det.saturation_adu, exposure_s=0.05)
    res = [tr.step(f, t) for t, f, _ in frames]
    assert all(r.solved for r in res)
    assert "matched-filter" in " ".join(res[0].notes)
    assert [r.mode for r in res[2:]] == ["tracking"] * 4
    z = [attitude_errors(r.rotation, r.covariance, traj.at(t).as_matrix()) for r, (t, _, _) in zip(res, frames)]
    assert all(e["err_cross_arcsec"] < 30.0 for e in z)  # no false attitude (1 px = 40")
    assert np.mean([e["nees"] for e in z]) < 12.0  # chi-square(3) mean of 6: < 12 at 99.9 %
    assert abs(res[-1].rate_deg_s[1] - 2.4) < 0.05
