"""A damaged task journal, Ctrl-C and a wrong output path: the study resumes, or is refused cleanly."""

from __future__ import annotations

import json
import logging
import time
import warnings

import pytest
from study_util import assert_tables_equal, small_cfg

from startrack.errors import StudyError
from startrack.study import StudyConfig, load_study, run_study, schedulers
from startrack.study.aggregate import result_problem
from startrack.study.engine import run_task


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run: its table, results.csv bytes and journal lines."""
    out = tmp_path_factory.mktemp("ref") / "s"
    res = run_study(small_cfg(), out)
    assert res.complete
    return res.table, (out / "results.csv").read_bytes(), (out / "tasks.jsonl").read_text().splitlines()


def partial_folder(tmp_path, n=3):
    out = tmp_path / "s"
    r = run_study(small_cfg(), out, max_tasks=n)
    assert not r.complete and r.n_tasks_run == n
    return out


def resume_expecting_warning(out, match):
    with pytest.warns(RuntimeWarning, match=match):
        return run_study(small_cfg(), out)


def journal(out):
    return (out / "tasks.jsonl").read_text().splitlines()


def test_every_fresh_result_passes_the_check():
    for cfg in (small_cfg(), small_cfg(scenario="tracking"),
                small_cfg(scenario="frame", n_trials=40, block_size=20, roi=[5], sigma_psf=[0.9]),
                small_cfg(estimators=["cog", {"name": "cog_threshold", "settings": {"k_sigma": 3.0}}])):
        d = cfg.to_dict()
        for t in cfg.tasks()[:2]:
            assert result_problem(cfg, t, run_task(d, t)) == ""


@pytest.mark.parametrize("damage, why", [
    (lambda rec: {"id": rec["id"], "result": {"cells": rec["result"]["cells"]}}, "`offsets`"),
    (lambda rec: {"id": rec["id"], "result": {"offsets": rec["result"]["offsets"]}}, "`cells`"),
    (lambda rec: {"id": rec["id"], "result": {**rec["result"], "cells": {}}}, "`cells` does not match"),
    (lambda rec: {"id": rec["id"], "result": [1, 2, 3]}, "not an object"),
    (lambda rec: {"id": rec["id"], "result": {**rec["result"], "cells": {
        k: {q: v for q, v in c.items() if q != "s2"} for k, c in rec["result"]["cells"].items()}}}, "power sums"),
    (lambda rec: {"id": rec["id"], "result": {**rec["result"], "cells": {
        k: {**c, "n_ok": c["n_ok"] + 1} for k, c in rec["result"]["cells"].items()}}}, "summing to 400"),
    (lambda rec: {"id": rec["id"], "result": {**rec["result"], "cells": {
        k: {**c, "n_ok": "400"} for k, c in rec["result"]["cells"].items()}}}, "`n_ok`"),
    (lambda rec: {"ident": rec["id"]}, "not a record"),
    (lambda rec: [rec], "not a record"),
    (lambda rec: {"id": "s=7.0|np=1000.0|rn=10.0|b=0", "result": rec["result"]}, "not a task of this configuration"),
    (lambda rec: {"id": 17, "result": rec["result"]}, "not a task of this configuration"),
])
def test_wrong_structure_is_skipped_and_recomputed(tmp_path, reference, damage, why):
    ref_table, ref_csv, _ = reference
    out = partial_folder(tmp_path)
    lines = journal(out)
    lines[1] = json.dumps(damage(json.loads(lines[1])))
    (out / "tasks.jsonl").write_text("\n".join(lines) + "\n")
    res = resume_expecting_warning(out, f"line 2: .*{why}.*run again")
    assert res.complete and res.n_tasks_run == len(small_cfg().tasks()) - 2
    assert_tables_equal(res.table, ref_table)
    assert (out / "results.csv").read_bytes() == ref_csv
    # the bad line is set aside, the journal is clean: a second resume is silent
    assert (out / "tasks.rejected.jsonl").read_text().splitlines() == [lines[1]]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert run_study(small_cfg(), out).n_tasks_run == 0
        assert_tables_equal(load_study(out).table, ref_table)


@pytest.mark.parametrize("junk", ["not json at all", "{\"id\": ", "\x00\x01\x02", "[1, 2", "null", "42"])
def test_non_json_lines_in_the_middle(tmp_path, reference, junk, caplog):
    ref_table, ref_csv, _ = reference
    out = partial_folder(tmp_path)
    lines = journal(out)
    (out / "tasks.jsonl").write_text("\n".join([lines[0], junk, *lines[1:]]) + "\n")
    with caplog.at_level(logging.WARNING, logger="startrack.study.runner"):
        res = resume_expecting_warning(out, "skipped 1 damaged line.*line 2")
    assert "skipped 1 damaged line" in caplog.text
    assert res.n_tasks_run == len(small_cfg().tasks()) - 3
    assert (out / "results.csv").read_bytes() == ref_csv


def test_binary_garbage_lines(tmp_path, reference):
    ref_table, ref_csv, _ = reference
    out = partial_folder(tmp_path)
    with open(out / "tasks.jsonl", "ab") as fh:
        fh.write(b"\xff\xfe\x80garbage\n\x89PNG\r\n")
    res = resume_expecting_warning(out, "skipped 2 damaged line.*not JSON")
    assert (out / "results.csv").read_bytes() == ref_csv
    assert res.n_tasks_run == len(small_cfg().tasks()) - 3


def test_many_bad_lines_one_warning(tmp_path, reference):
    _, ref_csv, _ = reference
    out = partial_folder(tmp_path, n=2)
    with open(out / "tasks.jsonl", "a") as fh:
        fh.write("x\n" * 50)
    with pytest.warns(RuntimeWarning) as rec:
        run_study(small_cfg(), out)
    assert len(rec) == 1 and "skipped 50 damaged line" in str(rec[0].message)
    assert (out / "results.csv").read_bytes() == ref_csv


@pytest.mark.parametrize("tail", ['{"id": "s=0.9|np=1000.0|rn=10.0|b=2", "resu', "{", "\x00" * 7, '{"id": 1}'])
def test_truncated_last_line_is_dropped_silently(tmp_path, reference, tail):
    ref_table, ref_csv, _ = reference
    out = partial_folder(tmp_path)
    with open(out / "tasks.jsonl", "a") as fh:
        fh.write(tail)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # what an interruption leaves is expected: no warning
        res = run_study(small_cfg(), out)
    assert res.n_tasks_run == len(small_cfg().tasks()) - 3
    assert (out / "results.csv").read_bytes() == ref_csv
    assert all(json.loads(x) for x in journal(out))


def test_complete_last_line_without_newline_is_kept(tmp_path, reference):
    _, ref_csv, _ = reference
    out = partial_folder(tmp_path)
    text = (out / "tasks.jsonl").read_text()
    (out / "tasks.jsonl").write_text(text.rstrip("\n"))
    res = run_study(small_cfg(), out)
    assert res.n_tasks_run == len(small_cfg().tasks()) - 3  # the last task is not run again
    assert (out / "results.csv").read_bytes() == ref_csv
    assert len(journal(out)) == len(small_cfg().tasks())


def test_load_study_warns_and_leaves_the_folder_alone(tmp_path, reference):
    ref_table, _, _ = reference
    out = tmp_path / "s"
    run_study(small_cfg(), out)
    with open(out / "tasks.jsonl", "a") as fh:
        fh.write('{"id": "s=0.5|np=1000.0|rn=10.0|b=0", "result": {}}\n')
    before = (out / "tasks.jsonl").read_bytes()
    with pytest.warns(RuntimeWarning, match="skipped 1 damaged line"):
        res = load_study(out)
    assert res.complete
    assert_tables_equal(res.table, ref_table)
    assert (out / "tasks.jsonl").read_bytes() == before
    assert not (out / "tasks.rejected.jsonl").exists()


class Interrupt:
    """A run_task that raises KeyboardInterrupt at its `at`-th call (as Ctrl-C would)."""

    def __init__(self, at):
        self.at, self.calls = at, 0

    def __call__(self, cfgd, task):
        self.calls += 1
        if self.calls == self.at:
            raise KeyboardInterrupt
        return run_task(cfgd, task)


def test_ctrl_c_leaves_the_folder_resumable(tmp_path, reference, monkeypatch):
    ref_table, ref_csv, ref_lines = reference
    out = tmp_path / "s"
    monkeypatch.setattr(schedulers, "run_task", Interrupt(at=4))
    with pytest.raises(KeyboardInterrupt):
        run_study(small_cfg(), out)
    assert len(journal(out)) == 3
    assert journal(out) == ref_lines[:3]  # the finished tasks, whole lines, in order
    assert not load_study(out).complete
    monkeypatch.setattr(schedulers, "run_task", Interrupt(at=2))  # interrupted again, during the resume
    with pytest.raises(KeyboardInterrupt):
        run_study(small_cfg(), out)
    assert len(journal(out)) == 4
    monkeypatch.setattr(schedulers, "run_task", run_task)
    res = run_study(small_cfg(), out)
    assert res.complete and res.n_tasks_run == len(small_cfg().tasks()) - 4
    assert (out / "results.csv").read_bytes() == ref_csv
    assert_tables_equal(res.table, ref_table)


def test_ctrl_c_on_dask_leaves_the_folder_resumable(tmp_path, reference):
    pytest.importorskip("distributed")
    _, ref_csv, _ = reference
    out = tmp_path / "d"

    def cb(done, total):  # Ctrl-C arrives in the main thread while the cluster works
        if done == 2:
            raise KeyboardInterrupt

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        run_study(small_cfg(), out, scheduler="dask", n_workers=2, processes=False, callback=cb)
    assert time.monotonic() - t0 < 30  # the cluster is closed, not left waiting
    assert len(journal(out)) == 2
    res = run_study(small_cfg(), out)
    assert res.complete and res.n_tasks_run == len(small_cfg().tasks()) - 2
    assert (out / "results.csv").read_bytes() == ref_csv


def test_ctrl_c_while_writing_a_line(tmp_path, reference, monkeypatch):
    """An interruption in the middle of appending a line leaves a cut line; the resume drops it."""
    _, ref_csv, _ = reference
    out = partial_folder(tmp_path, n=2)
    real_dumps = json.dumps
    state = {"n": 0}

    def dumps(obj, *a, **kw):
        s = real_dumps(obj, *a, **kw)
        if isinstance(obj, dict) and "result" in obj:
            state["n"] += 1
            if state["n"] == 2:
                with open(out / "tasks.jsonl", "a") as fh:
                    fh.write(s[: len(s) // 2])
                raise KeyboardInterrupt
        return s

    monkeypatch.setattr("startrack.study.runner.json.dumps", dumps)
    with pytest.raises(KeyboardInterrupt):
        run_study(small_cfg(), out)
    monkeypatch.setattr("startrack.study.runner.json.dumps", real_dumps)
    assert not (out / "tasks.jsonl").read_text().endswith("\n")
    res = run_study(small_cfg(), out)
    assert res.complete
    assert (out / "results.csv").read_bytes() == ref_csv


def test_out_dir_is_an_existing_file(tmp_path):
    f = tmp_path / "results.txt"
    f.write_text("keep me\n")
    with pytest.raises(StudyError, match="`out_dir` .*results.txt.* is an existing file, not a folder") as info:
        run_study(small_cfg(), f)
    assert isinstance(info.value, OSError)  # what was raised before (FileExistsError) is still caught by OSError
    assert f.read_text() == "keep me\n"
    with pytest.raises(StudyError, match="cannot use the study folder .*`out_dir`"):
        run_study(small_cfg(), f / "sub")
    assert f.read_text() == "keep me\n"


def test_journal_is_a_folder_and_config_not_an_object(tmp_path):
    out = tmp_path / "s"
    run_study(small_cfg(n_trials=400), out)
    (out / "tasks.jsonl").unlink()
    (out / "tasks.jsonl").mkdir()
    with pytest.raises(StudyError, match="is a folder, not the task journal"):
        run_study(small_cfg(n_trials=400), out)
    out2 = tmp_path / "t"
    out2.mkdir()
    (out2 / "config.json").write_text("[1, 2]\n")
    with pytest.raises(StudyError, match="config.json that is not a study configuration"):
        run_study(small_cfg(), out2)
    with pytest.raises(StudyError, match="is not a study folder"):
        load_study(out2)


def test_config_round_trip_unchanged():
    # the journal check uses the labels of the configuration read back from config.json
    cfg = small_cfg(estimators=["cog", {"name": "cog_threshold", "settings": {"k_sigma": 3.0}}])
    assert StudyConfig.from_dict(cfg.to_dict()).config_hash() == cfg.config_hash()


def test_disk_full_while_appending(tmp_path, reference, monkeypatch):
    """An OSError writing the journal (a full disk, a read-only folder): StudyError (also an OSError), resumable."""
    import errno

    from startrack.study import runner

    _, ref_csv, _ = reference
    out = partial_folder(tmp_path, n=2)
    real_open = open

    def full_open(path, mode="r", *a, **kw):
        if "a" in mode:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, mode, *a, **kw)

    monkeypatch.setattr(runner, "open", full_open, raising=False)
    with pytest.raises(StudyError, match="cannot append to .*tasks.jsonl.*No space left.*run again to resume") as info:
        run_study(small_cfg(), out)
    assert isinstance(info.value, OSError)
    assert len(journal(out)) == 2
    monkeypatch.undo()
    res = run_study(small_cfg(), out)
    assert res.complete and (out / "results.csv").read_bytes() == ref_csv
