"""Tests of the Monte Carlo study engine (startrack.study) and its CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from startrack import theory
from startrack.cli import main
from startrack.errors import StudyError
from startrack.study.core import (
    StudyConfig,
    find_minima,
    grid,
    load_config_toml,
    load_study,
    run_study,
    simulate_errors,
)
from startrack.study.engine import eval_setting
from startrack.table import Table

NUMERIC = ["n_trials", "n_failed", "rms_x", "rms_x_se", "sigma_n", "sigma_n_se", "bias_x", "frac_offset_1",
           "frac_offset_2", "frac_offset_gt2", "theory_error", "crlb"]


def small_cfg(**kw):
    d = dict(scenario="acquisition", sigma_psf=[0.5, 0.9], n_photons=[1000.0], roi=[3, 5],
             estimators=["cog", "cog_lut"], n_trials=1200, block_size=400, seed=3)
    d.update(kw)
    return StudyConfig(**d)


def assert_tables_equal(a: Table, b: Table):
    assert a.colnames == b.colnames
    for c in a.colnames:
        if a[c].dtype.kind in "fc":
            np.testing.assert_array_equal(a[c], b[c], err_msg=c)
        else:
            assert list(a[c]) == list(b[c]), c


# -- grids and bad input ------------------------------------------------------

def test_grid_inclusive():
    assert grid(0.2, 1.5, 0.01)[-1] == 1.5
    assert len(grid(0.2, 1.5, 0.01)) == 131  # the paper's Sec. 5.3 sweep


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(sigma_psf=[]), "sigma_psf"),
        (dict(sigma_psf={"start": 1.5, "stop": 0.2, "step": 0.1}), "stop"),
        (dict(sigma_psf={"start": 0.2, "stop": 1.5, "step": 0.0}), "step"),
        (dict(n_photons=[]), "n_photons"),
        (dict(n_photons=[-5.0]), "n_photons"),
        (dict(roi=[4]), "roi"),
        (dict(roi=[]), "roi"),
        (dict(read_noise_e=[-1.0]), "read_noise_e"),
        (dict(n_trials=0), "n_trials"),
        (dict(block_size=0), "block_size"),
        (dict(estimators=[]), "estimators"),
        (dict(scenario="lost"), "scenario"),
        (dict(seed=-1), "seed"),
    ],
)
def test_bad_config(kw, name):
    with pytest.raises(StudyError, match=f"`{name}`"):
        small_cfg(**kw)


def test_unknown_estimator_lists_known():
    with pytest.raises(StudyError, match="no_such_est.*cog"):
        run_study(small_cfg(estimators=["no_such_est"]))


def test_settings_refused_everywhere():
    # cog_lut is not invertible below sigma ~0.425 (paper Sec. 2.3): every cell refuses
    with pytest.raises(StudyError, match="cog_lut.*every cell.*sigma_psf"):
        run_study(small_cfg(sigma_psf=[0.3, 0.35], estimators=["cog_lut"]))
    with pytest.raises(StudyError, match="every cell.*bogus"):
        run_study(small_cfg(estimators=[{"name": "cog_threshold", "settings": {"bogus": 1}}]))


def test_settings_refused_in_some_cells_give_nan_with_reason():
    res = run_study(small_cfg(sigma_psf=[0.3, 0.6], roi=[3], estimators=["cog", "cog_lut"]))
    t = res.table
    bad = (t["estimator"] == "cog_lut") & (t["sigma_psf"] == 0.3)
    assert bad.sum() == 1
    assert np.isnan(t["rms_x"][bad][0]) and t["n_failed"][bad][0] == 1200
    assert "sigma_psf" in t["reason"][bad][0]
    assert np.all(np.isfinite(t["rms_x"][~bad]))


def test_settings_expression():
    cell = {"sigma_psf": 0.8, "n_photons": 1e3, "roi": 7, "read_noise_e": 10.0}
    assert eval_setting("=sqrt(2)*sigma_psf", cell) == pytest.approx(0.8 * 2 ** 0.5)
    with pytest.raises(StudyError, match="settings expression"):
        eval_setting("=__import__('os')", cell)


def test_bad_scheduler_and_max_tasks():
    with pytest.raises(StudyError, match="`scheduler`"):
        run_study(small_cfg(), scheduler="slurm")
    with pytest.raises(StudyError, match="`max_tasks`"):
        run_study(small_cfg(), max_tasks=-1)


# -- values against independent references -------------------------------------

def test_tracking_matches_analytic_eq38_40():
    # 3x3, sigma 0.6, Np = 2e4: Eqs. 38 / 40 agree with MC to ~1% at Np >= 1e4 (NOTES.md)
    cfg = StudyConfig(scenario="tracking", sigma_psf=[0.6], n_photons=[2e4], roi=[3], estimators=["cog", "cog_lut"],
                      n_trials=20000, block_size=10000, seed=11)
    t = run_study(cfg).table
    for lab, corr in (("cog", "none"), ("cog_lut", "full")):
        i = np.flatnonzero(t["estimator"] == lab)[0]
        ref = theory.centroid_error(2e4, 0.6, 3, 10.0, correction=corr)
        assert t["theory_error"][i] == pytest.approx(ref)
        # 3% covers the analytic approximation (~1%) plus 3 Monte Carlo SE (~0.5% each)
        assert t["rms_x"][i] == pytest.approx(ref, rel=0.03)
        assert t["crlb"][i] == pytest.approx(theory.crlb(2e4, 0.6, 10.0))


def test_acquisition_paper_table2_cog_3x3():
    # Table 2: CoG, 3x3, Np = 1e3: sigma_n = 0.074 at sigma 0.48 (acquisition);
    # 20000 trials give SE ~0.0004, the paper rounds to 0.001 -> tolerance 0.002
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[0.48], n_photons=[1000.0], roi=[3], estimators=["cog"],
                      n_trials=20000, block_size=10000, seed=5)
    t = run_study(cfg).table
    assert abs(t["sigma_n"][0] - 0.074) < 0.002
    assert t["sigma_n_se"][0] < 0.0006


def test_acquisition_roi_offsets_fig6d():
    # Fig. 6d: at Np = 1e3 the 2-px ROI offsets appear near sigma 1.4, not at 1.0
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[1.0, 1.45], n_photons=[1000.0], roi=[7],
                      estimators=["cog"], n_trials=20000, block_size=10000, seed=6)
    t = run_study(cfg).table
    f2 = dict(zip(t["sigma_psf"], t["frac_offset_2"]))
    assert f2[1.0] < 5e-4
    assert 1e-3 < f2[1.45] < 2e-2
    f1 = dict(zip(t["sigma_psf"], t["frac_offset_1"]))
    assert 0.1 < f1[1.0] < f1[1.45] < 0.9


def test_acquisition_bright_spot_is_systematic_error():
    # At Np = 1e6 the noise is negligible: the CoG error is the systematic error of Eq. 25
    # whichever ROI was picked (delta_tot is continuous across the pixel border)
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[0.6], n_photons=[1e6], roi=[3], estimators=["cog"],
                      n_trials=5000, block_size=5000, seed=2)
    t = run_study(cfg).table
    assert t["rms_x"][0] == pytest.approx(theory.sigma_sys(0.6, 3), rel=0.03)
    assert t["frac_offset_2"][0] == 0


def test_table_matches_raw_errors_and_se_matches_bootstrap():
    # One block of n trials: the table comes from the same stream as simulate_errors
    n = 4000
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[0.7], n_photons=[2000.0], roi=[5], estimators=["cog", "cog_lut"], n_trials=n, block_size=n, seed=9)
    t = run_study(cfg).table
    raw = simulate_errors("acquisition", 0.7, 2000.0, 5, ["cog", "cog_lut"], n_trials=n, seed=9)
    for lab in ("cog", "cog_lut"):
        i = np.flatnonzero(t["estimator"] == lab)[0]
        e = raw[lab]
        assert t["rms_x"][i] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
        assert t["bias_x"][i] == pytest.approx(np.mean(e), abs=1e-12)
        rng = np.random.default_rng(0)
        boot = [np.sqrt(np.mean(e[rng.integers(0, n, n)] ** 2)) for _ in range(300)]
        # delta-method SE vs bootstrap SE: 300 resamples know the SE to ~4%
        assert t["rms_x_se"][i] == pytest.approx(np.std(boot), rel=0.15)
    off = raw["_offset"]
    assert t["frac_offset_1"][0] == pytest.approx(np.mean(off == 1))
    assert np.isnan(t["theory_error"][np.flatnonzero(t["estimator"] == "cog")[0]]) == False  # noqa: E712


def test_theory_columns_only_for_cog_family():
    t = run_study(small_cfg(estimators=["cog", {"name": "iwcog", "label": "iw"}], n_trials=200, block_size=200)).table
    assert np.all(np.isfinite(t["theory_error"][t["estimator"] == "cog"]))
    assert np.all(np.isnan(t["theory_error"][t["estimator"] == "iw"]))
    assert np.all(np.isfinite(t["crlb"]))


def test_find_minima_parabola():
    s = np.array(grid(0.4, 1.2, 0.02))
    y = 0.05 + 2.0 * (s - 0.733) ** 2
    t = Table({"scenario": ["acquisition"] * len(s), "estimator": ["e"] * len(s), "roi": [3] * len(s),
               "n_photons": [1e3] * len(s), "read_noise_e": [10.0] * len(s), "sigma_psf": s, "sigma_n": y,
               "sigma_n_se": np.full(len(s), 1e-3), "crlb_n": 0.04 + (s - 0.5) ** 2})
    m = find_minima(t)
    i = np.flatnonzero(m["estimator"] == "e")[0]
    assert m["sigma_at_min"][i] == pytest.approx(0.74)  # raw grid minimum, as the paper
    assert m["sigma_at_min_fit"][i] == pytest.approx(0.733, abs=1e-9)
    assert m["sigma_n_min_fit"][i] == pytest.approx(0.05, abs=1e-12)
    j = np.flatnonzero(m["estimator"] == "CRLB")[0]
    assert m["sigma_at_min"][j] == pytest.approx(0.5)


# -- resumability ----------------------------------------------------------------

def test_interrupt_and_resume(tmp_path):
    cfg = small_cfg()
    ref = run_study(cfg).table
    out = tmp_path / "s"
    r1 = run_study(cfg, out, max_tasks=2)
    assert not r1.complete and r1.n_tasks_run == 2
    lines = (out / "tasks.jsonl").read_text().splitlines()
    assert len(lines) == 2

    class Stop(Exception):
        pass

    def cb(done, total):
        if done >= 4:
            raise Stop

    with pytest.raises(Stop):
        run_study(cfg, out, callback=cb)
    # a line cut short by a crash is ignored and its task runs again
    with open(out / "tasks.jsonl", "a") as fh:
        fh.write('{"id": "s=0.9|np=1000.0|rn=10.0|b=2", "resu')
    r3 = run_study(cfg, out)
    assert r3.complete and r3.n_tasks_run == len(cfg.tasks()) - 4
    assert_tables_equal(r3.table, ref)
    assert_tables_equal(load_study(out).table, ref)
    assert (out / "minima.csv").exists()
    r4 = run_study(cfg, out)  # nothing left to do
    assert r4.n_tasks_run == 0
    assert_tables_equal(r4.table, ref)


def test_refuse_other_configuration(tmp_path):
    run_study(small_cfg(n_trials=400), tmp_path / "s")
    with pytest.raises(StudyError, match="different configuration"):
        run_study(small_cfg(n_trials=800), tmp_path / "s")


def test_results_do_not_depend_on_task_order(tmp_path, monkeypatch):
    import startrack.study.core as st

    cfg = small_cfg()
    ref = run_study(cfg).table
    orig = st._run_local
    monkeypatch.setattr(st, "_run_local", lambda c, todo, d, s: orig(c, list(reversed(todo)), d, s))
    assert_tables_equal(run_study(cfg).table, ref)


# -- TOML and CLI -----------------------------------------------------------------

TOML = """
scenario = "tracking"
n_trials = 600
block_size = 300
seed = 4
[grid]
sigma_psf = {start = 0.5, stop = 0.7, step = 0.1}
n_photons = [1000, 10000]
roi = [3]
[[estimator]]
name = "cog"
[[estimator]]
name = "iwcog"
label = "iw_broad"
settings = {sigma_w = "=sqrt(2)*sigma_psf"}
"""


def test_toml_and_cli_run(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(TOML)
    cfg = load_config_toml(p)
    assert cfg.sigma_psf == (0.5, 0.6, 0.7) and cfg.estimators[1].label == "iw_broad"
    assert main(["study", "run", str(p), "--out", str(tmp_path / "o"), "--no-progress", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["complete"] and summary["rows"] == 12
    t = Table.from_csv(tmp_path / "o" / "results.csv")
    assert_tables_equal(Table({c: t[c] for c in NUMERIC}),
                        Table({c: run_study(cfg).table[c] for c in NUMERIC}))
    # --grid form, and a bad grid is a clean CLI error (exit 2, message names the parameter)
    assert main(["study", "run", "--grid", "--sigma", "0.5:0.7:0.1", "--roi", "3,5", "--estimator", "cog",
                 "--estimator", "t3=cog_threshold:n_sigma=3", "--trials", "300", "--out", str(tmp_path / "g"),
                 "--no-progress"]) == 0
    assert main(["study", "run", "--grid", "--sigma", "0.9:0.5:0.1", "--out", str(tmp_path / "h"),
                 "--no-progress"]) == 2
    assert "`stop`" in capsys.readouterr().err


def test_cli_reproduce_quick(tmp_path, capsys):
    for target, extra in (("fig4", []), ("table2", ["--trials", "600"])):
        out = tmp_path / target
        assert main(["study", "reproduce", target, "--quick", "--out", str(out), "--no-progress", "--json"] + extra) == 0
        s = json.loads(capsys.readouterr().out)
        assert (out / "report.md").read_text().startswith(f"# Reproduction: {target}")
        assert any(f.endswith(".png") for f in s["files"])
        assert s["checks"]
    # quick fig4 with 4000 trials is enough for the Np >= 1e4 theory check (3%)
    s4 = json.loads((tmp_path / "fig4" / "summary.json").read_text())
    assert all(c["pass"] for c in s4["checks"].values())
    m = Table.from_csv(tmp_path / "table2" / "table2_minima.csv")
    sel = (m["estimator"] == "cog") & (m["roi"] == 3) & (m["n_photons"] == 1000)
    assert abs(m["sigma_n_min"][sel][0] - 0.074) < 0.006  # coarse grid (0.1 steps), 600 trials (SE ~0.002)


def test_frame_scenario_through_pipeline():
    # whole frames through process_frame: bright isolated stars are all found and the
    # 3x3 errors follow Eq. 38 / Eq. 40 (tracking theory; acquisition changes little at
    # sigma 0.6). 128 stars know the RMS to ~7% (1 SE), hence the 25% tolerance.
    cfg = StudyConfig(scenario="frame", sigma_psf=[0.6], n_photons=[1e4], roi=[3], estimators=["cog", "cog_lut"],
                      n_trials=128, block_size=64, seed=1, frame_stars=16, frame_shape=(96, 96))
    t = run_study(cfg).table
    assert np.all(t["n_failed"] == 0) and np.all(t["n_trials"] == 128)
    for lab, corr in (("cog", "none"), ("cog_lut", "full")):
        i = np.flatnonzero(t["estimator"] == lab)[0]
        assert t["rms_x"][i] == pytest.approx(theory.centroid_error(1e4, 0.6, 3, 10.0, correction=corr), rel=0.25)
    with pytest.raises(StudyError, match="`frame_shape`"):
        StudyConfig(scenario="frame", frame_shape=(8,))
