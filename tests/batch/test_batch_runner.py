"""run_batch / process_batch: one result per frame, resumable, the same results whatever runs them."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from batch_util import SETTINGS, InterruptingJob, make_frames, read_results, strip_times

from startrack.batch import BatchFolder, ProcessJob, camera_for_shape, process_batch, result_names, run_batch
from startrack.cli import main
from startrack.errors import ParameterError
from startrack.io import read_frame
from startrack.pipeline import process_frame, table_records

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return make_frames(tmp_path_factory.mktemp("frames"))


@pytest.fixture(scope="module")
def serial(frames, tmp_path_factory):
    """The serial run (this process, one frame after another) and its results."""
    out = tmp_path_factory.mktemp("serial") / "out"
    res = process_batch(frames, out, camera={"fov_deg": 4.0}, **SETTINGS)
    return res, read_results(out)


def test_one_result_per_frame_as_process_frame_gives(frames, serial):
    res, recs = serial
    assert res.complete and res.n_run == len(frames) and res.n_skipped == 0
    assert sorted(recs) == [p.stem for p in frames]
    for p in frames:  # an independent reference: process_frame on the frame read here
        frame = read_frame(p)
        stars = process_frame(frame, camera=camera_for_shape({"fov_deg": 4.0}, frame.shape), **SETTINGS)
        rec = recs[p.stem]
        assert rec["shape"] == list(frame.shape)   # mixed shapes, each processed on its own
        assert rec["n_stars"] == len(stars) == 6
        assert rec["stars"] == strip_times(json.loads(json.dumps(table_records(stars))))
        assert rec["camera"]["shape"] == list(frame.shape)   # a camera of the frame's own shape
        assert rec["source"]["size"] == p.stat().st_size
    assert res.table["n_stars"].tolist() == [6] * len(frames)
    assert np.all(res.table["time_s"] > 0)


def test_result_file_is_what_process_json_writes(frames, serial, tmp_path, capsys):
    _, recs = serial
    p = frames[2]
    assert main(["process", str(p), "--sigma-psf", "0.7", "--fov-deg", "4", "--json", "-"]) == 0
    single = strip_times(json.loads(capsys.readouterr().out))
    rec = dict(recs[p.stem])
    rec.pop("source")
    single.pop("frame"), rec.pop("frame")   # the batch records the absolute path
    assert rec == single


def test_process_pool_identical_to_serial(frames, serial, tmp_path):
    res = process_batch(frames, tmp_path / "pool", camera={"fov_deg": 4.0}, n_workers=2, **SETTINGS)
    assert res.complete and res.n_run == len(frames)
    assert read_results(tmp_path / "pool") == serial[1]


def test_rerun_skips_done_frames_and_redoes_changed_ones(frames, tmp_path):
    fr = [tmp_path / p.name for p in frames[:3]]
    for a, b in zip(frames, fr):
        b.write_bytes(a.read_bytes())
    out = tmp_path / "out"
    process_batch(fr, out, **SETTINGS)
    before = (out / "f01.process.json").stat().st_mtime_ns
    again = process_batch(fr, out, **SETTINGS)
    assert again.n_skipped == 3 and again.n_run == 0
    assert again.table["status"].tolist() == ["skipped"] * 3 and again.table["n_stars"].tolist() == [6] * 3
    assert (out / "f01.process.json").stat().st_mtime_ns == before
    fr[1].write_bytes(frames[4].read_bytes())     # another frame under the same name: done again
    third = process_batch(fr, out, **SETTINGS)
    assert third.table["status"].tolist() == ["skipped", "done", "skipped"]


def test_keyboard_interrupt_keeps_finished_frames_and_rerun_finishes(frames, serial, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_batch(frames, out, InterruptingJob(stop_at=frames[3].stem, inner=ProcessJob(
            settings=SETTINGS, camera={"fov_deg": 4.0})))
    assert sorted(p.name for p in out.glob("*.process.json")) == [f"{p.stem}.process.json" for p in frames[:3]]
    res = process_batch(frames, out, camera={"fov_deg": 4.0}, **SETTINGS)
    assert res.n_skipped == 3 and res.n_run == 3 and res.complete
    assert read_results(out) == serial[1]


def test_kill_mid_run_then_rerun_finishes_the_rest(frames, tmp_path):
    """SIGKILL of a running batch (0.3 s per frame) leaves whole result files only; a rerun finishes the rest."""
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), str(HERE.parents[1])]))
    log = tmp_path / "stderr.txt"
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, str(HERE / "batch_util.py"), str(out), *map(str, frames)],
                                env=env, stdout=subprocess.DEVNULL, stderr=err)
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob("*.process.json"))) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    n_before = len(list(out.glob("*.process.json")))
    assert 2 <= n_before < len(frames), log.read_text()[-2000:]
    for p in out.glob("*.process.json"):   # every file there is whole
        json.loads(p.read_text())
    res = process_batch(frames, out, **SETTINGS)
    assert res.complete and res.n_skipped == n_before and res.n_run == len(frames) - n_before
    ref = process_batch(frames, tmp_path / "ref", **SETTINGS)
    assert ref.n_run == len(frames)
    assert read_results(out) == read_results(tmp_path / "ref")


def test_failed_frame_is_reported_and_the_rest_go_on(frames, tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"\x89PNG not really" * 10)
    empty = tmp_path / "empty.tiff"
    empty.write_bytes(b"")
    fr = [frames[0], bad, frames[1], empty]
    out = tmp_path / "out"
    res = process_batch(fr, out, **SETTINGS)
    assert res.table["status"].tolist() == ["done", "failed", "done", "failed"]
    assert res.n_failed == 2 and not res.complete
    err = json.loads((out / "broken.error.json").read_text())
    assert err["error"] == "FrameError" and err["kind"] == "input" and "broken.png" in err["message"]
    assert "FrameError" in res.table["error"][1] and res.table["error"][0] == ""
    assert json.loads((out / "empty.error.json").read_text())["error"] == "FrameError"
    assert "\n" not in res.table["error"][3]   # one line in the summary
    assert res.result_paths()[1] is None and res.result_paths()[0].exists()
    summary = (out / "summary.csv").read_text().splitlines()
    assert summary[0].startswith("name,frame,status,time_s,error,n_stars") and len(summary) == 5
    bad.write_bytes(frames[2].read_bytes())       # fixed: the failed frame runs again, its error record goes
    again = process_batch(fr, out, **SETTINGS)
    assert again.table["status"].tolist() == ["skipped", "done", "skipped", "failed"]
    assert not (out / "broken.error.json").exists() and (out / "broken.process.json").exists()


def test_folder_of_other_settings_or_a_file_is_refused(frames, tmp_path):
    out = tmp_path / "out"
    process_batch(frames[:1], out, **SETTINGS)
    with pytest.raises(ParameterError, match="other settings"):
        process_batch(frames[:1], out, **dict(SETTINGS, roi=5))
    with pytest.raises(ParameterError, match="other settings"):
        process_batch(frames[:1], out, camera={"fov_deg": 3.0}, **SETTINGS)
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(ParameterError, match="is a file"):
        process_batch(frames[:1], f, **SETTINGS)


@pytest.mark.parametrize("frames_arg, match", [
    ([], "at least one frame"),
    ([1.5], "file paths"),
    (["a/f.png", "b/f.png"], "same result file"),
    (["f.png", "f.tiff"], "same result file"),
])
def test_bad_frame_lists(frames_arg, match, tmp_path):
    with pytest.raises(ParameterError, match=match):
        process_batch(frames_arg, tmp_path / "out", **SETTINGS)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("kw, match", [
    (dict(scheduler="spark"), "`scheduler`"),
    (dict(n_workers=0), "`n_workers`"),
    (dict(address="127.0.0.1:8786"), "scheduler='dask'"),
    (dict(scheduler="dask", address="127.0.0.1:8786", n_workers=2), "`n_workers`"),
    (dict(scheduler="dask", address="no port"), "`address`"),
    (dict(connect_timeout=0), "`connect_timeout`"),
])
def test_bad_scheduler_options_refused_before_anything_runs(frames, kw, match, tmp_path):
    with pytest.raises(ParameterError, match=match):
        process_batch(frames[:1], tmp_path / "out", **kw, **SETTINGS)
    assert not (tmp_path / "out").exists()


def test_job_settings_checked():
    with pytest.raises(ParameterError, match="per frame"):
        ProcessJob(settings={"camera": None})
    with pytest.raises(ParameterError, match="`camera`"):
        ProcessJob(camera={"fov_deg": 4.0, "focal_length_mm": 20.0})
    with pytest.raises(ParameterError, match="`camera` takes"):
        ProcessJob(camera={"fov": 4.0})
    assert camera_for_shape({"focal_length_mm": 20.0, "pixel_pitch_um": 5.0}, (100, 200)).shape == (100, 200)
    assert result_names(["a/x.png", "b/y.png"]) == ["x", "y"]


def test_folder_with_unreadable_batch_json_refused(tmp_path):
    (tmp_path / "batch.json").write_text("{not json")
    with pytest.raises(ParameterError, match="unreadable"):
        BatchFolder(tmp_path, "process", {"kind": "process"})
