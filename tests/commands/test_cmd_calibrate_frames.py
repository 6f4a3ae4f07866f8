"""``startrack calibrate dark|flat`` and ``startrack process --dark --flat --cosmic-rays`` (through cli.main)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from robustness_util import hot_pixels, prnu_map, record, star_field, tracks

from startrack.acquire.master_files import load_master
from startrack.cli import main
from startrack.flags import Flag
from startrack.io import write_frame

SHAPE = (160, 200)


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """Darks with hot pixels, flats through a 3 % PRNU, and a star frame with both and sharp hits."""
    d = tmp_path_factory.mktemp("masters")
    rng = np.random.default_rng(31)
    hot, extra = hot_pixels(SHAPE, 2e-3, rng, rate_e=(300.0, 3000.0))
    resp = prnu_map(SHAPE, 0.03, rng)
    darks = [d / f"dark{i}.tif" for i in range(5)]
    for p in darks:
        write_frame(p, record(extra, rng))
    flats = [d / f"flat{i}.tif" for i in range(5)]
    for p in flats:
        write_frame(p, record(20000 * resp + extra, rng))
    mean, truth = star_field(SHAPE, 25, 0.85, rng)
    write_frame(d / "stars.tif", record(mean * resp + extra + tracks(SHAPE, 15, rng), rng))
    truth.to_csv(d / "truth.csv")
    return d, darks, flats, hot


def _run(args, capsys):
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_dark_flat_and_process(frames, capsys, tmp_path):
    d, darks, flats, hot = frames
    rc, out, _ = _run(["calibrate", "dark", *map(str, darks), "--out", str(tmp_path / "mdark"), "--json"], capsys)
    assert rc == 0
    summary = json.loads(out)
    assert summary["n_frames"] == 5 and summary["n_defects"] >= 0.5 * hot.sum()
    assert (tmp_path / "mdark.tif").is_file() and (tmp_path / "mdark.json").is_file()
    md = load_master(tmp_path / "mdark", "dark")
    np.testing.assert_array_equal(md.defects[hot], load_master(tmp_path / "mdark.json", "dark").defects[hot])
    assert md.defects.sum() == summary["n_defects"] and md.n_frames == 5
    rc, out, _ = _run(["calibrate", "flat", *map(str, flats), "--dark", str(tmp_path / "mdark"),
                       "--out", str(tmp_path / "mflat"), "--json"], capsys)
    assert rc == 0 and json.loads(out)["n_frames"] == 5
    mf = load_master(tmp_path / "mflat.tif", "flat")
    assert abs(float(np.median(mf.response)) - 1) < 1e-3

    common = ["process", str(d / "stars.tif"), "--sigma-psf", "0.85", "--truth", str(d / "truth.csv"), "--json", "-"]
    rc, out, _ = _run(common, capsys)
    plain = json.loads(out)
    rc, out, _ = _run([*common, "--dark", str(tmp_path / "mdark"), "--flat", str(tmp_path / "mflat"),
                       "--cosmic-rays", "reject"], capsys)
    assert rc == 0
    fixed = json.loads(out)
    n_false = [sum(s["truth_id"] < 0 for s in r["stars"]) for r in (plain, fixed)]
    assert n_false[0] >= 10 and n_false[1] <= 1
    assert fixed["accuracy"]["completeness"] == 1.0
    assert fixed["accuracy"]["rms_x"] < plain["accuracy"]["rms_x"] or n_false[1] < n_false[0]

    # the same masters over a batch (--out DIR): each frame's result equals the single-frame run's; a frame of
    # another shape fails on its own; a missing master is refused before any frame
    other = tmp_path / "other.tif"
    write_frame(other, np.full((SHAPE[0] // 2, SHAPE[1]), 100, np.uint16))
    masters = ["--dark", str(tmp_path / "mdark"), "--flat", str(tmp_path / "mflat"), "--cosmic-rays", "reject"]
    rc, _, err = _run(["process", str(d / "stars.tif"), str(other), "--sigma-psf", "0.85", "--out",
                       str(tmp_path / "batch"), "--no-progress", *masters], capsys)
    assert rc == 1 and "other.tif: ShapeError" in err
    rec = json.loads((tmp_path / "batch" / "stars.process.json").read_text())
    keys = rec["stars"][0].keys()  # the single-frame run also has the truth columns and the UNMATCHED flag

    def alone(star):
        return {k: (star[k] & ~int(Flag.UNMATCHED) if k == "flags" else star[k]) for k in keys}

    assert rec["stars"] == [alone(star) for star in fixed["stars"]]
    assert "ShapeError" in (tmp_path / "batch" / "other.error.json").read_text()
    rc, _, err = _run(["process", str(d / "stars.tif"), "--out", str(tmp_path / "batch2"), "--dark",
                       str(tmp_path / "nothing")], capsys)
    assert rc == 2 and "no such master" in err and not (tmp_path / "batch2" / "stars.process.json").exists()


def test_bad_input_is_one_line_and_exit_2(frames, capsys, tmp_path):
    d, darks, flats, _ = frames
    cases = [
        (["calibrate", "dark", str(darks[0]), "--out", str(tmp_path / "x")], "1 frame"),
        (["calibrate", "dark", str(darks[0]), str(darks[1]), str(darks[0]), "--out", str(tmp_path / "x")],
         "same file"),
        (["calibrate", "dark", *map(str, darks[:3]), "--out", str(darks[0])], "one of the command's inputs"),
        (["calibrate", "dark", *map(str, darks[:3]), "--out", str(tmp_path)], "folder"),
        (["calibrate", "flat", *map(str, flats[:3]), "--low", "-0.2", "--out", str(tmp_path / "f")], "`low`"),
        (["calibrate", "flat", *map(str, flats[:3]), "--low", "1.5", "--out", str(tmp_path / "f")], "`low`"),
        (["calibrate", "flat", *map(str, flats[:3]), "--dark", str(tmp_path / "nothing"), "--out",
          str(tmp_path / "f")], "nothing"),
        (["process", str(d / "stars.tif"), "--dark", str(tmp_path / "nothing")], "--dark"),
        (["process", str(d / "stars.tif"), "--cosmic-rays", "maybe"], "--cosmic-rays"),
    ]
    for args, text in cases:
        rc, out, err = _run(args, capsys)
        assert rc == 2, args
        assert text in err and len(err.strip().splitlines()) == 1, (args, err)
    # a flat of another shape, a flat given as a dark, a flat with zeros
    other = tmp_path / "small.tif"
    write_frame(other, np.ones((10, 10), np.float32))
    rc, _, err = _run(["process", str(d / "stars.tif"), "--flat", str(other)], capsys)
    assert rc == 2 and "`flat` has shape" in err
    zero = tmp_path / "zero.tif"
    write_frame(zero, np.zeros(SHAPE, np.float32))
    rc, _, err = _run(["process", str(d / "stars.tif"), "--flat", str(zero)], capsys)
    assert rc == 2 and "response <= 0" in err
    rc, _, _ = _run(["calibrate", "flat", *map(str, flats[:3]), "--out", str(tmp_path / "f3")], capsys)
    assert rc == 0
    rc, _, err = _run(["process", str(d / "stars.tif"), "--dark", str(tmp_path / "f3")], capsys)
    assert rc == 2 and "master flat, not a dark" in err
    # nothing was overwritten
    assert all(p.stat().st_size > 0 for p in darks)
