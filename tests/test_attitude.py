"""Wahba, the lens model, the camera fit, tracking and lost-in-space identification on synthetic fields."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from startrack.attitude import core as A
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError, SolveError
from startrack.sky.catalog import angular_separation
from startrack.sky.rotations import attitude_matrix, radecroll_from_matrix
from startrack.units import RAD_PER_ARCSEC

SHAPE = (768, 1024)
FOV = 11.425


@pytest.fixture(scope="module")
def stars():
    return A.reference_stars(mag_limit=6.5)


def _field(stars, ra, dec, roll, *, fov=FOV, k1=0.0, noise_px=0.1, n_false=20, drop=0.1, rng=0, shape=SHAPE):
    """Detections of a catalogue field: projected, noisy, some missing, false stars added, bright first."""
    rng = np.random.default_rng(rng)
    R = attitude_matrix(ra, dec, roll)
    lens = A.Lens.from_fov(fov, shape).replace(k1=k1)
    rows, xy = A._predict(stars, R, lens)
    keep = rng.random(len(rows)) >= drop
    rows, xy = rows[keep], xy[keep] + rng.normal(0, noise_px, (keep.sum(), 2))
    mag = stars.mag[rows]
    false_xy = rng.uniform([0, 0], [shape[1] - 1, shape[0] - 1], (n_false, 2))
    false_mag = rng.uniform(4.0, 9.0, n_false)  # false stars mixed among the bright ones too
    allxy = np.concatenate([xy, false_xy])
    allmag = np.concatenate([mag, false_mag])
    ids = np.concatenate([stars.ids[rows], -np.ones(n_false, np.int64)])
    order = np.argsort(allmag)
    return allxy[order], ids[order], R


# -- Wahba -------------------------------------------------------------------------------
def test_wahba_recovers_rotation_exactly():
    rng = np.random.default_rng(1)
    R = Rotation.random(random_state=rng).as_matrix()
    ref = rng.normal(size=(10, 3))
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    body = ref @ R.T
    got = A.wahba(body, ref)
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

    best = A.wahba(body, ref, w)
    L = loss(best)
    for _ in range(200):
        d = Rotation.from_rotvec(rng.normal(0, 2e-3, 3)).as_matrix()
        assert loss(d @ best) >= L - 1e-15
    # weights matter: a different weighting gives a different optimum
    assert not np.allclose(A.wahba(body, ref), best, atol=1e-9)


def test_wahba_two_vectors_and_bad_input():
    R = attitude_matrix(30.0, -20.0, 100.0)
    ref = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    assert np.allclose(A.wahba(ref @ R.T, ref), R, atol=1e-12)
    with pytest.raises(SolveError, match="at least 2"):
        A.wahba(ref[:1] @ R.T, ref[:1])
    with pytest.raises(SolveError, match="parallel"):
        A.wahba(np.array([[1.0, 0, 0], [1.0, 0, 0]]), np.array([[0, 1.0, 0], [0, 1.0, 0]]))
    with pytest.raises(ShapeError, match="`body`"):
        A.wahba(np.zeros((3, 2)), ref)
    with pytest.raises(ShapeError, match="`weights`"):
        A.wahba(ref, ref, weights=[1.0])
    with pytest.raises(ParameterError, match="`weights`"):
        A.wahba(ref, ref, weights=[1.0, -1.0])


def test_solve_attitude_rejects_outliers():
    rng = np.random.default_rng(4)
    R = Rotation.random(random_state=rng).as_matrix()
    ref = rng.normal(size=(20, 3))
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    body = ref @ R.T + rng.normal(0, 1e-5, (20, 3))
    body[[3, 11]] += 0.01  # two gross mismatches
    body /= np.linalg.norm(body, axis=1, keepdims=True)
    got, inl, res = A.solve_attitude(body, ref)
    assert not inl[3] and not inl[11] and inl.sum() == 18
    err = np.degrees(np.arccos((np.trace(got @ R.T) - 1) / 2)) * 3600
    assert err < 5.0  # arcsec; 1e-5 rad noise on 18 stars


# -- lens model --------------------------------------------------------------------------
def test_lens_matches_opencv_camera_and_round_trips():
    lens = A.Lens.from_fov(FOV, SHAPE).replace(k1=0.08)
    cam = lens.camera()
    rng = np.random.default_rng(5)
    xy = rng.uniform([-0.5, -0.5], [1023.5, 767.5], (200, 2))
    v = lens.unproject(xy)
    assert np.allclose(lens.project(v), xy, atol=1e-9)
    assert np.allclose(cam.vectors_to_pixels(v), xy, atol=1e-6)  # OpenCV with dist_coeffs (k1, 0, 0, 0)
    assert np.allclose(cam.pixels_to_vectors(xy), v, atol=1e-9)
    # no distortion: the FOV is the pinhole one
    assert A.Lens.from_fov(FOV, SHAPE).fov_deg() == pytest.approx(FOV, rel=1e-12)
    assert Camera.from_fov(FOV, SHAPE).fx == pytest.approx(A.Lens.from_fov(FOV, SHAPE).focal_length_px)


def test_fov_with_distortion_is_the_true_edge_to_edge_angle():
    lens = A.Lens.from_fov(FOV, SHAPE).replace(k1=0.1)
    edges = np.array([[-0.5, lens.cy], [SHAPE[1] - 0.5, lens.cy]])
    v = lens.camera().pixels_to_vectors(edges)
    assert lens.fov_deg() == pytest.approx(np.degrees(np.arccos(v[0] @ v[1])), rel=1e-9)
    assert lens.fov_deg() < FOV  # barrel-free positive k1 pushes the edge out: less sky on the frame


# -- fit, tracking -------------------------------------------------------------------------
def test_fit_camera_recovers_focal_length_and_k1(stars):
    R = attitude_matrix(150.0, 40.0, 20.0)
    true = A.Lens.from_fov(FOV, SHAPE).replace(k1=0.05)
    rows, xy = A._predict(stars, R, true)
    assert len(rows) >= 10
    start = A.Lens.from_fov(11.4, SHAPE)
    R0 = Rotation.from_rotvec([2e-4, -1e-4, 3e-4]).as_matrix() @ R
    R1, lens, inl, res = A.fit_camera(xy, stars.vectors[rows], R0, start, clip=np.inf)
    assert np.abs(res).max() < 1e-6
    assert lens.focal_length_px == pytest.approx(true.focal_length_px, rel=1e-8)
    assert lens.k1 == pytest.approx(0.05, abs=1e-6)
    assert np.allclose(R1, R, atol=1e-10)


def test_track_from_an_approximate_attitude(stars):
    xy, ids, R = _field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=30)
    R0 = Rotation.from_rotvec(np.radians([0.01, -0.01, 0.02])).as_matrix() @ R
    res = A.track(xy, SHAPE, R0, fov_deg=11.4, stars=stars)
    assert res.solved, res.reason
    got_ids = res.matches["cat_id"]
    assert np.all(got_ids == ids[res.matches["det_index"]])
    assert res.fov_deg == pytest.approx(FOV, rel=2e-4)
    ang = np.degrees(np.arccos(np.clip((np.trace(res.rotation @ R.T) - 1) / 2, -1, 1))) * 3600
    assert ang < 10.0
    assert res.rms_px[0] == pytest.approx(0.05, rel=0.5)


# -- lost in space -----------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identify_random_fields(stars, seed):
    rng = np.random.default_rng(100 + seed)
    for _ in range(20):  # a random pointing with enough catalogue stars
        ra, dec, roll = rng.uniform(0, 360), np.degrees(np.arcsin(rng.uniform(-1, 1))), rng.uniform(0, 360)
        xy, ids, R = _field(stars, ra, dec, roll, noise_px=0.2, n_false=25, drop=0.15, rng=seed)
        if (ids >= 0).sum() >= 12:
            break
    res = A.identify(xy, SHAPE, 11.4, stars=stars)
    assert res.solved, res.reason
    m = res.matches
    assert np.all(m["cat_id"][m["inlier"]] == ids[m["det_index"][m["inlier"]]])
    ra2, dec2, roll2 = radecroll_from_matrix(R)
    b = angular_separation(res.rotation[2], R[2]) / RAD_PER_ARCSEC
    assert b < 20.0
    assert abs((res.roll_deg - roll2 + 180) % 360 - 180) < 0.05
    assert res.fov_deg == pytest.approx(FOV, rel=1e-3)
    assert res.p_false < 1e-6


def test_identify_tolerates_a_fov_error_within_the_tolerance(stars):
    xy, ids, R = _field(stars, 250.0, -30.0, 200.0, noise_px=0.1, n_false=10)
    for fov in (FOV * 0.992, FOV * 1.008):  # 0.8% off, inside the default 1% tolerance
        res = A.identify(xy, SHAPE, fov, stars=stars)
        assert res.solved, res.reason
        assert res.fov_deg == pytest.approx(FOV, rel=2e-4)


def test_identify_wrong_fov_gives_no_solution(stars):
    xy, ids, R = _field(stars, 200.0, 60.0, 10.0, n_false=40)
    for fov in (9.5, 13.5):
        res = A.identify(xy, SHAPE, fov, stars=stars, n_brightest=9)  # 84 triangles: keeps the test short
        assert not res.solved
        assert "field of view" in res.reason
        assert np.isnan(res.ra_deg)


def test_identify_pure_noise_and_too_few(stars):
    rng = np.random.default_rng(9)
    noise = rng.uniform([0, 0], [1023, 767], (60, 2))
    res = A.identify(noise, SHAPE, 11.4, stars=stars)
    assert not res.solved and res.rotation is None
    res = A.identify(noise[:2], SHAPE, 11.4, stars=stars)
    assert not res.solved and "only 2 stars detected" in res.reason
    res = A.identify(np.zeros((0, 2)), SHAPE, 11.4, stars=stars)
    assert not res.solved and "only 0 stars" in res.reason
    assert res.to_dict()["solved"] is False


def test_identify_bad_parameters(stars):
    xy = np.zeros((5, 2))
    with pytest.raises(ParameterError, match="`fov_deg`"):
        A.identify(xy, SHAPE, -1.0, stars=stars)
    with pytest.raises(ParameterError, match="`fov_tolerance`"):
        A.identify(xy, SHAPE, 11.4, fov_tolerance=0.7, stars=stars)
    with pytest.raises(ParameterError, match="`min_matches`"):
        A.identify(xy, SHAPE, 11.4, min_matches=2, stars=stars)
    with pytest.raises(ParameterError, match="`shape`"):
        A.identify(xy, (768,), 11.4, stars=stars)
    with pytest.raises(ShapeError, match="`xy`"):
        A.identify(np.zeros((5, 3)), SHAPE, 11.4, stars=stars)


def test_false_match_probability_against_simulation():
    # chance of a predicted star having a detection within r: 1 - exp(-rho pi r^2)
    rng = np.random.default_rng(11)
    n_det, r, area = 150, 3.0, 1024 * 768
    hits = 0
    trials = 400
    for _ in range(trials):
        det = rng.uniform([0, 0], [1024, 768], (n_det, 2))
        p = rng.uniform([50, 50], [974, 718], (20, 2))
        d = np.min(np.hypot(*(p[:, None, :] - det[None]).transpose(2, 0, 1)), axis=1)
        hits += int(np.sum(d <= r))
    p_emp = hits / (trials * 20)
    p_model = -np.expm1(-n_det / area * np.pi * r * r)
    assert p_emp == pytest.approx(p_model, rel=0.1)
    # binomial tail, direct sum
    from math import comb

    n, k = 12, 4
    tail = sum(comb(n, j) * p_model**j * (1 - p_model) ** (n - j) for j in range(k, n + 1))
    assert A.false_match_probability(k + 3, n + 3, n_det, area, r, n_fixed=3) == pytest.approx(tail, rel=1e-9)
    assert A.false_match_probability(k + 3, n + 3, n_det, area, r, n_fixed=3, n_trials=10) == pytest.approx(
        10 * tail, rel=1e-9)


def test_result_to_dict_is_json(stars):
    import json

    xy, ids, R = _field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=5)
    res = A.identify(xy, SHAPE, 11.4, stars=stars)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["solved"] and len(d["matches"]) == res.n_matches
    assert set(d["matches"][0]) >= {"det_index", "cat_id", "dx_px", "dy_px", "residual_arcsec"}
    pred = A.predict_catalogue(res, stars)
    assert len(pred) == res.n_predicted


# -- joint camera calibration ----------------------------------------------------------------
TRUE_LENS = A.Lens(5100.0, 0.09, 518.0, 389.5, SHAPE)  # principal point (+6.5, +6) px from the centre
POINTINGS = [(30.0, 40.0, 10.0), (120.0, -20.0, 200.0), (250.0, 65.0, 80.0), (330.0, 5.0, 300.0)]


def _synthetic_frames(noise_px, n_stars=30, rng=0, lens=TRUE_LENS, pointings=POINTINGS):
    """Directly projected synthetic stars: uniform on the frame, true vectors through `lens`, noisy pixels."""
    rng = np.random.default_rng(rng)
    out, Rs = [], []
    for ra, dec, roll in pointings:
        R = attitude_matrix(ra, dec, roll)
        xy = rng.uniform([5.0, 5.0], [SHAPE[1] - 6.0, SHAPE[0] - 6.0], (n_stars, 2))
        ref = lens.unproject(xy) @ R  # ICRS directions of those pixels
        out.append((xy + rng.normal(0, noise_px, xy.shape), ref))
        Rs.append(R)
    return out, Rs


def test_calibrate_camera_noise_free_is_exact():
    frames, Rs = _synthetic_frames(0.0)
    cal = A.calibrate_camera(frames, SHAPE, fov_deg=11.4)  # start: 0.2% off in FOV, k1 0, pp at the centre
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
        frames, _ = _synthetic_frames(noise, rng=seed)
        cal = A.calibrate_camera(frames, SHAPE, fov_deg=11.4, clip=np.inf)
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
    frames, Rs = _synthetic_frames(0.05, rng=3)
    xy, ref = frames[1]
    xy = xy.copy()
    xy[[4, 17]] += [3.0, -2.5]  # two mismatches
    frames[1] = (xy, ref)
    cal = A.calibrate_camera(frames, SHAPE, fov_deg=11.4)
    assert not cal.inliers[1][4] and not cal.inliers[1][17] and cal.inliers[1].sum() == 28
    assert all(k.all() for j, k in enumerate(cal.inliers) if j != 1)
    assert abs(cal.lens.cx - 518.0) < 4 * cal.sigma["cx"]
    # principal point held at the centre: 2 fewer parameters, a worse fit of this off-centre lens
    fixed = A.calibrate_camera(frames, SHAPE, fov_deg=11.4, fit_principal_point=False)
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
        rows, xy = A._predict(stars, R, TRUE_LENS)
        if len(rows) < 18:
            continue
        xy = xy + rng.normal(0, 0.05, xy.shape)
        xy = xy[np.argsort(stars.mag[rows])]
        res = A.identify(xy, SHAPE, 11.4, stars=stars)
        assert res.solved, res.reason
        results.append(res)
        truths.append(R)
        fields.append(xy)
    cal = A.calibrate_camera(results)
    assert res.ref_vectors.shape == (res.n_matches, 3)
    for key, true in (("focal_length_px", 5100.0), ("k1", 0.09), ("cx", 518.0), ("cy", 389.5)):
        got = cal.lens.focal_length_px if key == "focal_length_px" else getattr(cal.lens, key)
        assert abs(got - true) < 4 * cal.sigma[key], (key, got, true, cal.sigma[key])
    for R, Rt, s in zip(cal.rotations, truths, cal.attitude_sigma_arcsec):
        err = Rotation.from_matrix(R @ Rt.T).as_rotvec() / RAD_PER_ARCSEC
        assert np.all(np.abs(err) < 4 * s + 0.5), (err, s)
    # the calibrated camera, fixed: lost in space and tracking fit the attitude only
    for xy, Rt in zip(fields, truths):
        again = A.identify(xy, SHAPE, None, lens=cal.lens, stars=stars)
        assert again.solved, again.reason
        assert again.focal_length_px == cal.lens.focal_length_px and again.k1 == cal.lens.k1
        assert again.principal_point == (cal.lens.cx, cal.lens.cy)
        assert angular_separation(again.rotation[2], Rt[2]) / RAD_PER_ARCSEC < 4 * 40.0  # pp error of ~1-3 px
        tr = A.track(xy, SHAPE, again.rotation, lens=cal.lens, stars=stars)
        assert tr.solved and tr.focal_length_px == cal.lens.focal_length_px


def test_calibrate_camera_bad_input(stars):
    frames, _ = _synthetic_frames(0.05)
    with pytest.raises(ParameterError, match="`frames`.*at least 2"):
        A.calibrate_camera(frames[:1], SHAPE, fov_deg=11.4)
    with pytest.raises(ParameterError, match="`frames`.*at least 2"):
        A.calibrate_camera([], SHAPE, fov_deg=11.4)
    short = [frames[0], (frames[1][0][:4], frames[1][1][:4])]
    with pytest.raises(ParameterError, match=r"`frames`\[1\] has 4 matched stars.*`min_stars`=5"):
        A.calibrate_camera(short, SHAPE, fov_deg=11.4)
    with pytest.raises(ParameterError, match="`min_stars`"):
        A.calibrate_camera(frames, SHAPE, fov_deg=11.4, min_stars=2)
    with pytest.raises(ParameterError, match="`lens` or `fov_deg`"):
        A.calibrate_camera(frames, SHAPE)
    with pytest.raises(ParameterError, match="`shape`"):
        A.calibrate_camera(frames, fov_deg=11.4)
    with pytest.raises(ShapeError, match=r"`frames`\[0\]"):
        A.calibrate_camera([(frames[0][0], frames[0][1][:5]), frames[1]], SHAPE, fov_deg=11.4)
    with pytest.raises(ParameterError, match=r"`frames`\[0\]"):
        A.calibrate_camera(["frame.tiff", frames[1]], SHAPE, fov_deg=11.4)
    nope = A.identify(np.zeros((0, 2)), SHAPE, 11.4, stars=stars)
    with pytest.raises(ParameterError, match=r"`frames`\[1\] is not solved"):
        A.calibrate_camera([frames[0], nope], SHAPE, fov_deg=11.4)
    with pytest.raises(ShapeError, match="`lens`"):
        A.calibrate_camera(frames, SHAPE, lens=A.Lens.from_fov(11.4, (100, 200)))


def test_fixed_lens_bad_input(stars):
    xy, ids, R = _field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=5)
    lens = A.Lens.from_fov(FOV, SHAPE)
    with pytest.raises(ParameterError, match="`lens` fixes the camera.*`fov_deg`"):
        A.track(xy, SHAPE, R, lens=lens, fov_deg=11.4, stars=stars)
    with pytest.raises(ParameterError, match="`k1`"):
        A.track(xy, SHAPE, R, lens=lens, k1=0.1, stars=stars)
    with pytest.raises(ParameterError, match="`lens` must be"):
        A.track(xy, SHAPE, R, lens=(5000.0, 0.0), stars=stars)
    with pytest.raises(ShapeError, match="`lens`"):
        A.identify(xy, SHAPE, None, lens=A.Lens.from_fov(FOV, (100, 200)), stars=stars)
    with pytest.raises(ParameterError, match="`lens` has a field of view"):
        A.identify(xy, SHAPE, 12.0, lens=lens, stars=stars)
    with pytest.raises(ParameterError, match="`fov_deg`.*`lens`"):
        A.identify(xy, SHAPE, None, stars=stars)
    # a consistent nominal FOV is accepted; the fixed lens is kept
    res = A.identify(xy, SHAPE, 11.4, lens=lens, stars=stars)
    assert res.solved and res.focal_length_px == lens.focal_length_px and res.k1 == 0.0
