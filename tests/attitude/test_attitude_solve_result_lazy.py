"""The solve's cheaper paths give what the direct computations give: a SolveResult's fields computed on access,
matching at a smaller radius, the camera fit's convergence test."""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest
from attitude_util import SHAPE, field
from scipy.spatial.transform import Rotation

from startrack.attitude import SolveResult, fit_camera, identify, match_stars, reference_stars
from startrack.camera import Camera
from startrack.sky import angular_separation
from startrack.sky.rotations import radecroll_from_matrix
from startrack.units import RAD_PER_ARCSEC


@pytest.fixture(scope="module")
def stars():
    return reference_stars(mag_limit=6.5)


@pytest.fixture(scope="module")
def solved(stars):
    xy, _, _ = field(stars, 83.0, -5.0, 30.0, k1=0.05, noise_px=0.1, n_false=5)
    res = identify(xy, SHAPE, 11.4, stars=stars)
    assert res.solved, res.reason
    return res, xy


def test_fields_computed_on_access_equal_the_direct_computations(solved):
    res, xy = solved
    lens = res.lens
    m = res.matches
    assert res.fov_deg == lens.fov_deg(distortion=True)
    assert (res.ra_deg, res.dec_deg, res.roll_deg) == radecroll_from_matrix(res.rotation)
    # the residual angles from the detections through the fitted lens and the catalogue vectors through R
    v_det = lens.pixels_to_vectors(np.column_stack([m["x"], m["y"]]))
    ang = angular_separation(v_det, res.ref_vectors @ res.rotation.T) / RAD_PER_ARCSEC
    assert np.allclose(m["residual_arcsec"], ang, rtol=1e-12, atol=1e-9)
    inl = np.asarray(m["inlier"], dtype=bool)
    assert res.rms_arcsec == pytest.approx(float(np.sqrt(np.mean(ang[inl] ** 2))), rel=1e-12)
    assert np.array_equal(m["x"] - m["dx_px"], m["x_pred"])
    assert np.array_equal(xy[m["det_index"], 0], m["x"])


def test_a_result_pickles_copies_and_replaces_with_its_values(solved, stars):
    xy = solved[1]
    fresh = identify(xy, SHAPE, 11.4, stars=stars)  # nothing read yet
    for other in (pickle.loads(pickle.dumps(fresh)), copy.deepcopy(fresh), dataclasses.replace(fresh, reason="x")):
        for name in ("ra_deg", "dec_deg", "roll_deg", "fov_deg", "rms_arcsec"):
            assert getattr(other, name) == getattr(solved[0], name), name
        assert np.array_equal(other.matches["residual_arcsec"], solved[0].matches["residual_arcsec"])
    d = fresh.to_dict()
    assert d["fov_deg"] == solved[0].fov_deg and len(d["matches"]) == len(solved[0].matches)


def test_an_unsolved_result_has_its_defaults():
    r = SolveResult(False, "no")
    assert np.isnan(r.fov_deg) and np.isnan(r.ra_deg) and np.isnan(r.rms_arcsec)
    assert len(r.matches) == 0 and r.matches is not SolveResult(False, "no").matches
    r2 = SolveResult(True, "solved", fov_deg=12.5)
    assert r2.fov_deg == 12.5
    r2.fov_deg = 13.0
    assert r2.fov_deg == 13.0 and dataclasses.asdict(r2)["fov_deg"] == 13.0


@pytest.mark.parametrize("n_pred, n_det", [(40, 30), (400, 300)])  # all pairs compared; the tree
def test_matching_at_a_smaller_radius_keeps_the_closer_pairs(n_pred, n_det):
    rng = np.random.default_rng(5)
    det = rng.uniform(0, 200, (n_det, 2))
    pred = np.concatenate([det[: n_pred // 2] + rng.normal(0, 1.5, (n_pred // 2, 2)),
                           rng.uniform(0, 200, (n_pred - n_pred // 2, 2))])
    pi, dj, d = match_stars(pred, det, 6.0)
    assert len(np.unique(dj)) == len(dj)
    for r in (0.7, 2.0, 4.5):
        pi_r, dj_r, d_r = match_stars(pred, det, r)
        near = d < r
        assert np.array_equal(pi_r, pi[near]) and np.array_equal(dj_r, dj[near]) and np.array_equal(d_r, d[near])
    # and a brute-force reference of the rule: each prediction's nearest detection, each detection's nearest
    # such prediction
    D = np.hypot(*(pred[:, None, :] - det[None, :, :]).transpose(2, 0, 1))
    j = D.argmin(axis=1)
    ref = {(i, j[i]) for i in range(n_pred) if D[i, j[i]] < 6.0
           and D[i, j[i]] == min(D[k, j[i]] for k in range(n_pred) if j[k] == j[i] and D[k, j[k]] < 6.0)}
    assert set(zip(pi.tolist(), dj.tolist())) == ref


def test_the_fit_stops_at_the_minimum_from_a_close_and_from_a_poor_start(stars):
    xy, ids, R = field(stars, 150.0, 40.0, 10.0, k1=0.05, noise_px=0.1, n_false=0, drop=0.0)
    ok = ids >= 0
    row_of = {int(i): k for k, i in enumerate(stars.ids)}
    ref = stars.vectors[[row_of[int(i)] for i in ids[ok]]]
    lens = Camera.from_fov(11.4, SHAPE)
    close = Rotation.from_rotvec(np.radians([2e-4, -1e-4, 3e-4])).as_matrix() @ R
    poor = Rotation.from_rotvec(np.radians([0.05, -0.05, 0.1])).as_matrix() @ R
    R1, l1, _, r1 = fit_camera(xy[ok], ref, close, lens, clip=np.inf)
    R2, l2, _, r2 = fit_camera(xy[ok], ref, poor, lens.replace(focal_length_px=lens.focal_length_px * 1.03),
                               clip=np.inf)
    # the same minimum: attitude within 1e-4 arcsec, focal length within 1e-7 relative
    assert angular_separation(R1[2], R2[2]) / RAD_PER_ARCSEC < 1e-4
    assert angular_separation(R1[0], R2[0]) / RAD_PER_ARCSEC < 1e-4
    assert l1.focal_length_px == pytest.approx(l2.focal_length_px, rel=1e-7)
    assert l1.k1 == pytest.approx(l2.k1, abs=1e-6)
    # at the noise (0.1 px per axis, a few stars for 5 parameters): a wrong minimum leaves pixel-sized residuals
    assert np.sqrt(np.mean(r1**2)) < 0.15
