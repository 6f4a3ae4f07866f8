"""The camera fit: one frame (fit_camera) and several frames of one camera (calibrate_camera), and a fixed camera."""

from __future__ import annotations

import numpy as np
import pytest
from attitude_util import FOV, SHAPE, TRUE_LENS, field, synthetic_frames
from scipy.spatial.transform import Rotation

from startrack.attitude import calibrate_camera, fit_camera, identify, reference_stars, track
from startrack.attitude.matching import predict_stars
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError
from startrack.sky import angular_separation
from startrack.sky.rotations import attitude_matrix
from startrack.units import RAD_PER_ARCSEC


@pytest.fixture(scope="module")
def stars():
    return reference_stars(mag_limit=6.5)


def test_fit_camera_recovers_focal_length_and_k1(stars):
    R = attitude_matrix(150.0, 40.0, 20.0)
    true = Camera.from_fov(FOV, SHAPE).replace(k1=0.05)
    rows, xy = predict_stars(stars, R, true)
    assert len(rows) >= 10
    start = Camera.from_fov(11.4, SHAPE)
    R0 = Rotation.from_rotvec([2e-4, -1e-4, 3e-4]).as_matrix() @ R
    R1, lens, inl, res = fit_camera(xy, stars.vectors[rows], R0, start, clip=np.inf)
    assert np.abs(res).max() < 1e-6
    assert lens.focal_length_px == pytest.approx(true.focal_length_px, rel=1e-8)
    assert lens.k1 == pytest.approx(0.05, abs=1e-6)
    assert np.allclose(R1, R, atol=1e-10)


def test_calibrate_camera_noise_free_is_exact():
    frames, Rs = synthetic_frames(0.0)
    cal = calibrate_camera(frames, SHAPE, fov_deg=11.4)  # start: 0.2% off in FOV, k1 0, pp at the centre
    ln = cal.lens
    assert ln.focal_length_px == pytest.approx(5100.0, rel=1e-9)
    assert ln.k1 == pytest.approx(0.09, abs=1e-7)
    assert (ln.cx, ln.cy) == pytest.approx((518.0, 389.5), abs=1e-5)
    for R, Rt in zip(cal.rotations, Rs):
        assert np.allclose(R, Rt, atol=1e-10)
    assert np.max(np.abs(np.concatenate(cal.residuals))) < 1e-6
    assert cal.n_params == 4 * 3 + 4 and list(cal.n_fit) == [30] * 4


def test_calibrate_camera_recovers_the_lens_within_its_uncertainty():
    # 20 noise realisations of 4 frames x 30 stars at 0.05 px: the estimates scatter about the truth as the
    # Jacobian says (sd of the 20 within 40% of the mean reported sigma: the sd of an sd of 20 is 16%), no bias
    # beyond 4 standard errors of the mean, and each estimate within 4.5 of its own sigma
    noise = 0.05
    est, sig = [], []
    for seed in range(20):
        frames, _ = synthetic_frames(noise, rng=seed)
        cal = calibrate_camera(frames, SHAPE, fov_deg=11.4, clip=np.inf)
        est.append([cal.lens.focal_length_px, cal.lens.k1, cal.lens.cx, cal.lens.cy])
        sig.append([cal.sigma[k] for k in ("focal_length_px", "k1", "cx", "cy")])
        # residual RMS per axis = noise, fewer degrees of freedom: 240 residuals, 16 parameters
        assert np.all(np.abs(cal.pooled_rms_px_dof / noise - 1) < 0.25)
    est, sig = np.array(est), np.array(sig)
    truth = np.array([5100.0, 0.09, 518.0, 389.5])
    assert np.all(np.abs(est - truth) < 4.5 * sig)
    sd = est.std(axis=0, ddof=1)
    assert np.all(np.abs(sd / sig.mean(axis=0) - 1) < 0.4), (sd, sig.mean(axis=0))
    assert np.all(np.abs(est.mean(axis=0) - truth) < 4 * sig.mean(axis=0) / np.sqrt(len(est)))
    # for scale: at 0.05 px and 120 stars the principal point is known to a few px, k1 to ~1e-2
    assert 0.3 < sig[:, 2].mean() < 5 and 1e-3 < sig[:, 1].mean() < 0.05


