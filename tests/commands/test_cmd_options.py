"""The options several commands share (startrack.commands.options): one parser for each."""

from __future__ import annotations

import argparse
import json

import pytest

from startrack.camera import Camera
from startrack.cli import COMMANDS, build_parser, main
from startrack.commands import calibrate, process, render, solve, theory
from startrack.commands.options import (
    SigmaPsfOption,
    add_focal_length,
    add_fov,
    add_pixel_pitch,
    camera_from_args,
    parse_sigma_psf,
    write_json,
)
from startrack.errors import ParameterError


def test_sigma_psf_numbers_pairs_and_auto():
    assert parse_sigma_psf("0.6") == 0.6 and parse_sigma_psf(0.6) == 0.6 and parse_sigma_psf(None) is None
    assert parse_sigma_psf("0.54,0.64", pair=True) == (0.54, 0.64)
    assert parse_sigma_psf("0.54 0.64", pair=True) == (0.54, 0.64)
    assert parse_sigma_psf("auto", auto=True) == "auto"
    assert parse_sigma_psf("none", none=True) is None
    for bad, kw in (("auto", {}), ("0.5,0.6", {}), ("0.5,0.6,0.7", {"pair": True}), ("a,b", {"pair": True}),
                    ("", {"auto": True}), ("wide", {"auto": True, "pair": True}), ("none", {"auto": True})):
        with pytest.raises(ParameterError, match="`--sigma-psf`"):
            parse_sigma_psf(bad, **kw)
    with pytest.raises(ParameterError, match="a pair SX,SY or 'auto'"):
        parse_sigma_psf("x", auto=True, pair=True)


def test_sigma_psf_option_of_each_command():
    # what each command accepts: process and solve pairs and auto, calibrate auto, theory crlb several numbers
    assert process.SIGMA_PSF.parse("auto") == "auto" and process.SIGMA_PSF.parse("none") is None
    assert process.SIGMA_PSF.parse("0.7,0.8") == (0.7, 0.8)
    assert solve.SIGMA_PSF.parse("0.54,0.64") == (0.54, 0.64) and solve.SIGMA_PSF.parse("auto") == "auto"
    assert calibrate.SIGMA_PSF_FRAMES.parse("auto") == "auto" and calibrate.SIGMA_PSF.parse("0.6") == 0.6
    assert theory.SIGMA_PSF_MANY.parse(["0.49", "0.6"]) == [0.49, 0.6]
    for opt in (render.SIGMA_PSF, calibrate.SIGMA_PSF, theory.SIGMA_PSF):
        with pytest.raises(ParameterError, match="`--sigma-psf`"):
            opt.parse("auto")
    p = argparse.ArgumentParser()
    SigmaPsfOption(auto=True, pair=True).add(p, default="auto")
    assert p.parse_args([]).sigma_psf == "auto" and p.parse_args(["--sigma-psf", "0.5,0.6"]).sigma_psf == "0.5,0.6"


def test_bad_sigma_psf_is_a_clean_cli_error(capsys):
    assert main(["theory", "errors", "--photons", "1e4", "--sigma-psf", "auto"]) == 2
    assert "`--sigma-psf`" in capsys.readouterr().err
    assert main(["theory", "crlb", "--photons", "1e3", "--sigma-psf", "0.49", "0.6", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [r["sigma_psf"] for r in rows] == [0.49, 0.6]


def _camera_args(argv):
    p = argparse.ArgumentParser()
    add_fov(p)
    add_focal_length(p)
    add_pixel_pitch(p)
    return p.parse_args(argv)


def test_camera_from_args():
    shape = (100, 200)
    cam = camera_from_args(_camera_args(["--fov-deg", "10"]), shape)
    assert isinstance(cam, Camera) and cam.fov_deg() == pytest.approx(10.0)
    cam = camera_from_args(_camera_args(["--focal-length-mm", "50", "--pixel-pitch-um", "5"]), shape)
    assert cam.focal_length_px == pytest.approx(1e4)
    assert camera_from_args(_camera_args([]), shape) is None
    with pytest.raises(ParameterError, match="go together"):
        camera_from_args(_camera_args(["--focal-length-mm", "50"]), shape)
    with pytest.raises(ParameterError, match="not both"):
        camera_from_args(_camera_args(["--fov-deg", "10", "--focal-length-mm", "50"]), shape)
    with pytest.raises(ParameterError, match="for --catalog"):
        camera_from_args(_camera_args([]), shape, required_for="for --catalog")


def test_write_json_to_file_and_stdout(tmp_path, capsys):
    write_json(str(tmp_path / "a.json"), {"x": [1, 2]})
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": [1, 2]}
    write_json("-", {"y": None})
    assert json.loads(capsys.readouterr().out) == {"y": None}


def test_every_command_is_registered(capsys):
    names = [m.__name__.rsplit(".", 1)[1] for m in COMMANDS]
    assert names == ["demo", "process", "render", "solve", "calibrate", "database", "study", "theory", "sequence"]
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    text = capsys.readouterr().out
    assert all(n in text for n in names)
    for cmd in ("calibrate", "study", "theory"):  # without a subcommand: the command's help, exit code 2
        assert main([cmd]) == 2
        assert "SUBCOMMAND" in capsys.readouterr().out


def test_count_takes_whole_numbers_in_e_notation():
    from startrack.commands.options import count

    assert count("2001") == 2001 and count("1e9") == 10**9 and count("2.5e3") == 2500 and count("-3") == -3
    for bad in ("2.5", "x", "", "1e-3", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match="whole number"):
            count(bad)


@pytest.mark.parametrize("argv, what", [
    (["render", "--stars", "1e9", "--out", "x.png"], "star"),
    (["study", "run", "--grid", "--trials", "1e12", "--out", "st"], "task"),
    (["calibrate", "model", "--sigma-psf", "0.6", "--nodes", "1e9", "--out", "m"], "n_nodes"),
])
def test_huge_counts_reach_the_memory_guard(argv, what, tmp_path, monkeypatch, capsys):
    """Sizes in e-notation are parsed and then refused by the library's memory guard: one line, exit 2, no file."""
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "would need about" in err and "the limit is" in err and what in err
    assert list(tmp_path.iterdir()) == []


def test_parser_errors_are_one_line(capsys):
    for argv in (["render", "--stars", "2.5", "--out", "x.png"], ["process"], ["bogus"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and ": error: " in err and "--help" in err, err
