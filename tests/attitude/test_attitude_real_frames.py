"""Real frames to attitude: the tetra3 frames (published solutions) and the OpenStarTracker frame.

The frames are not in the repository: the `real_dir` fixture (tests/conftest.py)
finds their folder, and these tests are skipped with a reason when it is
absent. tetra3 frames "ESA/Gustav Pettersson CC BY-SA 3.0 IGO"; OpenStarTracker
frame MIT, UB Nanosatellite Laboratory.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from startrack.attitude import calibrate_camera, reference_stars, track
from startrack.errors import FrameError
from startrack.io.real import check_real_frame, epoch_from_name, inspect_bits, read_real_frame
from startrack.pipeline import solve_frame
from startrack.sky.catalog import angular_separation
from startrack.sky.rotations import attitude_matrix
from startrack.units import RAD_PER_ARCSEC

pytestmark = pytest.mark.realdata

TETRA3 = {
    "Alt40_Azi-45": "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff",
    "Alt60_Azi-45": "tetra3_2019-07-29T204726_Alt60_Azi-45_Try1.tiff",
    "Alt60_Azi45": "tetra3_2019-07-29T204726_Alt60_Azi45_Try1.tiff",
    "Alt60_Azi135": "tetra3_2019-07-29T204726_Alt60_Azi135_Try1.tiff",
}
#: the published tetra3 solutions (with its distortion fit): RA, Dec, roll, horizontal FOV (deg), J2000
PUBLISHED = {
    "Alt40_Azi-45": (172.3689268775693, 57.64932646183326, 303.4219960334409, 11.425367052646354),
    "Alt60_Azi-45": (212.21234844889986, 64.20018146830857, 268.3268479637901, 11.421358648559654),
}
SATURATED = {"Alt40_Azi-45": 9, "Alt60_Azi-45": 0, "Alt60_Azi45": 3, "Alt60_Azi135": 3}
OST = "openstartracker_science_cam_may8_img0.png"


@pytest.fixture(scope="module")
def frames(real_dir):
    return {k: read_real_frame(real_dir / v) for k, v in TETRA3.items()}


@pytest.fixture(scope="module")
def solutions(frames):
    """Lost in space from the nominal 11.4 deg alone (CoG 5x5, local background)."""
    return {k: solve_frame(f.data, 11.4, epoch=f.epoch, saturation=f.saturation) for k, f in frames.items()}


def test_reading_tetra3_frames(frames):
    for k, f in frames.items():
        assert f.data.dtype == np.uint16 and f.data.shape == (768, 1024)
        assert (f.bit_depth, f.shift, f.saturation) == (12, 4, 65520.0)
        assert f.n_saturated == SATURATED[k]  # pixels at 65535 in each frame
        assert f.channels == 1
        assert f.epoch == pytest.approx(2019.574, abs=1e-3)


def test_reading_openstartracker_frame(real_dir):
    f = read_real_frame(real_dir / OST)
    assert f.channels == 4 and f.bit_depth == 8 and f.shift == 0 and f.saturation == 255.0
    assert f.data.shape == (1040, 1392) and f.data.ndim == 2
    assert f.epoch is None


def test_published_solutions(solutions):
    for k, (ra, dec, roll, fov) in PUBLISHED.items():
        res, _ = solutions[k]
        assert res.solved, res.reason
        boresight = angular_separation(attitude_matrix(ra, dec, roll)[2], res.rotation[2]) / RAD_PER_ARCSEC
        assert boresight < 20.0, (k, boresight)
        assert abs((res.roll_deg - roll + 180) % 360 - 180) < 0.05
        assert res.fov_deg == pytest.approx(fov, rel=5e-4)


def test_all_four_solve_lost_in_space(solutions):
    for k, (res, stars) in solutions.items():
        assert res.solved, (k, res.reason)
        assert res.n_matches >= 12 and res.p_false < 1e-20
        assert res.rms_arcsec < 10.0
        assert max(res.rms_px) < 0.15
        # matched ids are unique, and every matched detection is a real row of the star table
        assert len(set(res.matches["cat_id"].tolist())) == res.n_matches
        assert np.all(res.matches["det_index"] < len(stars))
        assert res.time_s < 5.0


def test_blind_frames_agree_with_the_nominal_pointings(solutions):
    # the frames were taken in one session at nominal (altitude, azimuth) pointings (file names): the
    # separation of two boresights on the sky follows from the spherical law of cosines. The mount's
    # pointing and the minutes between frames allow a few degrees; a wrong identification would be far off.
    import itertools

    altaz = {"Alt40_Azi-45": (40, -45), "Alt60_Azi-45": (60, -45), "Alt60_Azi45": (60, 45), "Alt60_Azi135": (60, 135)}
    for a, b in itertools.combinations(altaz, 2):
        (h1, z1), (h2, z2) = np.radians(altaz[a]), np.radians(altaz[b])
        nominal = np.degrees(np.arccos(np.sin(h1) * np.sin(h2) + np.cos(h1) * np.cos(h2) * np.cos(z1 - z2)))
        sep = np.degrees(angular_separation(solutions[a][0].rotation[2], solutions[b][0].rotation[2]))
        assert sep == pytest.approx(nominal, abs=3.0), (a, b)
    # same azimuth, 20 deg apart in altitude: insensitive to the azimuth error of the mount
    sep = np.degrees(angular_separation(solutions["Alt40_Azi-45"][0].rotation[2],
                                          solutions["Alt60_Azi-45"][0].rotation[2]))
    assert sep == pytest.approx(20.0, abs=0.3)


def test_wrong_fov_gives_no_false_solution(frames, solutions):
    f = frames["Alt60_Azi-45"]
    right = solutions["Alt60_Azi-45"][0]
    # 12 % and 14 % off: outside a 1 % tolerance no solution; inside the default 12 % (+ the centroid margin)
    # the right one, never a false one
    for fov in (10.0, 13.0):
        res, _ = solve_frame(f.data, fov, epoch=f.epoch, saturation=f.saturation, fov_tolerance=0.01)
        assert not res.solved
        assert "field of view" in res.reason
        res, _ = solve_frame(f.data, fov, epoch=f.epoch, saturation=f.saturation)
        if res.solved:
            assert angular_separation(res.rotation[2], right.rotation[2]) / RAD_PER_ARCSEC < 2.0
    for fov in (8.0, 16.0):  # 30 % off
        res, _ = solve_frame(f.data, fov, epoch=f.epoch, saturation=f.saturation)
        assert not res.solved
        assert "field of view" in res.reason


def test_openstartracker_frame_cannot_be_solved(real_dir):
    f = read_real_frame(real_dir / OST)
    res, stars = solve_frame(f.data, 6.10, saturation=f.saturation)
    assert len(stars) > 10
    assert not res.solved
    assert "Too few catalogue stars" in res.reason
    assert np.isnan(res.ra_deg)


def test_frames_without_enough_stars():
    rng = np.random.default_rng(0)
    flat = rng.normal(2000, 20, (300, 400)).round().astype(np.uint16)
    res, stars = solve_frame(flat, 11.4)
    assert not res.solved and "stars detected" in res.reason
    few = flat.copy()
    for x, y in ((50, 60), (200, 100), (300, 250)):
        few[y - 1: y + 2, x - 1: x + 2] += 3000
    res, stars = solve_frame(few, 11.4)
    assert len(stars) == 3
    assert not res.solved and "only 3 stars detected" in res.reason


def test_unexpected_bit_depth_or_channels(tmp_path):
    import cv2

    with pytest.raises(FrameError, match="sample type int32"):
        check_real_frame(np.zeros((10, 10), np.int32))
    with pytest.raises(FrameError, match="2 channels"):
        check_real_frame(np.zeros((10, 10, 2), np.uint8))
    with pytest.raises(FrameError, match="5 channels"):
        check_real_frame(np.zeros((10, 10, 5), np.uint16))
    alpha = np.zeros((10, 10, 4), np.uint8)
    alpha[0, 0, 3] = 255
    with pytest.raises(FrameError, match="alpha"):
        check_real_frame(alpha)
    # a 32-bit integer TIFF file
    p = tmp_path / "int32.tiff"
    assert cv2.imwrite(str(p), np.zeros((8, 8), np.int32))
    with pytest.raises(FrameError, match="int32"):
        read_real_frame(p)
    with pytest.raises(FrameError, match="no such file"):
        read_real_frame(tmp_path / "missing.tiff")


def test_inspect_bits_and_epoch():
    a = (np.arange(4096, dtype=np.uint16) << 4).reshape(64, 64)
    assert inspect_bits(a) == (12, 4, 65520.0)
    assert inspect_bits(np.array([[3, 1000, 4095]], np.uint16)) == (12, 0, 4095.0)
    assert inspect_bits(np.array([[3, 200]], np.uint8)) == (8, 0, 255.0)
    with pytest.raises(FrameError, match="uint8 or uint16"):
        inspect_bits(np.zeros(3, np.float32))
    from astropy.time import Time

    assert epoch_from_name("x_2000-01-01T120000.png") == pytest.approx(2000.0)
    assert epoch_from_name("2019-07-29_frame.tiff") == pytest.approx(Time("2019-07-29", scale="utc").jyear, abs=1e-6)
    assert epoch_from_name(TETRA3["Alt40_Azi-45"]) == pytest.approx(Time("2019-07-29T20:47:26", scale="utc").jyear,
                                                                    abs=1e-6)
    assert epoch_from_name("frame.tiff") is None


def test_psf_auto_on_real_frame(frames):
    from startrack.pipeline.sigma import estimate_sigma

    f = frames["Alt60_Azi135"]
    sx, sy, info = estimate_sigma(f.data, saturation=f.saturation)
    # sigma about 0.55-0.6 px, slightly elongated (wider in y on these frames)
    assert 0.45 < sx < 0.7 and 0.5 < sy < 0.75
    assert sy > sx
    assert info["n_fit"] >= 10


def test_cli_solve(real_dir, capsys, tmp_path):
    from startrack.cli import main

    f = real_dir / TETRA3["Alt40_Azi-45"]
    rc = main(["solve", str(f), "--fov-deg", "11.4", "--estimator", "cog_lut", "--roi", "3", "--sigma-psf", "auto",
               "--json", "-"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["solved"]
    assert abs(out["ra_deg"] - PUBLISHED["Alt40_Azi-45"][0]) < 0.01
    assert out["frame"]["bit_depth"] == 12
    assert out["settings"]["sigma_psf"] == pytest.approx(0.59, abs=0.06)
    assert len(out["matches"]) == out["n_matches"]
    rc = main(["solve", str(real_dir / OST), "--fov-deg", "6.1"])
    text = capsys.readouterr().out
    assert rc == 1 and "NOT SOLVED" in text
    png = tmp_path / "solved.png"
    rc = main(["solve", str(real_dir / TETRA3["Alt60_Azi-45"]), "--fov-deg", "11.4", "--overlay", str(png)])
    text = capsys.readouterr().out
    assert rc == 0 and "RA " in text and "HR" in text
    assert png.stat().st_size > 10000
    bad = tmp_path / "int32.tiff"
    import cv2

    cv2.imwrite(str(bad), np.zeros((8, 8), np.int32))
    assert main(["solve", str(bad), "--fov-deg", "11.4"]) == 2
    assert "int32" in capsys.readouterr().err


def test_tracking_from_a_perturbed_published_attitude(frames):
    from scipy.spatial.transform import Rotation

    from startrack.pipeline import process_frame

    ra, dec, roll, fov = PUBLISHED["Alt60_Azi-45"]
    f = frames["Alt60_Azi-45"]
    stars = process_frame(f.data, estimator="cog", roi=5, background="local", saturation=f.saturation)
    R0 = Rotation.from_rotvec(np.radians([0.02, -0.02, 0.03])).as_matrix() @ attitude_matrix(ra, dec, roll)
    res = track(np.column_stack([stars["x"], stars["y"]]), f.data.shape, R0, fov_deg=11.4, epoch=f.epoch,
                  match_radius_px=5.0)
    assert res.solved, res.reason
    boresight = angular_separation(attitude_matrix(ra, dec, roll)[2], res.rotation[2]) / RAD_PER_ARCSEC
    assert boresight < 20.0
    assert res.fov_deg == pytest.approx(fov, rel=5e-4)


def test_proper_motion_is_applied(frames):
    # Arcturus-like fast movers aside, BSC stars move up to ~1"/yr: over 19.6 years several arcsec
    s2000 = reference_stars()
    s2019 = reference_stars(epoch=frames["Alt40_Azi-45"].epoch)
    moved = angular_separation(s2000.vectors, s2019.vectors) / RAD_PER_ARCSEC
    i = int(np.flatnonzero(s2000.ids == 5340)[0])  # Arcturus: 2.28"/yr total proper motion
    assert moved[i] == pytest.approx(2.275 * 19.574, rel=0.01)
    assert np.median(moved) > 0.5


# -- joint camera calibration of the four frames (one camera, one session) ----------------------------------
@pytest.fixture(scope="module")
def calibration(solutions):
    return calibrate_camera([solutions[k][0] for k in TETRA3])


def test_joint_calibration_of_the_four_frames(solutions, calibration):
    cal = calibration
    results = [solutions[k][0] for k in TETRA3]
    # every per-frame inlier stays in the joint fit (65 stars), 4 x 3 + 4 parameters
    assert list(cal.n_fit) == [r.n_fit for r in results] and cal.n_params == 16
    # the pooled residual is not worse than the per-frame fits' (20 parameters) on the same stars, per axis
    pf = np.concatenate([np.column_stack([r.matches["dx_px"], r.matches["dy_px"]])[np.asarray(r.matches["inlier"])]
                         for r in results])
    assert np.all(cal.pooled_rms_px <= np.sqrt(np.mean(pf**2, axis=0)))
    # k1 pinned down: the per-frame k1 scatter 0.06-0.12; the joint one lies inside, with sigma < 0.02
    k1s = [r.k1 for r in results]
    assert min(k1s) < cal.lens.k1 < max(k1s) and cal.sigma["k1"] < 0.02
    # the principal point: off the centre by several px (about (519, 388), as a joint fit of the same frames with
    # mle 5x5 centroids gives), known to a few px
    assert cal.sigma["cx"] < 5 and cal.sigma["cy"] < 5
    assert abs(cal.lens.cx - 519.0) < 3 * cal.sigma["cx"] and abs(cal.lens.cy - 388.0) < 3 * cal.sigma["cy"]
    # the FOV agrees with the per-frame ones (and the published 11.421-11.425 deg)
    assert cal.fov_deg == pytest.approx(np.mean([r.fov_deg for r in results]), rel=3e-4)


def test_joint_calibration_is_consistent_between_subsets(solutions, calibration):
    # leave one frame out: k1 and the principal point of each 3-frame fit agree with the 4-frame fit
    keys = list(TETRA3)
    for drop in keys:
        sub = calibrate_camera([solutions[k][0] for k in keys if k != drop])
        for name in ("k1", "cx", "cy"):
            d = getattr(sub.lens, name) - getattr(calibration.lens, name)
            assert abs(d) < 3 * sub.sigma[name], (drop, name, d, sub.sigma[name])


def test_solving_with_the_calibrated_camera(frames, solutions, calibration):
    # lost in space through the fixed joint camera: same stars, only the attitude is fitted; the residual of each
    # frame equals the joint fit's (same model, the attitude was the only per-frame freedom)
    for j, (k, f) in enumerate(frames.items()):
        res, _ = solve_frame(f.data, 11.4, epoch=f.epoch, saturation=f.saturation, lens=calibration.lens)
        assert res.solved, (k, res.reason)
        assert res.focal_length_px == calibration.lens.focal_length_px
        assert res.principal_point == (calibration.lens.cx, calibration.lens.cy)
        assert res.n_fit >= solutions[k][0].n_fit - 1
        if res.n_fit == calibration.n_fit[j]:
            assert res.rms_px == pytest.approx(tuple(calibration.rms_px[j]), abs=2e-3)
        # the boresight moved with the principal point: about |pp - centre| x plate scale (40.3"/px)
        shift = np.hypot(calibration.lens.cx - 511.5, calibration.lens.cy - 383.5) * 40.3
        sep = angular_separation(res.rotation[2], solutions[k][0].rotation[2]) / RAD_PER_ARCSEC
        assert sep == pytest.approx(shift, rel=0.15)


def test_cli_calibrate(real_dir, capsys):
    from startrack.cli import main

    paths = [str(real_dir / v) for v in TETRA3.values()]
    rc = main(["solve", *paths, "--fov-deg", "11.4", "--calibrate", "--json", "-"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and len(out["results"]) == 4 and all(r["solved"] for r in out["results"])
    cal = out["calibration"]
    assert cal["frames_used"] == paths and len(cal["frames"]) == 4
    assert 515 < cal["principal_point"][0] < 526 and 0.05 < cal["k1"] < 0.14
    assert cal["sigma"]["k1"] > 0 and cal["n_params"] == 16
    rc = main(["solve", *paths[:2], "--fov-deg", "11.4", "--calibrate", "--fixed-principal-point", "--max-rows", "0"])
    text = capsys.readouterr().out
    assert rc == 0 and "joint camera calibration from 2 frames (8 parameters" in text
    assert "principal point  (511.50 +- 0.00, 383.50 +- 0.00)" in text
    assert main(["solve", paths[0], "--fov-deg", "11.4", "--calibrate"]) == 2
    assert "`--calibrate` needs at least 2" in capsys.readouterr().err