def test_calibrate_camera_rejects_outliers_and_fixed_principal_point():
    frames, Rs = synthetic_frames(0.05, rng=3)
    xy, ref = frames[1]
    xy = xy.copy()
    xy[[4, 17]] += [3.0, -2.5]  # two mismatches
    frames[1] = (xy, ref)
    cal = calibrate_camera(frames, SHAPE, fov_deg=11.4)
    assert not cal.inliers[1][4] and not cal.inliers[1][17] and cal.inliers[1].sum() == 28
    assert all(k.all() for j, k in enumerate(cal.inliers) if j != 1)
    assert abs(cal.lens.cx - 518.0) < 4 * cal.sigma["cx"]
    # principal point held at the centre: 2 fewer parameters, a worse fit of this off-centre lens
    fixed = calibrate_camera(frames, SHAPE, fov_deg=11.4, fit_principal_point=False)
    assert (fixed.lens.cx, fixed.lens.cy) == ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    assert fixed.sigma["cx"] == 0.0 and fixed.n_params == cal.n_params - 2
    assert np.sum(fixed.pooled_rms_px**2) > np.sum(cal.pooled_rms_px**2)


def test_calibrate_camera_from_solve_results_and_reuse_of_the_lens(stars):
    # BSC fields seen through the off-centre lens, solved lost in space with the nominal FOV alone
    rng = np.random.default_rng(21)
    results, truths, fields = [], [], []
    while len(results) < 4:
        ra, dec, roll = rng.uniform(0, 360), np.degrees(np.arcsin(rng.uniform(-0.9, 0.9))), rng.uniform(0, 360)
        R = attitude_matrix(ra, dec, roll)
        rows, xy = predict_stars(stars, R, TRUE_LENS)
        if len(rows) < 18:
            continue
        xy = xy + rng.normal(0, 0.05, xy.shape)
        xy = xy[np.argsort(stars.mag[rows])]
        res = identify(xy, SHAPE, 11.4, stars=stars)
        assert res.solved, res.reason
        results.append(res)
        truths.append(R)
        fields.append(xy)
    cal = calibrate_camera(results)
    assert res.ref_vectors.shape == (res.n_matches, 3)
    for key, true in (("focal_length_px", 5100.0), ("k1", 0.09), ("cx", 518.0), ("cy", 389.5)):
        got = cal.lens.focal_length_px if key == "focal_length_px" else getattr(cal.lens, key)
        assert abs(got - true) < 4 * cal.sigma[key], (key, got, true, cal.sigma[key])
    for R, Rt, s in zip(cal.rotations, truths, cal.attitude_sigma_arcsec):
        err = Rotation.from_matrix(R @ Rt.T).as_rotvec() / RAD_PER_ARCSEC
        assert np.all(np.abs(err) < 4 * s + 0.5), (err, s)
    # the calibrated camera, fixed: lost in space and tracking fit the attitude only
    for xy, Rt in zip(fields, truths):
        again = identify(xy, SHAPE, None, lens=cal.lens, stars=stars)
        assert again.solved, again.reason
        assert again.focal_length_px == cal.lens.focal_length_px and again.k1 == cal.lens.k1
        assert again.principal_point == (cal.lens.cx, cal.lens.cy)
        assert angular_separation(again.rotation[2], Rt[2]) / RAD_PER_ARCSEC < 4 * 40.0  # pp error of ~1-3 px
        tr = track(xy, SHAPE, again.rotation, lens=cal.lens, stars=stars)
        assert tr.solved and tr.focal_length_px == cal.lens.focal_length_px


def test_calibrate_camera_bad_input(stars):
    frames, _ = synthetic_frames(0.05)
    with pytest.raises(ParameterError, match="`frames`.*at least 2"):
        calibrate_camera(frames[:1], SHAPE, fov_deg=11.4)
    with pytest.raises(ParameterError, match="`frames`.*at least 2"):
        calibrate_camera([], SHAPE, fov_deg=11.4)
    short = [frames[0], (frames[1][0][:4], frames[1][1][:4])]
    with pytest.raises(ParameterError, match=r"`frames`\[1\] has 4 matched stars.*`min_stars`=5"):
        calibrate_camera(short, SHAPE, fov_deg=11.4)
    with pytest.raises(ParameterError, match="`min_stars`"):
        calibrate_camera(frames, SHAPE, fov_deg=11.4, min_stars=2)
    with pytest.raises(ParameterError, match="`lens` or `fov_deg`"):
        calibrate_camera(frames, SHAPE)
    with pytest.raises(ParameterError, match="`shape`"):
        calibrate_camera(frames, fov_deg=11.4)
    with pytest.raises(ShapeError, match=r"`frames`\[0\]"):
        calibrate_camera([(frames[0][0], frames[0][1][:5]), frames[1]], SHAPE, fov_deg=11.4)
    with pytest.raises(ParameterError, match=r"`frames`\[0\]"):
        calibrate_camera(["frame.tiff", frames[1]], SHAPE, fov_deg=11.4)
    nope = identify(np.zeros((0, 2)), SHAPE, 11.4, stars=stars)
    with pytest.raises(ParameterError, match=r"`frames`\[1\] is not solved"):
        calibrate_camera([frames[0], nope], SHAPE, fov_deg=11.4)
    with pytest.raises(ShapeError, match="`lens`"):
        calibrate_camera(frames, SHAPE, lens=Camera.from_fov(11.4, (100, 200)))


