"""Reproduction of the paper (startrack.paper): quick targets through ``startrack study reproduce``."""

from __future__ import annotations

import json

from startrack.cli import main
from startrack.table import Table


def test_cli_reproduce_quick(tmp_path, capsys):
    for target, extra in (("fig4", []), ("table2", ["--trials", "600"])):
        out = tmp_path / target
        argv = ["study", "reproduce", target, "--quick", "--out", str(out), "--no-progress", "--json"] + extra
        assert main(argv) == 0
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
