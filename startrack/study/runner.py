"""Running a study: the output folder (configuration, one line per finished task, resume), the results.

:func:`run_study` validates the configuration and the estimators, skips the
tasks already finished in the output folder, runs the rest on a scheduler
(:mod:`startrack.study.schedulers`), appends each finished task to
``tasks.jsonl`` as it completes, and sums everything into the results table
(:func:`startrack.study.aggregate.aggregate`). A study started again on the
same folder resumes; a folder holding another configuration is refused.
"""

from __future__ import annotations

__all__ = ["StudyResult", "run_study", "load_study", "simulate_errors", "study_minima"]

import json
import logging
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from startrack.errors import StudyError
from startrack.study.aggregate import aggregate, result_problem
from startrack.study.config import StudyConfig, task_id
from startrack.study.engine import block_rng, build_estimator, check_estimators, extract_rois, render_block
from startrack.study.minima import find_minima
from startrack.study.schedulers import (
    DEFAULT_CONNECT_TIMEOUT,
    SCHEDULERS,
    check_address,
    check_timeout,
    check_workers,
    run_dask,
    run_local,
)
from startrack.table import Table, atomic_write_bytes, atomic_write_text

log = logging.getLogger(__name__)


class _FolderError(StudyError, OSError):
    """The study folder cannot be created, read or written (also an OSError, as the failure under it was)."""


@dataclass
class StudyResult:
    """Results of a study.

    Attributes
    ----------
    table : Table
        One row per (estimator, roi, sigma_psf, n_photons, read_noise_e, smear_px); see
        :func:`run_study` for the columns.
    config : StudyConfig
    complete : bool
        False when the run stopped early (``max_tasks``); the table then holds
        the trials finished so far.
    n_tasks_run : int
        Tasks computed in this call (not read back from the folder).
    wall_s : float
        Wall time of this call, s.
    """

    table: Table
    config: StudyConfig
    complete: bool
    n_tasks_run: int = 0
    wall_s: float = 0.0

    def minima(self, **kw) -> Table:
        """:func:`~startrack.study.find_minima` of the table (keywords passed on), per streak length.

        With more than one streak length the minima of each length are
        stacked, with a ``smear_px`` column.
        """
        return study_minima(self.table, **kw)


def study_minima(table: Table, **kw) -> Table:
    """:func:`~startrack.study.find_minima` of a results table, once per streak length ``smear_px``.

    One length (or a table without the column): exactly ``find_minima(table)``.
    Several: the minima of each length in turn, with a ``smear_px`` column
    (px) after ``read_noise_e``.
    """
    if "smear_px" not in table or len(table) == 0:
        return find_minima(table, **kw)
    lengths = sorted({float(x) for x in table["smear_px"]})
    if len(lengths) == 1:
        return find_minima(table, **kw)
    parts = []
    for length in lengths:
        sub = table[np.asarray(table["smear_px"], dtype=float) == length]
        m = find_minima(sub, **kw)
        cols = {}
        for c in m.colnames:
            cols[c] = m[c]
            if c == "read_noise_e":
                cols["smear_px"] = np.full(len(m), length)
        parts.append(cols)
    names = list(parts[0])
    return Table({c: np.concatenate([np.asarray(p[c]) for p in parts]) for c in names})


