"""The ``startrack demo`` command and :func:`startrack.run_demo` (through startrack.cli.main)."""

from __future__ import annotations

import json

import pytest

from startrack import run_demo
from startrack.cli import main
from startrack.errors import ParameterError


def test_demo_small(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--size", "256", "--stars", "30", "--repeats", "1"])
    assert rc == 0
    text = capsys.readouterr().out
    for name in ("cog", "cog_lut", "iwcog", "gauss_regression", "mle"):
        assert any(line.split()[0] == name for line in text.splitlines() if line.strip())
    for f in ("overlay.png", "error_vs_flux.png", "summary.json", "truth.csv", "stars_cog_lut_3x3.csv"):
        assert (out / f).is_file()
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["estimator"]: r for r in summary["results"]}
    assert rows["cog_lut"]["completeness"] == 1.0
    # unbiased estimators sit near the CRLB, the plain CoG well above it (sigma 0.6, 3x3: sampling error)
    assert rows["cog_lut"]["rms_x"] < 1.6 * rows["cog_lut"]["crlb_x"]
    assert rows["mle"]["rms_x"] < 1.6 * rows["mle"]["crlb_x"]
    assert rows["cog"]["rms_x"] > 2 * rows["cog"]["crlb_x"]


def test_demo_default_runs(tmp_path, capsys):
    """The README's main command, as written (default field), in a few seconds."""
    rc = main(["demo", "--out", str(tmp_path / "d"), "--repeats", "1", "--json"])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["settings"]["shape"] == [1024, 1024] and res["settings"]["stars"]["n"] == 100
    assert {r["estimator"] for r in res["results"]} == {"cog", "cog_lut", "iwcog", "gauss_regression", "mle"}
    assert all(r["completeness"] == 1.0 for r in res["results"])


def test_run_demo_unknown_estimator_raises():
    # an estimator that is not registered is an error (there is no silent skipping)
    with pytest.raises(ParameterError, match="no_such_estimator"):
        run_demo(shape=(64, 64), n_stars=3, estimators=[("cog", 3), ("no_such_estimator", 3)], repeats=1)
