"""The pattern database (build, cache, integrity) and what it gives identify: tolerant and unknown field of view,
time budget, verification that a cluster cannot fool, close doubles, bad input."""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from math import comb

import numpy as np
import pytest
from attitude_util import FOV, SHAPE, field
from scipy.spatial.transform import Rotation

from startrack.attitude import (
    PatternDatabase,
    build_pattern_database,
    false_match_probability,
    identify,
    local_false_match_probability,
    pattern_database,
    reference_stars,
    track,
)
from startrack.attitude.matching import binomial_tail, predict_stars
from startrack.attitude.patterns import (
    cached_pattern_files,
    clear_pattern_cache,
    edge_ratios,
    pattern_cache_dir,
    pattern_keys,
)
from startrack.camera import Camera
from startrack.cli import main
from startrack.errors import CatalogError, ParameterError
from startrack.sky import angular_separation
from startrack.sky.rotations import attitude_matrix
from startrack.units import RAD_PER_ARCSEC

SMALL = dict(fov_range=(10.0, 14.0))  # with V <= 4.5: a database of a few thousand patterns, built in well under 1 s


@pytest.fixture(scope="module")
def stars():
    return reference_stars(mag_limit=6.5)


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("STARTRACK_CACHE_DIR", str(tmp_path / "cache"))
    clear_pattern_cache()
    yield tmp_path / "cache" / "patterns"
    clear_pattern_cache()


def _boresight_error_arcsec(res, R):
    return angular_separation(res.rotation[2], R[2]) / RAD_PER_ARCSEC


# -- the database ---------------------------------------------------------------------------
def test_keys_are_the_quantised_edge_ratios_and_lookup_finds_them():
    bright = reference_stars(mag_limit=4.5)
    db = build_pattern_database(bright.vectors, bright.mag, mag_limit=4.5, **SMALL)
    assert len(db) > 1000 and np.all(np.diff(db.keys) >= 0)
    v = bright.vectors[db.patterns]
    # edges by brute force: the six chords, sorted, over the longest
    e = np.sort([[np.linalg.norm(p[i] - p[j]) for i, j in itertools.combinations(range(4), 2)] for p in v], axis=1)
    r, longest = edge_ratios(v)
    assert np.allclose(r, e[:, :5] / e[:, 5:], atol=1e-12) and np.allclose(longest, e[:, 5], atol=1e-12)
    assert np.array_equal(db.keys, pattern_keys(r, db.bin_width))
    assert np.allclose(db.longest, e[:, 5], rtol=1e-6)
    qi, rows = db.lookup(db.keys[[0, 17, -1]])
    assert {0, 17, len(db) - 1} <= set(rows.tolist())
    assert np.all(db.keys[rows] == db.keys[[0, 17, -1]][qi])
    # every 4 of the 8 brightest stars of a field smaller than the largest field diameter is a pattern
    centre = bright.vectors[np.argmin(bright.mag)]
    near = np.flatnonzero(angular_separation(bright.vectors, centre) < np.radians(3.0))
    top = near[np.argsort(bright.mag[near])[:8]]
    have = {tuple(p) for p in np.sort(db.patterns, axis=1).tolist()}
    assert all(tuple(sorted(c)) in have for c in itertools.combinations(top.tolist(), 4))


def test_cache_round_trip_and_epoch_independence(cache):
    a = reference_stars(mag_limit=4.5)
    b = reference_stars(mag_limit=4.5, epoch=2019.57)
    assert a.catalog_key == b.catalog_key and not np.array_equal(a.vectors, b.vectors)
    db = pattern_database(a, **SMALL)
    assert db.path is not None and db.path.parent == cache and db.path.exists()
    assert pattern_database(b, **SMALL) is db  # the epoch is not part of the key
    clear_pattern_cache()
    assert cached_pattern_files() == []
    db = pattern_database(a, **SMALL)
    clear_pattern_cache(disk=False)  # forget the in-memory copy: the next call reads the file
    again = pattern_database(b, **SMALL)
    assert again is not db and again.path == db.path
    assert np.array_equal(again.keys, db.keys) and np.array_equal(again.patterns, db.patterns)
    assert again.checksum() == db.checksum() == again.meta["sha256"]
    assert pattern_cache_dir() == cache