def run_study(config, out_dir=None, *, scheduler: str = "local", address=None, n_workers=None,
              processes: bool = True, connect_timeout: float = DEFAULT_CONNECT_TIMEOUT, progress: bool = False,
              max_tasks=None, callback=None) -> StudyResult:
    """Run (or resume) a study and return its results table.

    Parameters
    ----------
    config : StudyConfig or dict
    out_dir : path, optional
        Folder for config.json, tasks.jsonl (one line per finished task,
        written as it completes), results.csv and minima.csv. A folder with
        another configuration is refused. Without it nothing is written.
        A line of tasks.jsonl that cannot be used (not JSON, not a task of
        this configuration, a result of the wrong structure) is skipped with
        a RuntimeWarning, set aside in tasks.rejected.jsonl, and its task
        runs again; a last line cut short by an interruption is dropped.
    scheduler : {"local", "dask"}
        "local" runs the tasks in this process; "dask" on dask.distributed: a
        LocalCluster of `n_workers` processes (threads with
        ``processes=False``), or the cluster at `address`.
    address : str, optional
        Scheduler of an existing Dask cluster, ``"tcp://host:port"`` or
        ``"host:port"``.
    n_workers : int, optional
        Workers of the LocalCluster, 1 to
        :data:`~startrack.study.schedulers.MAX_LOCAL_WORKERS` (default 2).
    connect_timeout : float
        Seconds (default 3) to wait for the scheduler at `address` to answer
        as a Dask scheduler, then for it to have a worker; also how long a
        running Dask study tolerates a cluster without any worker, s.
    progress : bool
        Show a tqdm progress bar (off by default; the CLI turns it on).
    max_tasks : int, optional
        Stop after computing this many tasks (the result is then incomplete;
        run again to resume).
    callback : callable, optional
        ``callback(n_done, n_total)`` after each task is written; an exception
        it raises stops the study (finished tasks stay written).

    Returns
    -------
    StudyResult
        ``table`` columns: scenario, estimator (label), name, roi, sigma_psf,
        n_photons, read_noise_e, smear_px (streak length, px), n_trials, n_failed, rms_x, rms_x_se, sigma_n,
        sigma_n_se, bias_x, bias_x_se, frac_offset_1, frac_offset_2,
        frac_offset_gt2, theory_error, theory_sigma_n, crlb, crlb_n, reason.
        rms_x_se is the delta-method Monte Carlo standard error
        sqrt(var(e^2)/N) / (2 rms). crlb is the bound on x of the cell's
        streak (the static bound for smear_px 0). minima.csv: per streak
        length (:func:`study_minima`).

    Raises
    ------
    StudyError
        Bad configuration, unknown estimator, settings refused in every cell,
        an unreachable Dask address, something other than a Dask scheduler
        there, a cluster without workers, an output folder of another study,
        `out_dir` an existing file, or a folder that cannot be written.
    ParameterError
        A malformed `address`, a bad `n_workers` or `connect_timeout`
        (checked before anything runs or is written).
    KeyboardInterrupt
        Propagated as it comes; every task finished before it is in
        tasks.jsonl and a new call on the same `out_dir` resumes (the results
        are identical to those of an uninterrupted run).
    """
    cfg = config if isinstance(config, StudyConfig) else StudyConfig.from_dict(config)
    if scheduler not in SCHEDULERS:
        raise StudyError(f"`scheduler` must be 'local' or 'dask', got {scheduler!r}")
    if max_tasks is not None and (not isinstance(max_tasks, (int, np.integer)) or max_tasks < 0):
        raise StudyError(f"`max_tasks` must be an integer >= 0, got {max_tasks!r}")
    if scheduler == "dask":
        n_workers = check_workers(n_workers)
        connect_timeout = check_timeout(connect_timeout)
        if address is not None:
            address = check_address(address)
    t0 = time.perf_counter()
    refused = check_estimators(cfg)
    all_tasks = cfg.tasks()
    done = _prepare_out(out_dir, cfg) if out_dir is not None else {}
    todo = [t for t in all_tasks if task_id(t) not in done]
    cfgd = cfg.to_dict()
    state = {"n": 0}
    tpath = Path(out_dir) / "tasks.jsonl" if out_dir is not None else None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(all_tasks), initial=len(all_tasks) - len(todo), unit="task", desc="study")

    def on_done(t, res):
        tid = task_id(t)
        done[tid] = res
        if tpath is not None:
            try:
                with open(tpath, "a") as fh:
                    fh.write(json.dumps({"id": tid, "result": res}) + "\n")
                    fh.flush()
            except OSError as exc:
                raise _FolderError(f"cannot append to {str(tpath)!r}: {exc}; the tasks finished before are kept, "
                                 "run again to resume") from None
        state["n"] += 1
        if bar is not None:
            bar.update(1)
        if callback is not None:
            callback(len(done), len(all_tasks))

    def should_stop():
        return max_tasks is not None and state["n"] >= max_tasks

    try:
        if todo and not should_stop():
            if scheduler == "local":
                run_local(cfgd, todo, on_done, should_stop)
            else:
                run_dask(cfgd, todo, on_done, should_stop, address=address, n_workers=n_workers,
                         connect_timeout=connect_timeout, processes=processes)
    finally:
        if bar is not None:
            bar.close()
    complete = all(task_id(t) in done for t in all_tasks)
    table = aggregate(cfg, all_tasks, done, refused)
    if out_dir is not None:
        try:
            table.to_csv(Path(out_dir) / "results.csv")
            if complete:
                study_minima(table).to_csv(Path(out_dir) / "minima.csv")
        except OSError as exc:
            raise _FolderError(f"cannot write the results into {str(out_dir)!r}: {exc}; every finished task is "
                             "kept in tasks.jsonl, run again to write them") from None
    return StudyResult(table, cfg, complete, state["n"], time.perf_counter() - t0)


