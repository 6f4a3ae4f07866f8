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