def test_damaged_or_foreign_files_are_detected_and_rebuilt(cache):
    a = reference_stars(mag_limit=4.5)
    db = pattern_database(a, **SMALL)
    path, good = db.path, db.path.read_bytes()
    # truncated
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(CatalogError, match="unreadable"):
        PatternDatabase.load(path)
    clear_pattern_cache(disk=False)
    with pytest.warns(UserWarning, match="rebuilding"):
        rebuilt = pattern_database(a, **SMALL)
    assert np.array_equal(rebuilt.keys, db.keys) and PatternDatabase.load(path).checksum() == db.checksum()
    # altered content, metadata kept: the checksum tells
    bad = PatternDatabase(db.keys.copy(), db.patterns.copy(), db.longest.copy(), db.meta)
    bad.patterns[0, 0] = (bad.patterns[0, 0] + 1) % 10
    raw = bad.to_bytes()
    import io
    import json

    z = dict(np.load(io.BytesIO(raw)))
    z["meta"] = np.array(json.dumps(db.meta | {"sha256": db.checksum()}, sort_keys=True))
    buf = io.BytesIO()
    np.savez(buf, **z)
    path.write_bytes(buf.getvalue())
    with pytest.raises(CatalogError, match="checksum"):
        PatternDatabase.load(path)
    # built for other settings
    path.write_bytes(good)
    with pytest.raises(CatalogError, match="fov_range"):
        PatternDatabase.load(path, expect={"fov_range": [5.0, 30.0]})
    with pytest.raises(CatalogError, match="does not exist"):
        PatternDatabase.load(cache / "nothing.npz")
    # the CLI reports a damaged file and does not use it
    path.write_bytes(b"not a database")
    assert main(["database", "info"]) == 0


