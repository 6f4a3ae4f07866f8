"""The ``startrack study run`` command: TOML and --grid configurations."""

from __future__ import annotations

import json

from tables_util import NUMERIC, assert_tables_equal

from startrack.cli import main
from startrack.study import load_config_toml, run_study
from startrack.table import Table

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


def test_grid_smear_px_axis(tmp_path, capsys):
    """--smear-px sweeps the streak length: one row per length, the column in results.csv and the JSON."""
    from startrack.study import StudyConfig

    args = ["study", "run", "--grid", "--scenario", "tracking", "--n-photons", "10000", "--roi", "15",
            "--smear-px", "0,6", "--estimator", "cog", "--trials", "60", "--block", "30", "--seed", "2",
            "--no-progress", "--json"]
    assert main(args + ["--out", str(tmp_path / "g")]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["complete"] and summary["rows"] == 2 and summary["smear_px"] == [0.0, 6.0]
    t = Table.from_csv(tmp_path / "g" / "results.csv")
    assert t["smear_px"].tolist() == [0.0, 6.0]
    ref = run_study(StudyConfig(scenario="tracking", n_photons=[1e4], roi=[15], smear_px=[0, 6],
                                estimators=["cog"], n_trials=60, block_size=30, seed=2)).table
    assert_tables_equal(Table({c: t[c] for c in NUMERIC}), Table({c: ref[c] for c in NUMERIC}))
    # again on the same folder: resumes with nothing to run
    assert main(args + ["--out", str(tmp_path / "g")]) == 0
    assert json.loads(capsys.readouterr().out)["tasks_run"] == 0
    # the angle: at 90 deg the x error is across the streak
    assert main(args + ["--smear-angle-deg", "90", "--out", str(tmp_path / "a")]) == 0
    capsys.readouterr()
    ta = Table.from_csv(tmp_path / "a" / "results.csv")
    assert ta["crlb"][1] < t["crlb"][1]


def test_grid_smear_px_bad_input_and_toml(tmp_path, capsys):
    base = ["study", "run", "--grid", "--scenario", "tracking", "--roi", "15", "--trials", "10", "--no-progress"]
    for value, want in (("0,-2", "`smear_px`"), ("0,nan", "`smear_px`"), ("0,30", "`roi` up to 15"),
                        ("0,x", "comma-separated")):
        assert main(base + ["--smear-px", value, "--out", str(tmp_path / "bad")]) == 2, value
        err = capsys.readouterr().err.strip()
        assert want in err and "\n" not in err, err
    assert main(base + ["--smear-px", "4", "--smear-angle-deg", "nan", "--out", str(tmp_path / "bad")]) == 2
    assert "`smear_angle_deg`" in capsys.readouterr().err
    # a TOML configuration takes the grid too, and refuses --smear-px beside it
    p = tmp_path / "s.toml"
    p.write_text('scenario = "tracking"\nn_trials = 20\nblock_size = 20\n[grid]\nroi = [15]\nsmear_px = [0, 5]\n')
    cfg = load_config_toml(p)
    assert cfg.smear_px == (0.0, 5.0)
    assert main(["study", "run", str(p), "--smear-px", "3", "--out", str(tmp_path / "t"), "--no-progress"]) == 2
    assert "--smear-px" in capsys.readouterr().err
    assert main(["study", "run", str(p), "--out", str(tmp_path / "t"), "--no-progress", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"] == 2


def test_grid_smear_px_with_the_smeared_model_estimator(tmp_path, capsys):
    """A list setting on the command line: the estimator is told each cell's streak vector."""
    assert main(["study", "run", "--grid", "--scenario", "tracking", "--n-photons", "10000", "--roi", "15",
                 "--smear-px", "0,6", "--estimator", 'mle_smear=mle:smear_px=["=smear_dx","=smear_dy"]',
                 "--trials", "80", "--seed", "5", "--no-progress", "--out", str(tmp_path / "m")]) == 0
    capsys.readouterr()
    t = Table.from_csv(tmp_path / "m" / "results.csv")
    assert t["estimator"].tolist() == ["mle_smear", "mle_smear"] and t["n_failed"].tolist() == [0, 0]
    # 80 trials: the RMS is known to ~8% (1 se); 35% is > 4 se
    for i in range(2):
        assert abs(t["rms_x"][i] / t["crlb"][i] - 1) < 0.35, (t["smear_px"][i], t["rms_x"][i], t["crlb"][i])
