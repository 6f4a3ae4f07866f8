"""``startrack solve``: unknown field of view, tolerance, time budget, and the pattern database only when needed."""

from __future__ import annotations

import io
import json
import shutil
import sys

import numpy as np
import pytest

from startrack.attitude.patterns import cached_pattern_files, clear_pattern_cache
from startrack.cli import EXIT_INPUT, main
from startrack.detector import Detector
from startrack.psf import PixelGaussian
from startrack.rendering import render_field, save_render
from startrack.table import Table

FRAME = "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff"
#: tetra3's published solution of this frame: RA, Dec, roll (deg) and horizontal field of view (deg)
PUBLISHED = (172.3689, 57.6493, 303.4220)
PUBLISHED_FOV = 11.42


def _unit(ra_deg, dec_deg):
    ra, dec = np.radians(ra_deg), np.radians(dec_deg)
    return np.array([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)])


def _separation_arcsec(a, b):
    u, v = _unit(*a), _unit(*b)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v)), u @ v)) * 3600.0


def _json(capsys):
    return json.loads(capsys.readouterr().out)


def _field(path, n_stars, seed=3):
    shape = (64, 80)
    det = Detector(shape, read_noise_e=5.0, offset_adu=100.0)
    frame, truth, settings = render_field(shape, n_stars, PixelGaussian(0.8), det, seed, flux_range_e=(2e4, 6e4),
                                          min_separation=12.0)
    return str(save_render(path, frame, truth, settings)[0])


@pytest.fixture()
def fresh_cache(tmp_path, monkeypatch):
    """An empty pattern cache (folder and memory) for one test."""
    monkeypatch.setenv("STARTRACK_CACHE_DIR", str(tmp_path / "cache"))
    clear_pattern_cache(disk=False)
    yield tmp_path / "cache"
    clear_pattern_cache(disk=False)