def test_fixed_lens_bad_input(stars):
    xy, ids, R = field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=5)
    lens = Camera.from_fov(FOV, SHAPE)
    with pytest.raises(ParameterError, match="`lens` fixes the camera.*`fov_deg`"):
        track(xy, SHAPE, R, lens=lens, fov_deg=11.4, stars=stars)
    with pytest.raises(ParameterError, match="`k1`"):
        track(xy, SHAPE, R, lens=lens, k1=0.1, stars=stars)
    with pytest.raises(ParameterError, match="`lens` must be"):
        track(xy, SHAPE, R, lens=(5000.0, 0.0), stars=stars)
    with pytest.raises(ShapeError, match="`lens`"):
        identify(xy, SHAPE, None, lens=Camera.from_fov(FOV, (100, 200)), stars=stars)
    with pytest.raises(ParameterError, match="`lens` has a field of view"):
        identify(xy, SHAPE, 13.5, lens=lens, stars=stars)  # 18 % off, beyond the default 12 % tolerance
    with pytest.raises(ParameterError, match="`lens` has a field of view"):
        identify(xy, SHAPE, 12.0, lens=lens, stars=stars, fov_tolerance=0.01)
    # neither `fov_deg` nor `lens`: the field of view is found from the scale-free patterns
    free = identify(xy, SHAPE, None, stars=stars)
    assert free.solved and free.fov_deg == pytest.approx(FOV, rel=2e-4)
    # a consistent nominal FOV is accepted; the fixed lens is kept
    res = identify(xy, SHAPE, 11.4, lens=lens, stars=stars)
    assert res.solved and res.focal_length_px == lens.focal_length_px and res.k1 == 0.0


def test_fixed_camera_must_be_the_attitude_model(stars):
    # the attitude fit models square pixels and the radial term k1 only: other cameras are refused, naming `lens`
    xy, ids, R = field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=5)
    rect = Camera(shape=SHAPE, focal_length_px=(5100.0, 5120.0))
    with pytest.raises(ParameterError, match="`lens` must have square pixels"):
        track(xy, SHAPE, R, lens=rect, stars=stars)
    k2 = Camera.from_fov(FOV, SHAPE, dist_coeffs=[0.05, 0.01, 0.0, 0.0])
    with pytest.raises(ParameterError, match="`lens` may have only the radial distortion term k1"):
        identify(xy, SHAPE, None, lens=k2, stars=stars)
    frames, _ = synthetic_frames(0.05)
    with pytest.raises(ParameterError, match="`lens` may have only"):
        calibrate_camera(frames, SHAPE, lens=k2)
    with pytest.raises(ParameterError, match="`lens` must be a startrack.camera.Camera"):
        fit_camera(frames[0][0], frames[0][1], np.eye(3), {"f": 5100.0})


def test_calibration_lens_is_a_camera():
    frames, _ = synthetic_frames(0.0)
    cal = calibrate_camera(frames, SHAPE, fov_deg=11.4)
    assert isinstance(cal.lens, Camera)
    assert cal.lens.dist_coeffs.tolist() == [cal.lens.k1, 0.0, 0.0, 0.0] and cal.lens.fx == cal.lens.fy
    assert cal.fov_deg == cal.lens.fov_deg(distortion=True) == cal.to_dict()["fov_deg"]
    assert cal.fov_deg == pytest.approx(TRUE_LENS.fov_deg(distortion=True), rel=1e-9)
    # a starting camera as tuples-only frames need: the result does not depend on it beyond the fit's precision
    again = calibrate_camera(frames, SHAPE, lens=Camera.from_fov(11.4, SHAPE))
    assert again.lens.focal_length_px == pytest.approx(cal.lens.focal_length_px, rel=1e-9)
