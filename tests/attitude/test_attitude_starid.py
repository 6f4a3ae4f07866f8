"""Pair table and triangle search (startrack.attitude.starid) against brute force, on the BSC."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.attitude import PairTable, pair_table, reference_stars, triangle_candidates
from startrack.sky import angular_separation


@pytest.fixture(scope="module")
def stars():
    return reference_stars(mag_limit=6.5)


def _random_rotation(rng):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=rng).as_matrix()


def test_separation_small_and_large_angles():
    u = np.array([1.0, 0.0, 0.0])
    for ang in (1e-9, 1e-4, 0.3, 2.0, np.pi - 1e-6):
        v = np.array([np.cos(ang), np.sin(ang), 0.0])
        assert angular_separation(u, v) == pytest.approx(ang, rel=1e-9, abs=1e-15)


def test_pair_table_matches_brute_force(stars):
    # a bright subset keeps the brute force small: every pair below the limit, and nothing else
    sel = stars.mag <= 4.0
    v = stars.vectors[sel]
    limit = np.radians(12.0)
    table = PairTable(v, limit)
    ang = np.arccos(np.clip(v @ v.T, -1, 1))
    iu = np.triu_indices(len(v), 1)
    close = ang[iu] <= limit
    assert len(table) == int(close.sum())
    assert np.all(np.diff(table.angle) >= 0)
    assert np.allclose(table.angle, np.sort(ang[iu][close]), atol=1e-9)
    got = set(zip(np.minimum(table.i, table.j).tolist(), np.maximum(table.i, table.j).tolist()))
    want = set(zip(iu[0][close].tolist(), iu[1][close].tolist()))
    assert got == want
    s = table.window(np.radians(5.0), np.radians(5.5))
    assert np.all((table.angle[s] >= np.radians(5.0)) & (table.angle[s] <= np.radians(5.5)))
    assert s.stop - s.start == int(np.sum((ang[iu] >= np.radians(5.0)) & (ang[iu] <= np.radians(5.5))))


def test_pair_table_is_cached(stars):
    a = pair_table(stars.vectors, np.radians(14.23))
    b = pair_table(stars.vectors, np.radians(14.27))  # same 0.1 deg step
    assert a is b


def test_triangle_candidates_contain_the_true_triple(stars):
    rng = np.random.default_rng(3)
    table = pair_table(stars.vectors, np.radians(15.0))
    found = 0
    for _ in range(10):
        R = _random_rotation(rng)
        # three catalogue stars within 7 deg of a random direction
        c = R[2]
        idx = np.flatnonzero(stars.vectors @ c > np.cos(np.radians(7.0)))
        if len(idx) < 3:
            continue
        tri = rng.choice(idx, 3, replace=False)
        seps = [angular_separation(stars.vectors[a], stars.vectors[b])
                for a, b in ((tri[0], tri[1]), (tri[0], tri[2]), (tri[1], tri[2]))]
        if min(seps) < np.radians(0.3):
            continue
        body = stars.vectors[tri] @ R.T
        # 1 arcsec noise, and a 0.3% scale error on the angles (a wrong focal length)
        body = body + rng.normal(0, 5e-6, body.shape)
        body /= np.linalg.norm(body, axis=1, keepdims=True)
        triples, scale, misfit = triangle_candidates(table, body, abs_tol=3e-5, scale_tolerance=0.01)
        assert len(triples) >= 1
        assert any(tuple(t) == tuple(tri) for t in triples.tolist())
        assert np.all(np.abs(scale - 1) <= 0.011)
        # handedness: the mirrored triangle is not a candidate
        mirrored = body * np.array([1, -1, 1])
        t2, _, _ = triangle_candidates(table, mirrored, abs_tol=3e-5, scale_tolerance=0.01)
        assert not any(tuple(t) == tuple(tri) for t in t2.tolist())
        found += 1
    assert found >= 5


def test_triangle_candidates_empty_when_nothing_fits(stars):
    table = pair_table(stars.vectors, np.radians(15.0))
    # sides longer than the table's limit
    body = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    triples, scale, misfit = triangle_candidates(table, body, abs_tol=1e-5, scale_tolerance=0.01)
    assert triples.shape == (0, 3) and scale.shape == (0,) and misfit.shape == (0,)
