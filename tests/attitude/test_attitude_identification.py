"""Tracking and lost-in-space identification on synthetic BSC fields; the false-match probability; the result."""

from __future__ import annotations

import json
from math import comb

import numpy as np
import pytest
from attitude_util import FOV, SHAPE, field
from scipy.spatial.transform import Rotation

from startrack.attitude import false_match_probability, identify, predict_catalogue, reference_stars, track
from startrack.errors import ParameterError, ShapeError
from startrack.sky import angular_separation
from startrack.sky.rotations import radecroll_from_matrix
from startrack.units import RAD_PER_ARCSEC


@pytest.fixture(scope="module")
def stars():
    return reference_stars(mag_limit=6.5)


def test_track_from_an_approximate_attitude(stars):
    xy, ids, R = field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=30)
    R0 = Rotation.from_rotvec(np.radians([0.01, -0.01, 0.02])).as_matrix() @ R
    res = track(xy, SHAPE, R0, fov_deg=11.4, stars=stars)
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
        xy, ids, R = field(stars, ra, dec, roll, noise_px=0.2, n_false=25, drop=0.15, rng=seed)
        if (ids >= 0).sum() >= 12:
            break
    res = identify(xy, SHAPE, 11.4, stars=stars)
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
    xy, ids, R = field(stars, 250.0, -30.0, 200.0, noise_px=0.1, n_false=10)
    for fov in (FOV * 0.992, FOV * 1.008):  # 0.8% off, inside the default 1% tolerance
        res = identify(xy, SHAPE, fov, stars=stars)
        assert res.solved, res.reason
        assert res.fov_deg == pytest.approx(FOV, rel=2e-4)


def test_identify_wrong_fov_gives_no_solution(stars):
    xy, ids, R = field(stars, 200.0, 60.0, 10.0, n_false=40)
    for fov in (9.5, 13.5):
        res = identify(xy, SHAPE, fov, stars=stars, n_brightest=9)  # 84 triangles: keeps the test short
        assert not res.solved
        assert "field of view" in res.reason
        assert np.isnan(res.ra_deg)


def test_identify_pure_noise_and_too_few(stars):
    rng = np.random.default_rng(9)
    noise = rng.uniform([0, 0], [1023, 767], (60, 2))
    res = identify(noise, SHAPE, 11.4, stars=stars)
    assert not res.solved and res.rotation is None
    res = identify(noise[:2], SHAPE, 11.4, stars=stars)
    assert not res.solved and "only 2 stars detected" in res.reason
    res = identify(np.zeros((0, 2)), SHAPE, 11.4, stars=stars)
    assert not res.solved and "only 0 stars" in res.reason
    assert res.to_dict()["solved"] is False


def test_identify_bad_parameters(stars):
    xy = np.zeros((5, 2))
    with pytest.raises(ParameterError, match="`fov_deg`"):
        identify(xy, SHAPE, -1.0, stars=stars)
    with pytest.raises(ParameterError, match="`fov_tolerance`"):
        identify(xy, SHAPE, 11.4, fov_tolerance=0.7, stars=stars)
    with pytest.raises(ParameterError, match="`min_matches`"):
        identify(xy, SHAPE, 11.4, min_matches=2, stars=stars)
    with pytest.raises(ParameterError, match="`shape`"):
        identify(xy, (768,), 11.4, stars=stars)
    with pytest.raises(ShapeError, match="`xy`"):
        identify(np.zeros((5, 3)), SHAPE, 11.4, stars=stars)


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
    n, k = 12, 4
    tail = sum(comb(n, j) * p_model**j * (1 - p_model) ** (n - j) for j in range(k, n + 1))
    assert false_match_probability(k + 3, n + 3, n_det, area, r, n_fixed=3) == pytest.approx(tail, rel=1e-9)
    assert false_match_probability(k + 3, n + 3, n_det, area, r, n_fixed=3, n_trials=10) == pytest.approx(
        10 * tail, rel=1e-9)


def test_result_to_dict_is_json(stars):
    xy, ids, R = field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=5)
    res = identify(xy, SHAPE, 11.4, stars=stars)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["solved"] and len(d["matches"]) == res.n_matches
    assert set(d["matches"][0]) >= {"det_index", "cat_id", "dx_px", "dy_px", "residual_arcsec"}
    pred = predict_catalogue(res, stars)
    assert len(pred) == res.n_predicted


def test_result_lens_is_the_fitted_camera(stars):
    xy, ids, R = field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=5, k1=0.05)
    res = identify(xy, SHAPE, 11.4, stars=stars)
    assert res.solved, res.reason
    cam = res.lens
    assert (cam.focal_length_px, cam.k1, cam.principal_point, cam.shape) == (
        res.focal_length_px, res.k1, res.principal_point, SHAPE)
    assert res.camera() == cam and cam.fov_deg(distortion=True) == res.fov_deg
    # the fitted camera reproduces the predicted positions of the matches
    m = res.matches
    pred = cam.vectors_to_pixels(res.ref_vectors @ res.rotation.T)
    assert np.allclose(pred, np.column_stack([m["x_pred"], m["y_pred"]]), atol=1e-9)
    nope = identify(np.zeros((0, 2)), SHAPE, 11.4, stars=stars)
    assert nope.lens is None and nope.camera() is None


def test_track_search_record_sets_the_trial_factor(stars):
    import time

    from startrack.attitude.tracking import SearchRecord

    xy, ids, R = field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=30)
    one = track(xy, SHAPE, R, fov_deg=11.4, stars=stars)
    many = track(xy, SHAPE, R, fov_deg=11.4, stars=stars, search=SearchRecord(n_trials=1000, n_hypotheses=77))
    assert one.solved and many.solved and one.n_hypotheses == 0 and many.n_hypotheses == 77
    assert one.n_matches == many.n_matches and np.array_equal(one.rotation, many.rotation)
    assert 0 < one.p_false < 1e-6 and many.p_false == pytest.approx(1000 * one.p_false, rel=1e-12)
    # three matches true by construction (a triangle hypothesis) carry no evidence: a larger probability
    fixed = track(xy, SHAPE, R, fov_deg=11.4, stars=stars, search=SearchRecord(n_fixed=3))
    assert fixed.n_matches == one.n_matches and fixed.p_false > one.p_false
    late = track(xy, SHAPE, R, fov_deg=11.4, stars=stars, search=SearchRecord(t0=time.perf_counter() - 100.0))
    assert 100.0 < late.time_s < 200.0 and one.time_s < 100.0


def test_a_correct_match_too_noisy_for_max_rms_says_so(stars):
    # centroids 0.5 px noisy per axis (RMS about 0.7 px): the true attitude is found and matched, but its RMS residual
    # is above `max_rms_px`; the reason names that test, not "too few stars or a wrong field of view"
    xy, _, _ = field(stars, 84.0, -5.0, 30.0, noise_px=0.5, n_false=0, drop=0.0, rng=3)
    res = identify(xy, SHAPE, FOV, stars=stars, max_rms_px=0.3)
    assert not res
    assert "rejected for its RMS residual" in res.reason and "max_rms_px" in res.reason
    assert "wrong field of view" not in res.reason
    assert identify(xy, SHAPE, FOV, stars=stars)  # the default bound (match radius / 3 = 1 px) accepts it
