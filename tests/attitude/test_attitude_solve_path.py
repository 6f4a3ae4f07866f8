"""The solve path's shortcuts give what the long way gives: matching, the frame's half diagonal, the tracking loop."""

from __future__ import annotations

import numpy as np
import pytest
from attitude_util import SHAPE, field
from scipy.spatial.transform import Rotation

from startrack.attitude import reference_stars, track
from startrack.attitude.matching import match_stars
from startrack.camera import Camera


@pytest.fixture(scope="module")
def stars():
    return reference_stars(mag_limit=6.5)


def _match_reference(pred, det, radius):
    """One-to-one matching the long way: every prediction's nearest detection, the closest claim wins."""
    d = np.hypot(pred[:, None, 0] - det[None, :, 0], pred[:, None, 1] - det[None, :, 1])
    near = d.argmin(axis=1)
    dist = d[np.arange(len(pred)), near]
    pairs = {}
    for i in np.argsort(dist, kind="stable"):
        if dist[i] < radius and near[i] not in pairs:
            pairs[near[i]] = i
    return sorted((i, j) for j, i in pairs.items())


@pytest.mark.parametrize("n_pred, n_det", [(40, 30), (5, 400), (60, 400), (150, 150)])  # the last two: tree search
def test_match_stars_against_the_long_way(n_pred, n_det):
    rng = np.random.default_rng(n_pred + n_det)
    det = rng.uniform(0, 1000, (n_det, 2))
    k = min(n_pred // 2, n_det)
    pred = np.vstack([det[:k] + rng.normal(0, 1.0, (k, 2)), rng.uniform(0, 1000, (n_pred - k, 2))])
    for radius in (0.5, 3.0, 40.0):
        pi, dj, dd = match_stars(pred, det, radius)
        assert sorted(zip(pi.tolist(), dj.tolist())) == _match_reference(pred, det, radius)
        assert len(set(dj.tolist())) == len(dj)
        np.testing.assert_allclose(dd, np.hypot(*(pred[pi] - det[dj]).T), rtol=1e-12)


@pytest.mark.parametrize("k1", [0.0, 0.09, -0.3, 2.0])
def test_half_diagonal_cached_and_renewed(k1):
    cam = Camera(shape=SHAPE, focal_length_px=2000.0, principal_point=(520.0, 380.0), dist_coeffs=[k1, 0, 0, 0])
    h, w = SHAPE
    v = cam.pixels_to_vectors([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    want = np.max(np.arccos(v[:, 2]))
    assert cam.half_diagonal() == pytest.approx(want, rel=1e-12)
    assert cam.half_diagonal() == cam.half_diagonal()
    # a changed copy computes its own
    other = cam.replace(focal_length_px=1500.0)
    assert other.half_diagonal() > cam.half_diagonal()
    fresh = Camera(shape=SHAPE, focal_length_px=1500.0, principal_point=(520.0, 380.0), dist_coeffs=[k1, 0, 0, 0])
    assert other.half_diagonal() == fresh.half_diagonal()


def test_half_diagonal_with_full_distortion():
    cam = Camera(shape=SHAPE, focal_length_px=2000.0, dist_coeffs=[0.05, 0.01, 1e-4, -1e-4])
    h, w = SHAPE
    v = cam.pixels_to_vectors([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    assert cam.half_diagonal() == pytest.approx(np.max(np.arccos(v[:, 2])), rel=1e-12)


def test_track_stops_when_the_matches_repeat(stars):
    """Once the same pairs match again the loop ends: more iterations give the identical solution."""
    xy, ids, R = field(stars, 200.0, -35.0, 120.0, noise_px=0.1, n_false=10, rng=3)
    R0 = Rotation.from_rotvec(np.radians([0.02, 0.01, -0.03])).as_matrix() @ R
    few = track(xy, SHAPE, R0, fov_deg=11.4, stars=stars, iterations=4)
    many = track(xy, SHAPE, R0, fov_deg=11.4, stars=stars, iterations=30)
    assert few.solved and many.solved
    np.testing.assert_array_equal(few.rotation, many.rotation)
    assert (few.focal_length_px, few.k1, few.p_false) == (many.focal_length_px, many.k1, many.p_false)
    assert np.all(few.matches["cat_id"] == ids[few.matches["det_index"]])
    # the statistics are those of the last match: its radius is 5 x the RMS residual (1 px at least)
    assert few.n_matches == len(few.matches) >= 10
    ang = np.degrees(np.arccos(np.clip((np.trace(few.rotation @ R.T) - 1) / 2, -1, 1))) * 3600
    assert ang < 5.0