def load_study(out_dir) -> StudyResult:
    """Rebuild the results of a (possibly unfinished) study from its folder."""
    out = Path(out_dir)
    try:
        d = json.loads((out / "config.json").read_text())
    except (OSError, ValueError) as exc:
        raise StudyError(f"{str(out)!r} is not a study folder (config.json: {exc})") from None
    if not isinstance(d, dict) or not isinstance(d.get("config"), dict):
        raise StudyError(f"{str(out)!r} is not a study folder (config.json holds no `config` object)")
    cfg = StudyConfig.from_dict(d["config"])
    done = _prepare_out(out, cfg, repair=False)
    tasks = cfg.tasks()
    refused = check_estimators(cfg)
    table = aggregate(cfg, tasks, done, refused)
    return StudyResult(table, cfg, all(task_id(t) in done for t in tasks))


def _prepare_out(out_dir, cfg: StudyConfig, *, repair: bool = True) -> dict:
    """Create or reopen an output folder; return {task_id: result} of finished tasks.

    With `repair`, a damaged ``tasks.jsonl`` is rewritten (atomically) without
    its unusable lines, which are kept in ``tasks.rejected.jsonl``; without
    it, the folder is not touched.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise _FolderError(f"`out_dir` {str(out)!r} is an existing file, not a folder; give a folder for the study")
    cpath = out / "config.json"
    h = cfg.config_hash()
    try:
        if repair:
            out.mkdir(parents=True, exist_ok=True)
        if cpath.exists():
            try:
                old = json.loads(cpath.read_text())
            except (OSError, ValueError) as exc:
                raise StudyError(
                    f"output folder {str(out)!r} has an unreadable config.json ({exc}); use a new folder") from None
            if not isinstance(old, dict):
                raise StudyError(f"output folder {str(out)!r} has a config.json that is not a study configuration "
                                 f"(a JSON {type(old).__name__}); use a new folder")
            if old.get("hash") != h:
                raise StudyError(
                    f"output folder {str(out)!r} holds results of a different configuration "
                    f"(hash {old.get('hash')!r}, this one {h!r}); use another `out_dir` or delete it"
                )
        else:
            if (out / "tasks.jsonl").exists():
                raise StudyError(
                    f"output folder {str(out)!r} has tasks.jsonl but no config.json; refusing to mix results")
            if repair:
                atomic_write_text(cpath, json.dumps({"hash": h, "config": cfg.to_dict()}, indent=1,
                                                    sort_keys=True) + "\n")
        return _read_journal(out / "tasks.jsonl", cfg, repair)
    except _FolderError:
        raise
    except OSError as exc:
        raise _FolderError(f"cannot use the study folder {str(out)!r} (`out_dir`): {exc}") from None


def _read_journal(tpath: Path, cfg: StudyConfig, repair: bool) -> dict:
    """{task_id: result} of the usable lines of ``tasks.jsonl``; warn about (and with `repair` set aside) the others.

    A last line without its newline is what an interruption leaves behind:
    it is dropped silently (that task runs again) unless it is a complete,
    valid record. Any other line that is not JSON, not a record of a task of
    `cfg`, or holds a result of the wrong structure
    (:func:`startrack.study.aggregate.result_problem`) is skipped with a
    RuntimeWarning naming the line and the problem; its task runs again.
    """
    if not tpath.exists():
        return {}
    if tpath.is_dir():
        raise _FolderError(f"{str(tpath)!r} is a folder, not the task journal of the study")
    data = tpath.read_bytes()
    tasks = {task_id(t): t for t in cfg.tasks()}
    if len(cfg.smear_px) == 1 and cfg.smear_px[0] > 0:
        # a single-length smeared study named its tasks without the length: such journals resume too
        tasks.update({task_id({**t, "smear_px": 0.0}): t for t in list(tasks.values())})
    raw = data.split(b"\n")
    tail = raw.pop()  # b"" when the file ends with a newline
    done, keep, bad = {}, [], []
    for i, line in enumerate(raw + ([tail] if tail.strip() else []), start=1):
        is_tail = i > len(raw)
        if not line.strip():
            continue
        problem = ""
        try:
            rec = json.loads(line.decode("utf-8"))
        except ValueError:  # not UTF-8 or not JSON
            problem = "not JSON"
            rec = None
        if not problem:
            if not (isinstance(rec, dict) and "id" in rec and "result" in rec):
                problem = "not a record with `id` and `result`"
            elif not isinstance(rec["id"], str) or rec["id"] not in tasks:
                problem = f"task id {rec['id']!r} is not a task of this configuration"
            else:
                problem = result_problem(cfg, tasks[rec["id"]], rec["result"])
        if problem:
            if not is_tail:
                bad.append((i, line, problem))
            continue
        done[task_id(tasks[rec["id"]])] = rec["result"]
        keep.append(line)
    if bad:
        shown = "; ".join(f"line {i}: {p}" for i, _, p in bad[:3]) + ("; ..." if len(bad) > 3 else "")
        msg = (f"{str(tpath)!r}: skipped {len(bad)} damaged line(s) ({shown}); those tasks run again"
               + ("; the lines are kept in tasks.rejected.jsonl" if repair else ""))
        log.warning(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=4)
    if repair and (bad or tail):
        if bad:
            with open(tpath.with_name("tasks.rejected.jsonl"), "ab") as fh:
                fh.write(b"".join(line + b"\n" for _, line, _ in bad))
        # the journal again ends with a newline, so that the next appended line starts on a line of its own
        atomic_write_bytes(tpath, b"".join(line + b"\n" for line in keep))
    return done


def simulate_errors(scenario: str, sigma_psf: float, n_photons: float, roi: int, estimators,
                    *, read_noise_e: float = 10.0, n_trials: int = 10000, seed: int = 0,
                    search_radius: int = 3) -> dict:
    """Raw x errors (px) of `estimators` on shared trials of one cell (for PDFs, Fig. 3b/c).

    The arguments are those of one cell of a :class:`StudyConfig` (scenario,
    sigma_psf px, n_photons e-, roi, read_noise_e e-); the trials are those of
    block 0 of that cell.

    Returns ``{label: ndarray (n_trials,)}`` (NaN where an estimator failed) and
    ``"_offset"``: the Chebyshev ROI offset of each trial.

    Raises StudyError for a bad cell or an estimator that refuses it.
    """
    cfg = StudyConfig(scenario=scenario, sigma_psf=[sigma_psf], n_photons=[n_photons], roi=[roi],
                      read_noise_e=[read_noise_e], estimators=estimators, n_trials=n_trials,
                      block_size=n_trials, seed=seed, search_radius=search_radius)
    rng = block_rng(cfg.seed, (sigma_psf, float(n_photons), float(read_noise_e)), 0)
    img, u, v, dx, dy = render_block(scenario, cfg.sigma_psf[0], cfg.n_photons[0], cfg.read_noise_e[0],
                                     roi, cfg.search_radius, n_trials, rng)
    rois = extract_rois(img, dx, dy, roi)
    out = {}
    cell = {"sigma_psf": cfg.sigma_psf[0], "n_photons": cfg.n_photons[0], "roi": roi,
            "read_noise_e": cfg.read_noise_e[0]}
    for spec in cfg.estimators:
        est, reason = build_estimator(spec.name, spec.settings, cell)
        if est is None:
            raise StudyError(f"estimator {spec.label!r} refuses this cell: {reason}")
        out[spec.label] = np.asarray(est(rois))[:, 0] - (u - dx)
    out["_offset"] = np.maximum(np.abs(dx), np.abs(dy))
    return out