def test_real_frame_without_fov_finds_it_and_the_published_attitude(real_dir, capsys):
    assert main(["solve", str(real_dir / FRAME), "--json", "-"]) == 0
    out = _json(capsys)
    assert out["solved"] and out["settings"]["fov_deg_nominal"] is None
    assert abs(out["fov_deg"] / PUBLISHED_FOV - 1.0) < 0.005
    assert _separation_arcsec((out["ra_deg"], out["dec_deg"]), PUBLISHED[:2]) < 5.0
    assert abs((out["roll_deg"] - PUBLISHED[2] + 180.0) % 360.0 - 180.0) < 0.01
    # the text says the field of view was found, not given
    assert main(["solve", str(real_dir / FRAME), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "found from the star patterns, no --fov-deg given" in text
    fov_line = next(line for line in text.splitlines() if line.startswith("FOV"))
    assert abs(float(fov_line.split()[1]) / PUBLISHED_FOV - 1.0) < 0.005


def test_real_frame_with_a_fov_8_percent_off_solves_at_the_default_tolerance(real_dir, capsys):
    assert main(["solve", str(real_dir / FRAME), "--fov-deg", f"{PUBLISHED_FOV * 1.08:.4f}", "--json", "-"]) == 0
    out = _json(capsys)
    assert out["solved"] and out["settings"]["fov_tolerance"] == pytest.approx(0.12)
    assert _separation_arcsec((out["ra_deg"], out["dec_deg"]), PUBLISHED[:2]) < 5.0
    # narrowed by the user, the same wrong field of view is not solved, and the reason names it
    assert main(["solve", str(real_dir / FRAME), "--fov-deg", f"{PUBLISHED_FOV * 1.08:.4f}", "--fov-tolerance",
                 "0.02", "--json", "-"]) == 1
    out = _json(capsys)
    assert not out["solved"] and "+- 2%" in out["reason"]


def test_timeout_spent_is_not_solved_with_the_reason(real_dir, capsys):
    assert main(["solve", str(real_dir / FRAME), "--timeout-ms", "1"]) == 1
    text = capsys.readouterr().out
    assert "NOT SOLVED: time budget spent" in text
    assert main(["solve", str(real_dir / FRAME), "--timeout-ms", "1", "--json", "-"]) == 1
    out = _json(capsys)
    assert out["solved"] is False and out["reason"].startswith("time budget spent")
    assert out["settings"]["timeout_ms"] == 1


@pytest.mark.parametrize("value", ["0", "-5", "nan"])
def test_timeout_not_positive_is_one_line_exit_2(tmp_path, capsys, value):
    frame = _field(tmp_path / "f.png", 6)
    assert main(["solve", frame, f"--timeout-ms={value}"]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "`--timeout-ms` must be a number of milliseconds > 0" in err


def test_tolerance_without_fov_is_refused(tmp_path, capsys):
    frame = _field(tmp_path / "f.png", 6)
    assert main(["solve", frame, "--fov-tolerance", "0.05"]) == EXIT_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "`--fov-tolerance`=0.05" in err and "`--fov-deg`" in err


def test_options_reach_the_solver(tmp_path, monkeypatch):
    frame = _field(tmp_path / "f.png", 6)
    seen = []

    class Unsolved:
        solved, reason, epoch = False, "stub", 2000.0

        def to_dict(self):
            return {"solved": False, "reason": self.reason}

    def fake(data, fov_deg, **kw):
        seen.append((fov_deg, kw))
        return Unsolved(), Table({"x": []}, meta={})

    monkeypatch.setattr("startrack.commands.solve.solve_frame", fake)
    assert main(["solve", frame, "--no-progress"]) == 1
    assert main(["solve", frame, "--fov-deg", "11", "--fov-tolerance", "0.03", "--timeout-ms", "250"]) == 1
    (fov0, kw0), (fov1, kw1) = seen
    assert fov0 is None and "fov_tolerance" not in kw0 and "timeout_ms" not in kw0  # the solver's defaults
    assert fov1 == 11.0 and kw1["fov_tolerance"] == 0.03 and kw1["timeout_ms"] == 250.0
    assert kw0["database"].fov_range == (5.0, 30.0)


def test_two_stars_are_not_solved_without_the_database(tmp_path, fresh_cache, monkeypatch, capsys):
    frame = _field(tmp_path / "two.png", 2)

    def forbidden(*a, **k):
        raise AssertionError("the pattern database was asked for")

    monkeypatch.setattr("startrack.commands.solve.pattern_database", forbidden)
    monkeypatch.setattr("startrack.attitude.identification.pattern_database", forbidden)
    assert main(["solve", frame]) == 1
    cap = capsys.readouterr()
    assert "NOT SOLVED: only 2 stars detected" in cap.out and "2 detections" in cap.out
    assert cap.err == ""  # nothing built, nothing said
    assert main(["solve", frame, "--json", "-"]) == 1
    out = _json(capsys)
    assert out["solved"] is False and out["n_detections"] == 2 and "min_matches" in out["reason"]
    assert not fresh_cache.exists() or not any(fresh_cache.rglob("*"))  # no database file appeared


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_building_the_database_is_said_once_on_stderr(tmp_path, fresh_cache, capsys, monkeypatch):
    # 40 deg: a database for 30.8-52 deg, built in about 1 s (the default 5-30 deg takes a few seconds)
    a = _field(tmp_path / "a.png", 8)
    b = str(tmp_path / "b.png")
    shutil.copy(a, b)
    argv = ["solve", a, b, "--fov-deg", "40"]
    assert main(argv + ["--no-progress"]) == 1  # random stars: not solved, but the database was built ...
    assert capsys.readouterr().err == ""  # ... silently with --no-progress
    assert len(cached_pattern_files()) == 1 and cached_pattern_files()[0].parent == fresh_cache / "patterns"
    clear_pattern_cache(disk=False)
    assert main(argv) == 1  # cached on disk: loaded, nothing to say
    assert capsys.readouterr().err == ""
    clear_pattern_cache()
    assert main(argv) == 1  # built again, for the first of the two frames only
    line = "building the pattern database (once, for fields of view 30.8-52 deg, a few seconds) ...\n"
    assert capsys.readouterr().err == line
    # on a terminal the status line gives way to it, and is erased at the end
    clear_pattern_cache()
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    assert main(["solve", a, "--fov-deg", "40"]) == 1
    assert tty.getvalue().startswith("solving a.png: identifying the stars in the catalogue (FOV 40 deg +- 12%)")
    assert "\r\033[K" + line in tty.getvalue() and tty.getvalue().endswith("\r\033[K")