def test_unwritable_cache_falls_back_to_memory(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv("STARTRACK_CACHE_DIR", str(blocker / "cache"))  # a folder below a file cannot exist
    clear_pattern_cache()
    a = reference_stars(mag_limit=4.5)
    with pytest.warns(UserWarning, match="cannot write the pattern database cache"):
        db = pattern_database(a, **SMALL)
    assert len(db) > 1000 and db.path is None
    clear_pattern_cache()


def test_database_cli(cache, capsys):
    assert main(["database", "build", "--mag-limit", "4.5", "--fov-range", "10", "14", "--json"]) == 0
    out = capsys.readouterr().out
    assert '"patterns"' in out and str(cache) in out
    assert main(["database", "info"]) == 0
    assert "V <= 4.5" in capsys.readouterr().out
    assert main(["database", "clear"]) == 0
    assert "deleted 1" in capsys.readouterr().out and cached_pattern_files() == []
    assert main(["database", "build", "--fov-range", "30", "10"]) == 2  # a bad range: an error, exit code 2


def test_bad_database_parameters():
    a = reference_stars(mag_limit=4.5)
    with pytest.raises(ParameterError, match="`fov_range`"):
        build_pattern_database(a.vectors, a.mag, fov_range=(20.0, 10.0))
    with pytest.raises(ParameterError, match="`fov_range`"):
        build_pattern_database(a.vectors, a.mag, fov_range=(np.nan, 10.0))
    with pytest.raises(ParameterError, match="`stars_per_field`"):
        build_pattern_database(a.vectors, a.mag, stars_per_field=3)
    with pytest.raises(ParameterError, match="`bin_width`"):
        build_pattern_database(a.vectors, a.mag, bin_width=0.5)


# -- identification through it -----------------------------------------------------------
def test_fov_ten_percent_off_and_unknown(stars):
    xy, ids, R = field(stars, 250.0, -30.0, 200.0, noise_px=0.1, n_false=5)
    for fov in (FOV * 0.9, FOV * 1.1, None):
        res = identify(xy, SHAPE, fov, stars=stars)
        assert res.solved, (fov, res.reason)
        assert _boresight_error_arcsec(res, R) < 20.0
        assert res.fov_deg == pytest.approx(FOV, rel=2e-4)
        m = res.matches
        assert np.all(m["cat_id"][m["inlier"]] == ids[m["det_index"][m["inlier"]]])


def test_unknown_fov_at_other_scales(stars):
    for fov, shape in ((8.0, (600, 800)), (20.0, SHAPE)):
        for seed in range(20):  # a pointing with enough catalogue stars
            rng = np.random.default_rng(seed)
            ra, dec, roll = rng.uniform(0, 360), np.degrees(np.arcsin(rng.uniform(-1, 1))), rng.uniform(0, 360)
            xy, ids, R = field(stars, ra, dec, roll, fov=fov, noise_px=0.1, n_false=2, drop=0.0, rng=seed,
                               shape=shape)
            if (ids >= 0).sum() >= 15:
                break
        res = identify(xy, shape, None, stars=stars)
        assert res.solved, (fov, res.reason)
        assert res.fov_deg == pytest.approx(fov, rel=5e-4)
        assert _boresight_error_arcsec(res, R) < 20.0


def test_time_budget(stars):
    xy, ids, R = field(stars, 250.0, -30.0, 200.0, noise_px=0.1, n_false=5)
    res = identify(xy, SHAPE, None, stars=stars, timeout_ms=1e-6)
    assert not res.solved and res.reason.startswith("time budget spent") and "not solved" in res.reason
    assert identify(xy, SHAPE, FOV, stars=stars, timeout_ms=60_000).solved
    for bad in (0, -5, np.nan):
        with pytest.raises(ParameterError, match="`timeout_ms`"):
            identify(xy, SHAPE, FOV, stars=stars, timeout_ms=bad)


def test_random_points_are_rejected_quickly(stars):
    rng = np.random.default_rng(4)
    identify(rng.uniform([0, 0], [1024, 768], (30, 2)), SHAPE, FOV, stars=stars)  # warm
    times = []
    for _ in range(10):
        pts = rng.uniform([0, 0], [1024, 768], (30, 2))
        t = time.process_time()
        res = identify(pts, SHAPE, FOV, stars=stars)
        times.append(time.process_time() - t)
        assert not res.solved and res.rotation is None
    assert np.median(times) < 0.2  # about 20 ms of CPU on one core; generous for a loaded machine


def test_bad_input(stars):
    xy, ids, R = field(stars, 100.0, 30.0, 45.0, noise_px=0.05, n_false=5)
    with pytest.raises(ParameterError, match="`false_alarm`.*\\(0, 1\\)"):
        identify(xy, SHAPE, FOV, stars=stars, false_alarm=2.0)
    with pytest.raises(ParameterError, match="`false_alarm`"):
        track(xy, SHAPE, R, fov_deg=FOV, stars=stars, false_alarm=1.0)
    with pytest.raises(ParameterError, match="`match_radius_px`"):
        identify(xy, SHAPE, FOV, stars=stars, match_radius_px=np.nan)
    with pytest.raises(ParameterError, match="`n_extra`"):
        identify(xy, SHAPE, FOV, stars=stars, n_extra=-1)
    # a field of view outside the database's range
    small = pattern_database(reference_stars(mag_limit=4.5), **SMALL)
    with pytest.raises(ParameterError, match="outside the pattern database's range 10-14"):
        identify(xy, SHAPE, 25.0, stars=reference_stars(mag_limit=4.5), database=small)
    with pytest.raises(ParameterError, match="`database` was built for"):
        identify(xy, SHAPE, FOV, stars=stars, database=small)
    # NaN centroids are skipped (indices still refer to the rows given); too few is "not solved"
    xy2 = xy.copy()
    xy2[[1, 4]] = np.nan
    res = identify(xy2, SHAPE, FOV, stars=stars)
    assert res.solved and not set(res.matches["det_index"].tolist()) & {1, 4}
    res = identify(xy[:2], SHAPE, FOV, stars=stars)
    assert not res.solved and "only 2 stars detected" in res.reason


# -- verification ------------------------------------------------------------------------
def test_binomial_tail_and_no_scipy_stats():
    for n, k, p in ((12, 4, 0.01), (40, 1, 0.3), (5, 5, 0.9)):
        direct = sum(comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(k, n + 1))
        assert binomial_tail(k, n, p) == pytest.approx(direct, rel=1e-12)
    assert binomial_tail(0, 5, 0.1) == 1.0 and binomial_tail(6, 5, 0.1) == 0.0
    code = ("import sys; from startrack.attitude import false_match_probability as f; "
            "f(8, 20, 30, 786432, 3.0, n_fixed=4); print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_local_false_match_probability_sees_a_cluster():
    rng = np.random.default_rng(2)
    area, r = 1024 * 768, 3.0
    spread = rng.uniform([0, 0], [1024, 768], (30, 2))
    pred = rng.uniform([0, 0], [1024, 768], (20, 2))
    matched = np.full(20, -1)
    matched[:8] = np.arange(8)
    # in an even field the local densities fall back to the global one
    glob = false_match_probability(8, 20, 30, area, r)
    loc = local_false_match_probability(pred, spread, r, 70.0, matched_det=matched, area_px=area)
    assert loc == pytest.approx(glob, rel=0.5)
    # seven detections packed in 90 px, and seven predicted stars among them: a much larger chance
    cluster = np.concatenate([spread[:23], rng.uniform([40, 40], [130, 130], (7, 2))])
    pred_c = np.concatenate([rng.uniform([40, 40], [130, 130], (7, 2)), pred[7:]])
    matched_c = np.full(20, -1)
    matched_c[:7] = np.arange(23, 30)
    loc_c = local_false_match_probability(pred_c, cluster, r, 70.0, matched_det=matched_c, area_px=area)
    glob_c = false_match_probability(7, 20, 30, area, r)
    assert loc_c > 1e3 * glob_c
    # exact Poisson-binomial against a simulation of the same independent Bernoulli trials
    p = np.array([0.3, 0.1, 0.05, 0.5])
    sims = (rng.random((200_000, 4)) < p).sum(axis=1)
    det = np.array([[10.0, 10.0]])
    assert np.mean(sims >= 2) == pytest.approx(_poisson_binomial_tail(p, 2), abs=3e-3)
    assert local_false_match_probability(np.zeros((0, 2)), det, r, 70.0, area_px=area) == 1.0


def _poisson_binomial_tail(p, k):
    return sum(np.prod([pi if b else 1 - pi for pi, b in zip(p, bits)])
               for bits in itertools.product([0, 1], repeat=len(p)) if sum(bits) >= k)


def _attitude_with(stars, hr, xy_target, lens, roll):
    """An attitude that puts catalogue star `hr` on pixel `xy_target`."""
    v = stars.vectors[np.flatnonzero(stars.ids == hr)[0]]
    ra, dec = np.degrees(np.arctan2(v[1], v[0])) % 360, np.degrees(np.arcsin(v[2]))
    R0 = attitude_matrix(ra, dec, roll)  # star on the boresight
    b = lens.pixels_to_vectors(np.array([xy_target], dtype=float))[0]
    rot, _ = Rotation.align_vectors([b], [[0.0, 0.0, 1.0]])
    return rot.as_matrix() @ R0


def test_a_cluster_in_a_corner_gives_no_false_solve(stars):
    # the Pleiades (7 stars of V <= 5 within ~1 deg) in a corner, V <= 5.0 detected, the FOV estimate 3 % off
    lens = Camera.from_fov(FOV, SHAPE)
    bright = reference_stars(mag_limit=5.0)
    rng = np.random.default_rng(5)
    n_solved = 0
    for roll in range(0, 360, 30):
        R = _attitude_with(stars, 1165, (110.0, 100.0), lens, float(roll))  # Alcyone near the top left corner
        rows, xy = predict_stars(bright, R, lens)
        xy = xy[np.argsort(bright.mag[rows])] + rng.normal(0, 0.1, (len(rows), 2))
        res = identify(xy, SHAPE, FOV * 1.03, stars=stars)
        if res.solved:
            n_solved += 1
            assert _boresight_error_arcsec(res, R) < 60.0, roll
    assert n_solved >= 1


def test_a_close_double_is_one_detection(stars):
    # theta Eri (HR 897 V 3.2 and HR 898 V 4.4, 7 arcsec apart: 0.2 px) seen as one star at their photocentre
    lens = Camera.from_fov(FOV, SHAPE)
    R = _attitude_with(stars, 897, (600.0, 350.0), lens, 30.0)
    visible = stars
    rows, xy = predict_stars(visible, R, lens)
    pair = [np.flatnonzero(visible.ids[rows] == hr)[0] for hr in (897, 898)]
    w = 10 ** (-0.4 * visible.mag[rows[pair]])
    xy[pair[0]] = (w[:, None] * xy[pair]).sum(axis=0) / w.sum()
    keep = np.ones(len(rows), dtype=bool)
    keep[pair[1]] = False
    xy, mag = xy[keep], visible.mag[rows[keep]]
    xy = xy[np.argsort(mag)] + np.random.default_rng(1).normal(0, 0.05, (keep.sum(), 2))
    res = identify(xy, SHAPE, FOV, stars=stars)
    assert res.solved, res.reason
    m = res.matches
    i = np.flatnonzero(m["cat_id"] == 897)
    assert len(i) == 1 and m["inlier"][i[0]]
    assert np.hypot(m["dx_px"][i[0]], m["dy_px"][i[0]]) < 0.3
    assert 898 not in m["cat_id"].tolist()
    assert _boresight_error_arcsec(res, R) < 5.0
    # the blended catalogue: one entry at the flux-weighted direction, the summed flux
    blended, to_row = stars.blend(np.radians(20.0 / 3600.0))
    a, b = (np.flatnonzero(stars.ids == hr)[0] for hr in (897, 898))
    assert to_row[a] == to_row[b] and len(blended) < len(stars)
    fa, fb = 10 ** (-0.4 * stars.mag[[a, b]])
    v = (fa * stars.vectors[a] + fb * stars.vectors[b]) / np.linalg.norm(fa * stars.vectors[a] + fb * stars.vectors[b])
    assert np.allclose(blended.vectors[to_row[a]], v, atol=1e-12)
    assert blended.mag[to_row[a]] == pytest.approx(-2.5 * np.log10(fa + fb), abs=1e-12)
    assert blended.ids[to_row[a]] == 897
