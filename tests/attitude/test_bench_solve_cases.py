"""scripts/bench_solve.py: its own projection agrees with startrack's camera, and its scoring counts right."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from startrack.camera import Camera
from startrack.sky.rotations import attitude_matrix, radecroll_from_matrix

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_solve.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_solve", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_projection_agrees_with_the_camera_model(bench):
    vec, mag = bench.catalogue_vectors(6.0)
    cam = Camera.from_fov(bench.FOV_DEG, bench.SHAPE)
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = bench.random_attitude(rng)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
        # a proper rotation in the tetra3 (RA, Dec, roll) convention round-trips through startrack's
        assert np.allclose(attitude_matrix(*radecroll_from_matrix(R)), R, atol=1e-9)
        rows, xy = bench.project(vec, R)
        ref = cam.vectors_to_pixels(vec @ R.T)
        on = cam.contains(ref) & np.isfinite(ref).all(axis=1)
        assert set(rows.tolist()) == set(np.flatnonzero(on).tolist())
        assert np.allclose(xy, ref[rows], atol=1e-9)


def test_cases_of_each_condition(bench):
    clean = bench.make_cases("clean", 5, 6.0, 0)
    false = bench.make_cases("false", 5, 6.0, 0)
    fov10 = bench.make_cases("fov10", 5, 6.0, 0)
    unknown = bench.make_cases("unknown", 5, 6.0, 0)
    rnd = bench.make_cases("random", 5, 6.0, 0)
    for c, f, g, u, r in zip(clean, false, fov10, unknown, rnd):
        assert np.allclose(c["R"], f["R"]) and np.allclose(c["R"], g["R"])  # the same attitudes in every condition
        assert len(c["xy"]) == min(c["n_field"], bench.N_BRIGHTEST)
        assert c["fov"] == bench.FOV_DEG and u["fov"] is None
        assert g["fov"] / bench.FOV_DEG == pytest.approx(1.1) or g["fov"] / bench.FOV_DEG == pytest.approx(0.9)
        assert r["R"] is None and len(r["xy"]) == bench.N_BRIGHTEST
    # the random points without a field-of-view estimate are the same points
    for r, ru in zip(rnd, bench.make_cases("random_unknown", 5, 6.0, 0)):
        assert np.array_equal(r["xy"], ru["xy"]) and r["fov"] == bench.FOV_DEG and ru["fov"] is None
        assert ru["R"] is None and ru["n_field"] == 0
    # noise 0.1 px per axis about the projection, brightest first
    vec, mag = bench.catalogue_vectors(6.0)
    d = []
    for c in clean:
        rows, xy = bench.project(vec, c["R"])
        xy = xy[np.argsort(mag[rows], kind="stable")][:len(c["xy"])]
        d.append(c["xy"] - xy)
    assert 0.08 < np.concatenate(d).std() < 0.12


def test_scoring(bench):
    cases = bench.make_cases("clean", 4, 6.0, 1) + bench.make_cases("random", 2, 6.0, 1)
    R_true = [c["R"] for c in cases[:4]]
    tilt = attitude_matrix(0.0, 90.0 - 30.0 / 3600.0, 0.0) @ attitude_matrix(0.0, 90.0, 0.0).T  # 30 arcsec off
    results = [{"solved": True, "R": tilt @ R_true[0], "time_s": 1e-3},
               {"solved": True, "R": attitude_matrix(10.0, 10.0, 10.0), "time_s": 2e-3},  # a false solve
               {"solved": False, "R": None, "time_s": 3e-3},
               {"solved": True, "R": R_true[3], "time_s": 4e-3},
               {"solved": False, "R": None, "time_s": 5e-3},
               {"solved": True, "R": np.eye(3), "time_s": 6e-3}]  # any solution of random points is false
    s = bench.score(cases, results)
    assert s["solve_rate"] == pytest.approx(2 / 6)
    assert s["n_false"] == 2 and s["false_cases"] == [1, 5]
    assert s["boresight_error_arcsec_median"] == pytest.approx(15.0, abs=0.01)
    assert s["time_ms_median"] == pytest.approx(3.5)
