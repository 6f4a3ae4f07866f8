"""`startrack process FRAMES... --out DIR` and `startrack solve FRAMES... --out DIR`, through startrack.cli.main."""

from __future__ import annotations

import json

import pytest
from batch_util import make_frames, read_results, strip_times

from startrack.cli import main
from startrack.commands import batching

ARGS = ["--sigma-psf", "0.7", "--fov-deg", "4"]


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return [str(p) for p in make_frames(tmp_path_factory.mktemp("frames"))]


def test_process_many_frames_into_a_folder(frames, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["process", *frames, "--out", str(out), *ARGS]) == 0
    text = capsys.readouterr().out
    assert f"{len(frames)} frame(s): {len(frames)} done now, 0 done before, 0 failed" in text
    assert len(read_results(out)) == len(frames)
    assert main(["process", *frames, "--out", str(out), *ARGS]) == 0   # resumed: nothing to do
    assert f"0 done now, {len(frames)} done before" in capsys.readouterr().out


def test_one_frame_with_out_is_a_batch_of_one(frames, tmp_path, capsys):
    assert main(["process", frames[0], "--out", str(tmp_path / "o"), *ARGS]) == 0
    assert (tmp_path / "o" / "f00.process.json").exists()


def test_a_failed_frame_is_reported_exit_1_and_the_rest_done(frames, tmp_path, capsys):
    bad = tmp_path / "junk.png"
    bad.write_bytes(b"not an image")
    rc = main(["process", frames[0], str(bad), frames[1], "--out", str(tmp_path / "o"), *ARGS])
    cap = capsys.readouterr()
    assert rc == 1
    assert "2 done now, 0 done before, 1 failed" in cap.out
    assert "failed" in cap.err and "junk.png" in cap.err and "FrameError" in cap.err
    assert (tmp_path / "o" / "junk.error.json").exists()


@pytest.mark.parametrize("extra, match", [
    ([], "give `--out DIR`"),                                   # several frames, no folder
    (["--out", "O", "--json", "x.json"], "`--json`"),
    (["--out", "O", "--csv", "x.csv"], "`--csv`"),
    (["--out", "O", "--overlay", "x.png"], "`--overlay`"),
    (["--out", "O", "--address", "127.0.0.1:8786"], "give `--scheduler dask`"),
    (["--out", "O", "--scheduler", "dask", "--address", "127.0.0.1:8786", "--workers", "2"], "`--workers`"),
    (["--out", "O", "--workers", "0"], "`--workers` must be"),
    (["--scheduler", "dask"], "give `--out DIR`"),
])
def test_contradictory_options_exit_2(frames, extra, match, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["process", *frames[:2], *extra, *ARGS]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "O").exists()


def test_bad_frames_and_folders_exit_2(frames, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for argv, match in [
        ([frames[0], frames[0], "--out", str(tmp_path / "o")], "same file"),
        ([frames[0], str(tmp_path / "missing.png"), "--out", str(tmp_path / "o")], "missing.png"),
        ([frames[0], "--out", str(afile)], "is a file"),
        ([frames[0], frames[1], "--out", frames[1]], "inputs"),
    ]:
        assert main(["process", *argv, *ARGS]) == 2, argv
        assert match in capsys.readouterr().err, argv
    assert not (tmp_path / "o").exists()


def test_other_settings_in_the_folder_exit_2(frames, tmp_path, capsys):
    assert main(["process", frames[0], "--out", str(tmp_path / "o"), *ARGS]) == 0
    assert main(["process", frames[0], "--out", str(tmp_path / "o"), *ARGS, "--roi", "5"]) == 2
    assert "other settings" in capsys.readouterr().err


def test_progress_bar_and_no_progress(frames, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(batching, "show_progress", lambda args: not args.no_progress)   # as on a terminal
    assert main(["process", *frames[:3], "--out", str(tmp_path / "a"), *ARGS]) == 0
    err = capsys.readouterr().err
    assert "process" in err and "3/3" in err and "frame" in err
    assert main(["process", *frames[:3], "--out", str(tmp_path / "b"), *ARGS, "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


def test_solve_many_real_frames_as_solve_json(real_dir, tmp_path, capsys):
    names = ["tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff", "tetra3_2019-07-29T204726_Alt60_Azi135_Try1.tiff"]
    paths = [str(real_dir / n) for n in names]
    out = tmp_path / "out"
    assert main(["solve", *paths, "--fov-deg", "11.4", "--out", str(out), "--no-progress"]) == 0
    assert "2 frame(s): 2 done now, 0 done before, 0 failed; 2 solved" in capsys.readouterr().out
    recs = read_results(out, "solve")
    assert sorted(recs) == sorted(n[:-5] for n in names)
    for p in paths:
        assert main(["solve", p, "--fov-deg", "11.4", "--json", "-", "--no-progress"]) == 0
        single = strip_times(json.loads(capsys.readouterr().out))
        rec = dict(recs[p.rsplit("/", 1)[1][:-5]])
        rec.pop("source")
        assert rec == single
        assert rec["solved"] and rec["n_matches"] >= 10


def test_solve_batch_frame_not_solved_is_a_result_exit_1(frames, tmp_path, capsys):
    rc = main(["solve", frames[0], frames[1], "--fov-deg", "10", "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 1
    assert "2 done now, 0 done before, 0 failed; 0 solved" in capsys.readouterr().out
    rec = json.loads((tmp_path / "o" / "f00.solve.json").read_text())
    assert rec["solved"] is False and rec["reason"]


def test_solve_batch_refuses_single_frame_options(frames, tmp_path, capsys):
    for extra, match in [(["--json", "x.json"], "`--json`"), (["--calibrate"], "`--calibrate`"),
                         (["--workers", "2"], "give `--out DIR`")]:
        o = ["--out", str(tmp_path / "o")] if extra[0] != "--workers" else []
        assert main(["solve", *frames[:2], *o, *extra]) == 2
        assert match in capsys.readouterr().err
