"""The streak length as a study parameter: smeared patches, settings expressions, unchanged static studies."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.errors import StudyError
from startrack.study import StudyConfig, run_study
from startrack.study.engine import block_rng, render_block
from startrack.theory import smeared_crlb, smeared_spot


def test_static_configuration_and_hash_unchanged():
    cfg = StudyConfig(scenario="tracking", roi=[5], n_trials=100, block_size=100)
    d = cfg.to_dict()
    assert "smear_px" not in d and "smear_angle_deg" not in d
    assert StudyConfig.from_dict(d).config_hash() == cfg.config_hash()
    sm = StudyConfig(scenario="tracking", roi=[15], n_trials=100, block_size=100, smear_px=8.0, smear_angle_deg=30)
    assert sm.to_dict()["smear_px"] == 8.0 and sm.config_hash() != cfg.config_hash()
    assert StudyConfig.from_dict(sm.to_dict()) == sm
    np.testing.assert_allclose(sm.smear_vector(), (8 * np.cos(np.pi / 6), 8 * np.sin(np.pi / 6)))


def test_render_block_smeared_mean_and_same_streams():
    img0, u0, v0, _, _ = render_block("tracking", 0.6, 1e4, 0.0, 15, 3, 2000, block_rng(1, (0.6, 1e4, 0.0), 0))
    img, u, v, _, _ = render_block("tracking", 0.6, 1e4, 0.0, 15, 3, 2000, block_rng(1, (0.6, 1e4, 0.0), 0),
                                   smear_px=(6.0, 2.0))
    np.testing.assert_array_equal(u, u0)
    np.testing.assert_array_equal(v, v0)
    mean = 1e4 * smeared_spot(u, v, (6.0, 2.0), 15, 0.6, deriv=False)
    # Poisson counts around the smeared mean: the standardised residual sum over all pixels is ~N(0, 1)
    z = (img - mean).sum() / np.sqrt(mean.sum())
    assert abs(z) < 4
    assert np.all(np.abs((img - mean).mean(axis=0)) < 5 * np.sqrt(mean.mean(axis=0) / 2000) + 1e-9)


def test_smeared_study_mle_with_smear_reaches_the_bound():
    cfg = StudyConfig(
        scenario="tracking", sigma_psf=[0.6], n_photons=[1e4], roi=[15], n_trials=300, block_size=300, seed=7,
        smear_px=8.0, estimators=[
            "mle", {"name": "mle", "label": "mle_smear", "settings": {"smear_px": ["=smear_dx", "=smear_dy"]}},
            "cog",
        ],
    )
    table = run_study(cfg).table
    rms = {table["estimator"][i]: table["rms_x"][i] for i in range(len(table))}
    bound = smeared_crlb(1e4, 0.6, 10.0, cfg.smear_vector())[0]  # along the streak = x at angle 0
    # 300 trials: the RMS has a relative standard error of ~4%; 15% is ~3.7 of them
    assert abs(rms["mle_smear"] / bound - 1) < 0.15, rms["mle_smear"] / bound
    assert rms["mle"] > 1.5 * bound and rms["cog"] > 1.5 * bound


@pytest.mark.parametrize("kw,match", [
    ({"smear_px": float("nan")}, "smear_px"),
    ({"smear_px": -1.0}, "smear_px"),
    ({"smear_px": float("inf")}, "smear_px"),
    ({"smear_angle_deg": float("nan")}, "smear_angle_deg"),
    ({"smear_px": "long"}, "smear_px"),
    ({"smear_px": 20.0, "roi": [7]}, "roi"),
    ({"smear_px": 4.0, "scenario": "frame"}, "frame"),
])
def test_bad_smear_settings(kw, match):
    base = dict(scenario="tracking", roi=[25], n_trials=10, block_size=10)
    base.update(kw)
    with pytest.raises(StudyError, match=match):
        StudyConfig(**base)


def test_motion_study_script_quick(tmp_path):
    """scripts/motion_study.py --quick: the report, figure and numbers of the tiny version."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "scripts" / "motion_study.py"
    md, fig, js = tmp_path / "motion.md", tmp_path / "figures" / "motion_rms.png", tmp_path / "m.json"
    out = subprocess.run([sys.executable, str(script), "--quick", "--md", str(md), "--figure", str(fig),
                          "--json", str(js)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert fig.stat().st_size > 10000
    text = md.read_text()
    assert "## Must show" in text and "mle_smear" in text and "motion_study.py --quick" in text
    points = json.loads(js.read_text())["points"]
    assert [p["smear_px"] for p in points] == [0.0, 5.0, 12.0]
    for p in points:  # 200 trials: the RMS is known to ~5%; mle_smear within 20% of the bound, cog far worse at 12 px
        r = p["estimators"]["mle_smear"]
        assert abs(r["rms_along"] / p["crlb_along"] - 1) < 0.2 and abs(r["rms_across"] / p["crlb_across"] - 1) < 0.2
    last = points[-1]
    assert last["estimators"]["cog"]["rms_along"] > 1.5 * last["estimators"]["mle_smear"]["rms_along"]


# -- the streak length as a grid axis ------------------------------------------------------------------------------

MLE_SMEAR = {"name": "mle", "label": "mle_smear", "settings": {"smear_px": ["=smear_dx", "=smear_dy"]}}


def _grid_cfg(**kw):
    d = dict(scenario="tracking", sigma_psf=[0.6, 1.0], n_photons=[1e4], roi=[15], n_trials=120, block_size=60,
             seed=11, estimators=["cog", MLE_SMEAR])
    d.update(kw)
    return StudyConfig(**d)


def _rows(table, length):
    from startrack.table import Table

    sel = np.flatnonzero(np.asarray(table["smear_px"], dtype=float) == length)
    return Table({c: table[c][sel] for c in table.colnames})


def test_smear_grid_configuration_hash_and_tasks():
    static = _grid_cfg()
    assert static.smear_px == (0.0,)
    # 0 given explicitly (as a number or a one-value grid) is the static study: same dict, same hash
    for v in (0, 0.0, [0.0], {"start": 0, "stop": 0, "step": 1}):
        assert _grid_cfg(smear_px=v).config_hash() == static.config_hash()
    # one length keeps the number form (and so the hash) of a single-length study
    one = _grid_cfg(smear_px=8.0)
    assert one.to_dict()["smear_px"] == 8.0 and _grid_cfg(smear_px=[8.0]).config_hash() == one.config_hash()
    g = _grid_cfg(smear_px={"start": 0, "stop": 8, "step": 4}, smear_angle_deg=90)
    assert g.smear_px == (0.0, 4.0, 8.0) and g.to_dict()["smear_px"] == [0.0, 4.0, 8.0]
    assert StudyConfig.from_dict(g.to_dict()) == g and g.config_hash() not in (static.config_hash(),
                                                                               one.config_hash())
    np.testing.assert_allclose(g.smear_vector(), (0.0, 8.0), atol=1e-12)  # default: the largest length
    np.testing.assert_allclose(g.smear_vector(4.0), (0.0, 4.0), atol=1e-12)
    assert g.n_tasks() == 3 * static.n_tasks() and g.memory_bytes() > static.memory_bytes()
    tasks = g.tasks()
    assert len(tasks) == g.n_tasks() and sorted({t["smear_px"] for t in tasks}) == [0.0, 4.0, 8.0]
    from startrack.study.config import task_id

    ids = [task_id(t) for t in tasks]
    assert len(set(ids)) == len(ids)
    # the static tasks keep the names of static studies (their journals resume)
    static_ids = {task_id(t) for t in static.tasks()}
    assert {task_id(t) for t in tasks if t["smear_px"] == 0} == static_ids


@pytest.mark.parametrize("scenario", ["tracking", "acquisition"])
def test_smear_grid_cells_equal_single_length_studies(scenario):
    """Each length of a grid gives, to the bit, the study of that length alone (same seed)."""
    from tables_util import assert_tables_equal

    from startrack.theory import crlb

    grid_t = run_study(_grid_cfg(scenario=scenario, smear_px=[0.0, 6.0])).table
    assert sorted(set(grid_t["smear_px"].tolist())) == [0.0, 6.0] and len(grid_t) == 2 * 2 * 2
    for length in (0.0, 6.0):
        single = run_study(_grid_cfg(scenario=scenario, smear_px=length)).table
        mine = _rows(grid_t, length)
        cols = [c for c in single.colnames if c != "scenario"]
        from startrack.table import Table

        assert_tables_equal(Table({c: mine[c] for c in cols}), Table({c: single[c] for c in cols}))
    t0, t6 = _rows(grid_t, 0.0), _rows(grid_t, 6.0)
    for i in range(len(t0)):  # the bound of each cell: the static one exactly at 0, the smeared one at 6 px
        s = t0["sigma_psf"][i]
        assert t0["crlb"][i] == float(np.asarray(crlb(1e4, s, 10.0)).ravel()[0])
        assert t6["crlb"][i] == pytest.approx(float(smeared_crlb(1e4, s, 10.0, (6.0, 0.0))[0]), rel=1e-12)
        assert t6["crlb"][i] > 1.2 * t0["crlb"][i]
        assert np.isnan(t6["theory_error"][i]) and (t0["name"][i] != "cog" or np.isfinite(t0["theory_error"][i]))
    # the smeared-model fit follows the bound of its length (120 trials: ~6.5% relative se; 25% is ~4 se)
    for t in (t0, t6):
        for i in np.flatnonzero(t["estimator"] == "mle_smear"):
            assert abs(t["rms_x"][i] / t["crlb"][i] - 1) < 0.25, (t["smear_px"][i], t["rms_x"][i], t["crlb"][i])


def test_smear_grid_crlb_at_an_angle_is_the_x_projection():
    t = run_study(_grid_cfg(sigma_psf=[0.6], smear_px=[5.0], smear_angle_deg=90, estimators=["cog"],
                            n_trials=20, block_size=20)).table
    # at 90 deg x is across the streak
    assert t["crlb"][0] == pytest.approx(float(smeared_crlb(1e4, 0.6, 10.0, (0.0, 5.0))[1]), rel=1e-9)


def test_smear_grid_resumes_and_minima_per_length(tmp_path):
    import warnings

    cfg = _grid_cfg(smear_px=[0.0, 6.0], estimators=["cog"], n_trials=120, block_size=40)
    ref = run_study(cfg)
    part = run_study(cfg, tmp_path / "s", max_tasks=5)
    assert not part.complete and part.n_tasks_run == 5
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a clean journal resumes without a warning
        res = run_study(cfg, tmp_path / "s")
    assert res.complete and res.n_tasks_run == cfg.n_tasks() - 5
    for c in ref.table.colnames:
        assert list(res.table[c]) == list(ref.table[c]) or np.array_equal(res.table[c], ref.table[c],
                                                                           equal_nan=True), c
    from startrack.table import Table

    mins = Table.from_csv(tmp_path / "s" / "minima.csv")
    assert sorted(set(mins["smear_px"].tolist())) == [0.0, 6.0]
    assert set(mins.colnames) >= {"smear_px", "read_noise_e", "sigma_n_min"}
    # a different grid of lengths is another study: refused on the same folder
    with pytest.raises(StudyError, match="different configuration"):
        run_study(_grid_cfg(smear_px=[0.0, 7.0], estimators=["cog"], n_trials=120, block_size=40), tmp_path / "s")


def test_single_length_journal_without_lengths_in_the_ids_resumes(tmp_path):
    """A single-length smeared study's journal written with static task names is read back as is."""
    import json
    import warnings

    cfg = _grid_cfg(sigma_psf=[0.6], smear_px=6.0, estimators=["cog"], n_trials=80, block_size=40)
    ref = run_study(cfg, tmp_path / "s")
    path = tmp_path / "s" / "tasks.jsonl"
    recs = [json.loads(x) for x in path.read_text().splitlines()]
    assert all(r["id"].endswith("|L=6.0") for r in recs)
    path.write_text("".join(json.dumps({"id": r["id"].replace("|L=6.0", ""), "result": r["result"]}) + "\n"
                            for r in recs))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = run_study(cfg, tmp_path / "s")
    assert res.complete and res.n_tasks_run == 0
    np.testing.assert_array_equal(res.table["rms_x"], ref.table["rms_x"])


@pytest.mark.parametrize("kw,match", [
    ({"smear_px": [0.0, -2.0]}, "smear_px"),
    ({"smear_px": [0.0, float("nan")]}, "smear_px"),
    ({"smear_px": [0.0, float("inf")]}, "smear_px"),
    ({"smear_px": [4.0, 4.0]}, "repeated"),
    ({"smear_px": []}, "smear_px"),
    ({"smear_px": [0.0, True]}, "smear_px"),
    ({"smear_px": {"start": 0, "stop": 10}}, "smear_px"),
    ({"smear_px": [0.0, 5.0, 30.0], "roi": [7, 25]}, r"smear_px`=30"),
    ({"smear_px": [0.0, 4.0], "scenario": "frame"}, "frame"),
])
def test_bad_smear_grids_one_line_errors(kw, match):
    base = dict(scenario="tracking", roi=[25], n_trials=10, block_size=10)
    base.update(kw)
    with pytest.raises(StudyError, match=match) as exc:
        StudyConfig(**base)
    assert "\n" not in str(exc.value)


def test_smear_grid_memory_guard_counts_every_length(monkeypatch):
    from startrack.errors import ParameterError
    from startrack.limits import MEMORY_ENV_VAR

    base = dict(scenario="tracking", roi=[15], n_trials=1000, block_size=1)
    need = StudyConfig(**base, smear_px=0.0).memory_bytes()
    monkeypatch.setenv(MEMORY_ENV_VAR, repr(1.5 * need / 1e9))
    StudyConfig(**base, smear_px=0.0)  # fits
    with pytest.raises(ParameterError, match="3 smear_px") as exc:  # three lengths: three times the tasks
        StudyConfig(**base, smear_px=[0.0, 2.0, 4.0])
    assert "\n" not in str(exc.value)
