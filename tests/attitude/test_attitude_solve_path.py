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


# -- the lost-in-space search's shortcuts ---------------------------------------------------------------------------
def test_lookup_by_distinct_keys_is_the_binary_search_of_every_pattern():
    from startrack.attitude.patterns import build_pattern_database

    bright = reference_stars(mag_limit=4.5)
    db = build_pattern_database(bright.vectors, bright.mag, mag_limit=4.5, fov_range=(10.0, 20.0))
    rng = np.random.default_rng(0)
    q = np.concatenate([db.keys[rng.integers(0, len(db), 300)], rng.integers(0, int(db.keys.max()) + 5, 300),
                        db.keys[[0, 0, -1]], [-3, 2**40]])
    # the long way: two binary searches of every query in the full key list
    lo, hi = np.searchsorted(db.keys, q, "left"), np.searchsorted(db.keys, q, "right")
    want = sorted((i, r) for i in range(len(q)) for r in range(lo[i], hi[i]))
    qi, rows = db.lookup(q)
    assert sorted(zip(qi.tolist(), rows.tolist())) == want
    assert np.all(np.diff(db.keys[rows]) >= 0)  # in key order
    e0, e1 = db.lookup(np.zeros(0, dtype=np.int64))
    assert len(e0) == len(e1) == 0


def test_local_probability_threshold_returns_an_upper_bound_or_the_exact_value():
    from startrack.attitude.matching import local_false_match_probability

    rng = np.random.default_rng(1)
    det = rng.uniform([0, 0], [1024, 768], (30, 2))
    pred = np.concatenate([det[:12] + rng.normal(0, 0.3, (12, 2)), rng.uniform([0, 0], [1024, 768], (20, 2))])
    matched = np.concatenate([np.arange(12), np.full(20, -1)])
    fixed = np.zeros(32, dtype=bool)
    fixed[:4] = True
    kw = dict(matched_det=matched, fixed=fixed, area_px=1024 * 768.0, n_trials=50)
    exact = local_false_match_probability(pred, det, 1.5, 70.0, **kw)
    for thr in (1e-12, exact * 0.999, exact, 1e-3, 0.5):
        got = local_false_match_probability(pred, det, 1.5, 70.0, threshold=thr, **kw)
        assert got >= exact * (1 - 1e-12)  # never below the exact value
        assert (got <= thr) == (exact <= thr)  # the same verdict
        if got != exact:
            assert got <= thr


@pytest.mark.parametrize("k1", [0.0, -0.05, 0.1])
def test_predict_stars_projects_as_the_camera_does(stars, k1):
    from startrack.attitude.matching import predict_stars

    cam = Camera.from_fov(11.4, SHAPE).replace(k1=k1, cx=500.3)
    for seed in range(10):
        R = Rotation.random(random_state=seed).as_matrix()
        rows, xy = predict_stars(stars, R, cam, margin=2.0)
        idx = np.flatnonzero(stars.vectors @ R[2] > np.cos(cam.half_diagonal() * 1.02 + 1e-3))
        want = cam.vectors_to_pixels(stars.vectors[idx] @ R.T)
        on = cam.contains(want, 2.0)
        assert np.array_equal(np.sort(rows), idx[on])
        assert np.allclose(xy[np.argsort(rows)], want[on], rtol=0, atol=1e-9)


def test_database_factory_is_called_only_with_enough_detections(stars):
    from startrack.attitude import identify
    from startrack.attitude.patterns import pattern_database
    from startrack.errors import ParameterError

    calls = []

    def factory():
        calls.append(1)
        return pattern_database(stars)

    xy, ids, R = field(stars, 250.0, -30.0, 200.0, noise_px=0.1, n_false=5)
    few = identify(xy[:4], SHAPE, 11.4, stars=stars, database=factory)
    assert not few.solved and "only 4 stars detected" in few.reason and calls == []
    res = identify(xy, SHAPE, 11.4, stars=stars, database=factory)
    assert res.solved and calls == [1]
    with pytest.raises(ParameterError, match="`database`"):
        identify(xy, SHAPE, 11.4, stars=stars, database=lambda: "not a database")
    with pytest.raises(ParameterError, match="outside the pattern database's range"):
        identify(xy, SHAPE, 40.0, stars=stars, database=factory)
    # the default database's range is still checked before the detections are counted
    with pytest.raises(ParameterError, match="`fov_range`"):
        identify(xy[:2], SHAPE, 11.4, stars=stars, fov_range=(20.0, 10.0))


def test_a_field_of_six_stars_with_the_fov_ten_percent_off(stars):
    """Six catalogue stars and no other detection: the first test of the true hypothesis (its scale from one
    chord) fails on the match radius; re-solving with the focal length passes it, as with the true FOV."""
    from startrack.attitude import identify

    bright = reference_stars(mag_limit=5.0)
    rng = np.random.default_rng(7)
    got = 0
    for i in range(400):
        ra, dec, roll = rng.uniform(0, 360), np.degrees(np.arcsin(rng.uniform(-1, 1))), rng.uniform(0, 360)
        xy, ids, R = field(bright, ra, dec, roll, noise_px=0.1, n_false=0, drop=0.0, rng=i)
        if len(xy) != 6:
            continue
        exact = identify(xy, SHAPE, 11.4, stars=stars)
        if not exact.solved:
            continue
        for off in (0.9, 1.1):
            res = identify(xy, SHAPE, 11.4 * off, stars=stars)
            assert res.solved, res.reason
            assert np.degrees(np.arccos(np.clip(res.rotation[2] @ R[2], -1, 1))) * 3600 < 20
        got += 1
        if got == 3:
            break
    assert got == 3


@pytest.mark.parametrize("seed, k1, masked", [(0, 0.0, False), (1, 0.02, False), (2, 0.0, True)])
def test_the_refinement_in_the_search_is_what_track_gives(stars, monkeypatch, seed, k1, masked):
    """The search refines with `track`'s rounds started from its own first match; `track` itself (used for
    options the search does not follow) gives the same solution."""
    import startrack.attitude.identification as ident
    from startrack.attitude import identify

    rng = np.random.default_rng(seed)
    ra, dec, roll = rng.uniform(0, 360), rng.uniform(-60, 60), rng.uniform(0, 360)
    xy, ids, R = field(stars, ra, dec, roll, k1=k1, noise_px=0.1, n_false=5, drop=0.1, rng=seed)
    mask = None
    if masked:
        mask = np.ones(len(xy), dtype=bool)
        mask[::5] = False
    fast = identify(xy, SHAPE, 11.4, stars=stars, fit_mask=mask, iterations=4)
    monkeypatch.setattr(ident, "_TRACK_DEFAULTS", {})  # every option is then one the search leaves to `track`
    slow = identify(xy, SHAPE, 11.4, stars=stars, fit_mask=mask, iterations=4)
    assert fast.solved and slow.solved, (fast.reason, slow.reason)
    assert np.allclose(fast.rotation, slow.rotation, atol=1e-9)
    assert fast.focal_length_px == pytest.approx(slow.focal_length_px, rel=1e-9)
    assert fast.k1 == pytest.approx(slow.k1, abs=1e-9)
    assert fast.n_matches == slow.n_matches and fast.n_predicted == slow.n_predicted
    assert fast.p_false == pytest.approx(slow.p_false, rel=1e-9)
    assert np.array_equal(fast.matches["det_index"], slow.matches["det_index"])
