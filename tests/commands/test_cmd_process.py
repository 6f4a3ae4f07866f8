"""The ``startrack process`` command (through startrack.cli.main)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from startrack.cli import main
from startrack.detector import Detector
from startrack.psf import PixelGaussian
from startrack.rendering import render_field, save_render
from startrack.table import Table


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    d = tmp_path_factory.mktemp("field")
    shape = (200, 240)
    det = Detector(shape, read_noise_e=10.0, offset_adu=100.0)
    frame, truth, settings = render_field(shape, 25, PixelGaussian(0.7), det, 11, flux_range_e=(3e3, 5e4),
                                          min_separation=10.0)
    save_render(d / "field.png", frame, truth, settings)
    return d, frame, truth


def test_process_json_to_stdout(field, capsys):
    d, frame, truth = field
    rc = main(["process", str(d / "field.png"), "--sigma-psf", "0.7", "--json", "-", "--fov-deg", "4",
               "--truth", str(d / "field.truth.csv")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_stars"] == len(out["stars"]) == 25
    s0 = out["stars"][0]
    for k in ("x", "y", "flux_e", "flags", "snr", "phi_x", "ux", "err_x", "err_arcsec"):
        assert k in s0
    fluxes = [s["flux_e"] for s in out["stars"]]
    assert fluxes == sorted(fluxes, reverse=True)
    assert out["timings_ms"]["total"] > 0
    assert out["accuracy"]["completeness"] == 1.0
    assert out["accuracy"]["rms_x"] < 0.05
    assert out["settings"]["estimator"] == "cog_lut" and out["settings"]["sigma_psf"] == 0.7
    # positions agree with the truth table that was written beside the frame
    xy = np.array([[s["x"], s["y"]] for s in out["stars"]])
    txy = np.array([[s["truth_x"], s["truth_y"]] for s in out["stars"]])
    assert np.max(np.abs(xy - txy)) < 0.2


def test_process_csv_overlay_and_summary(field, tmp_path, capsys):
    d, frame, truth = field
    csv = tmp_path / "stars.csv"
    png = tmp_path / "overlay.png"
    rc = main(["process", str(d / "field.png"), "--estimator", "cog", "--roi", "5", "--csv", str(csv),
               "--overlay", str(png), "--focal-length-mm", "50", "--pixel-pitch-um", "5", "--max-rows", "3"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "25 stars" in text and "... 22 more" in text
    t = Table.from_csv(csv, required=("x", "y", "flux_e", "flags", "phi_x", "phi_y"))
    assert len(t) == 25
    # camera from focal length and pitch: phi = atan((x - cx) p / f)
    assert np.allclose(t["phi_x"], np.arctan((t["x"] - (240 - 1) / 2) * 5e-3 / 50.0))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_process_with_a_shipped_lut(field, capsys):
    d, frame, truth = field
    rc = main(["process", str(d / "field.png"), "--sigma-psf", "0.7", "--lut", "cog_roi3", "--json", "-",
               "--truth", str(d / "field.truth.csv")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["accuracy"]["completeness"] == 1.0 and out["accuracy"]["rms_x"] < 0.05
    assert main(["process", str(d / "field.png"), "--sigma-psf", "0.7", "--lut", "no_such_lut"]) == 2
    assert "no_such_lut" in capsys.readouterr().err
    assert main(["process", str(d / "field.png"), "--sigma-psf", "0.7", "--lut", "cog_roi5"]) == 2
    assert "ROI 5" in capsys.readouterr().err


def test_process_local_background_and_tracking(field, tmp_path, capsys):
    d, frame, truth = field
    pred = tmp_path / "pred.csv"
    Table({"x": truth["x"] + 0.2, "y": truth["y"] - 0.1}).to_csv(pred)
    rc = main(["process", str(d / "field.png"), "--sigma-psf", "0.7", "--predicted", str(pred), "--json", "-",
               "--truth", str(d / "field.truth.csv"), "--threshold", "6", "--background", "local"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"]["mode"] == "tracking" and out["n_stars"] == 25
    assert sorted(s["pred_index"] for s in out["stars"]) == list(range(25))


def test_process_bad_inputs(field, tmp_path, capsys):
    d, frame, truth = field
    rc = main(["process", str(tmp_path / "missing.png")])
    assert rc == 2
    assert "missing.png" in capsys.readouterr().err
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    assert main(["process", str(junk), "--estimator", "cog"]) == 2
    assert "junk.png" in capsys.readouterr().err
    bad_truth = tmp_path / "t.csv"
    Table({"x": [1.0, 2.0], "flux_e": [1.0, 2.0]}).to_csv(bad_truth)
    assert main(["process", str(d / "field.png"), "--estimator", "cog", "--truth", str(bad_truth)]) == 2
    assert "'y'" in capsys.readouterr().err
    assert main(["process", str(d / "field.png"), "--estimator", "cog", "--focal-length-mm", "50"]) == 2
    assert "--pixel-pitch-um" in capsys.readouterr().err
    assert main(["process", str(d / "field.png"), "--sigma-psf", "wide"]) == 2
    assert "`--sigma-psf`" in capsys.readouterr().err
    assert main(["process", str(d / "field.png"), "--estimator", "nope"]) == 2
    assert "known estimators" in capsys.readouterr().err
    assert main(["process", str(d / "field.png"), "--list-estimators"]) == 0
    assert "cog_lut" in capsys.readouterr().out.split()


def test_process_elliptical_sigma_pair(field, capsys):
    d, frame, truth = field
    rc = main(["process", str(d / "field.png"), "--estimator", "mle", "--roi", "5", "--sigma-psf", "0.7,0.7",
               "--json", "-", "--truth", str(d / "field.truth.csv")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["accuracy"]["completeness"] == 1.0 and out["accuracy"]["rms_x"] < 0.05
