"""Running a study: schedulers, the output folder, interruption and resume (startrack.study.runner)."""

from __future__ import annotations

import pytest
from study_util import assert_tables_equal, small_cfg

from startrack.errors import StudyError
from startrack.study import load_study, run_study, runner
from startrack.study.schedulers import run_local


def test_bad_scheduler_and_max_tasks():
    with pytest.raises(StudyError, match="`scheduler`"):
        run_study(small_cfg(), scheduler="slurm")
    with pytest.raises(StudyError, match="`max_tasks`"):
        run_study(small_cfg(), max_tasks=-1)


def test_interrupt_and_resume(tmp_path):
    cfg = small_cfg()
    ref = run_study(cfg).table
    out = tmp_path / "s"
    r1 = run_study(cfg, out, max_tasks=2)
    assert not r1.complete and r1.n_tasks_run == 2
    lines = (out / "tasks.jsonl").read_text().splitlines()
    assert len(lines) == 2

    class Stop(Exception):
        pass

    def cb(done, total):
        if done >= 4:
            raise Stop

    with pytest.raises(Stop):
        run_study(cfg, out, callback=cb)
    # a line cut short by a crash is ignored and its task runs again
    with open(out / "tasks.jsonl", "a") as fh:
        fh.write('{"id": "s=0.9|np=1000.0|rn=10.0|b=2", "resu')
    r3 = run_study(cfg, out)
    assert r3.complete and r3.n_tasks_run == len(cfg.tasks()) - 4
    assert_tables_equal(r3.table, ref)
    assert_tables_equal(load_study(out).table, ref)
    assert (out / "minima.csv").exists()
    r4 = run_study(cfg, out)  # nothing left to do
    assert r4.n_tasks_run == 0
    assert_tables_equal(r4.table, ref)


def test_refuse_other_configuration(tmp_path):
    run_study(small_cfg(n_trials=400), tmp_path / "s")
    with pytest.raises(StudyError, match="different configuration"):
        run_study(small_cfg(n_trials=800), tmp_path / "s")


def test_results_do_not_depend_on_task_order(tmp_path, monkeypatch):
    cfg = small_cfg()
    ref = run_study(cfg).table
    monkeypatch.setattr(runner, "run_local", lambda c, todo, d, s: run_local(c, list(reversed(todo)), d, s))
    assert_tables_equal(run_study(cfg).table, ref)
