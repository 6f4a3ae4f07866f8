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
