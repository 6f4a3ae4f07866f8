"""Running a batch: many frame files through one job, in this process, a process pool or on Dask.

:func:`run_batch` names each frame's result file, skips the frames already
done in the output folder, runs the rest (``scheduler="local"``: one after
another in this process, or with ``n_workers`` > 1 in a pool of processes of
this machine; ``scheduler="dask"``: on dask.distributed, a LocalCluster or the
cluster at ``address``), writes each result as it arrives, and returns a
summary table. A frame that fails gets an error record and the rest go on.
Every frame is processed on its own, so frames of different shapes mix freely
and the results do not depend on the scheduler or the order.
"""

from __future__ import annotations

__all__ = ["BatchResult", "run_batch", "process_batch", "solve_batch", "SCHEDULERS"]

import contextlib
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from startrack.batch.folder import SUMMARY_FILE, BatchFolder, error_record, frame_source, result_names
from startrack.batch.jobs import ProcessJob, SolveJob
from startrack.errors import ParameterError, StudyError
from startrack.study.schedulers import (
    DEFAULT_CONNECT_TIMEOUT,
    check_address,
    check_timeout,
    check_workers,
    dask_client,
    dask_map,
)
from startrack.table import Table

#: the ``scheduler`` values of :func:`run_batch`
SCHEDULERS = ("local", "dask")


@dataclass
class BatchResult:
    """What a batch run did.

    Attributes
    ----------
    table : Table
        One row per frame, in the order given: ``name`` (the stem of its
        files), ``frame`` (path), ``status`` ("done": computed now,
        "skipped": done by an earlier run, "failed"), ``time_s`` (wall time of
        the frame in its worker, s; NaN when skipped), ``error`` (the message
        of a failure, else ""), then the job's summary values (``n_stars``;
        or ``solved``, ``ra_deg``, ``dec_deg``, ``roll_deg``, ``rms_arcsec``,
        ``n_matches``). Also written to ``summary.csv`` in the folder.
    out_dir : Path
        The output folder.
    n_run, n_skipped, n_failed : int
        Frames computed in this call (failed ones included), skipped as done
        before, failed.
    wall_s : float
        Wall time of the call, s.
    """

    table: Table
    out_dir: Path
    n_run: int
    n_skipped: int
    n_failed: int
    wall_s: float

    @property
    def complete(self) -> bool:
        """Every frame has a result (none failed)."""
        return self.n_failed == 0

    def result_paths(self) -> list:
        """The result file of each frame, in order (None where the frame failed)."""
        kind = self.table.meta.get("kind")
        return [None if s == "failed" else self.out_dir / f"{n}.{kind}.json"
                for n, s in zip(self.table["name"], self.table["status"])]


def _run_one(job, path):
    """``(status, record, seconds)`` of one frame: the job's result, or the error record of what it raised."""
    t0 = time.perf_counter()
    try:
        rec = job(path)
        status = "done"
    except Exception as exc:  # the frame's failure is its result: the batch goes on
        rec, status = error_record(path, exc), "failed"
    return status, rec, time.perf_counter() - t0


def _check_frames(frames) -> list:
    if isinstance(frames, (str, os.PathLike)):
        frames = [frames]
    try:
        frames = list(frames)
    except TypeError:
        raise ParameterError(f"`frames` must be a list of frame file paths, got {type(frames).__name__}") from None
    if not frames:
        raise ParameterError("`frames` must hold at least one frame file path, got none")
    for f in frames:
        if not isinstance(f, (str, os.PathLike)):
            raise ParameterError(f"`frames` must be file paths (str or Path), got {f!r}")
    return [os.path.abspath(os.fspath(f)) for f in frames]


def run_batch(frames, out_dir, job, *, scheduler: str = "local", address=None, n_workers=None,
              connect_timeout: float = DEFAULT_CONNECT_TIMEOUT, progress: bool = False) -> BatchResult:
    """Run `job` on every frame file, one result file per frame in `out_dir`; resume what an earlier run left.

    Parameters
    ----------
    frames : list of path
        Frame files. Their file names without the last suffix name the
        results (two frames with the same one are refused); paths are made
        absolute (the workers of a cluster must see the same files).
    out_dir : path
        Output folder (:mod:`startrack.batch.folder`); created if needed. A
        folder of a batch with other settings is refused; one of the same
        settings is resumed: frames with a result made from the file as it is
        now are skipped.
    job : ProcessJob or SolveJob
        What to do with each frame (any object with ``kind``, ``config()``,
        ``prepare()``, ``summary(record)`` and ``job(path) -> dict`` will do;
        picklable for more than one worker).
    scheduler : {"local", "dask"}
        "local": in this process, or with `n_workers` > 1 in a pool of that
        many processes; "dask": on dask.distributed, a LocalCluster of
        `n_workers` (default 2) single-threaded worker processes, or the
        cluster at `address`.
    address : str, optional
        Scheduler of an existing Dask cluster, ``"tcp://host:port"`` or
        ``"host:port"`` (only with ``scheduler="dask"``).
    n_workers : int, optional
        Workers, 1 to :data:`~startrack.study.schedulers.MAX_LOCAL_WORKERS`
        (default 1 for "local", 2 for a Dask LocalCluster); not with `address`.
    connect_timeout : float
        Seconds to wait for the scheduler at `address` to answer, then for it
        to have a worker; also how long a running batch tolerates a cluster
        without any worker, s (default 3).
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    BatchResult

    Raises
    ------
    ParameterError
        No frames, two frames with the same name, a folder of other
        settings or a file as `out_dir`, a bad `scheduler`, `n_workers`,
        `address` or `connect_timeout`, `address` with another scheduler or
        with `n_workers` (all checked before any frame runs).
    StudyError
        Dask is not installed; nothing answers at `address` (within
        `connect_timeout`), or it is not a Dask scheduler, or it has no
        worker; the cluster loses its workers or its connection while frames
        are pending; a worker process of the local pool dies. The frames
        finished before are kept.
    KeyboardInterrupt
        Propagated; every frame finished before is written, and a new call
        with the same `out_dir` finishes the rest.
    OSError
        The folder cannot be written.

    Notes
    -----
    A frame's own failure (an unreadable file, a frame the job refuses)
    never stops the batch: the frame gets ``<name>.error.json`` and status
    "failed", and runs again in the next call.
    """
    t0 = time.perf_counter()
    if scheduler not in SCHEDULERS:
        raise ParameterError(f"`scheduler` must be 'local' or 'dask', got {scheduler!r}")
    n_workers = check_workers(n_workers)
    connect_timeout = check_timeout(connect_timeout)
    if address is not None:
        if scheduler != "dask":
            raise ParameterError(f"`address` {address!r} is a Dask scheduler's: give it with scheduler='dask'")
        if n_workers is not None:
            raise ParameterError(f"`n_workers`={n_workers} starts a local cluster; the cluster at `address` "
                                 f"{address!r} has its own workers: give one of them")
        address = check_address(address)
    paths = _check_frames(frames)
    names = result_names(paths)
    folder = BatchFolder(out_dir, job.kind, job.config())
    sources = [frame_source(p) for p in paths]
    status = ["skipped" if folder.is_done(n, s) else "" for n, s in zip(names, sources)]
    times = [float("nan")] * len(paths)
    errors = [""] * len(paths)
    summaries: list = [None] * len(paths)
    todo = [i for i, s in enumerate(status) if not s]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(paths), initial=len(paths) - len(todo), unit="frame", desc=job.kind, file=sys.stderr)

    def on_done(i, result):
        st, rec, dt = result
        times[i] = float(dt)
        if st == "done":
            folder.write_result(names[i], dict(rec, source=sources[i]))
            summaries[i] = job.summary(rec)
        else:
            folder.write_error(names[i], dict(rec, source=sources[i]))
            errors[i] = " ".join(f"{rec['error']}: {rec['message']}".split())  # one line
        status[i] = st
        if bar is not None:
            bar.update(1)

    try:
        if todo:
            job.prepare()
            if scheduler == "dask":
                _run_dask(job, paths, todo, on_done, address=address, n_workers=n_workers,
                          connect_timeout=connect_timeout)
            elif (n_workers or 1) > 1 and len(todo) > 1:
                _run_pool(job, paths, todo, on_done, n_workers)
            else:
                for i in todo:
                    on_done(i, _run_one(job, paths[i]))
    finally:
        if bar is not None:
            bar.close()
    for i, st in enumerate(status):
        if st == "skipped":
            summaries[i] = job.summary(folder.read_result(names[i]) or {})
    table = _summary_table(job, names, paths, status, times, errors, summaries)
    table.to_csv(folder.path / SUMMARY_FILE)
    n_failed = sum(s == "failed" for s in status)
    return BatchResult(table, folder.path, len(todo), len(paths) - len(todo), n_failed, time.perf_counter() - t0)


def _summary_table(job, names, paths, status, times, errors, summaries) -> Table:
    keys = list(job.summary({}))
    cols = {"name": names, "frame": paths, "status": status, "time_s": np.array(times, dtype=float),
            "error": errors}
    empty = job.summary({})
    for k in keys:
        cols[k] = [s[k] if s is not None else empty[k] for s in summaries]
    return Table(cols, meta={"kind": job.kind})


def _run_pool(job, paths, todo, on_done, n_workers: int) -> None:
    """The frames on a pool of `n_workers` fresh ("spawn") processes of this machine, results in completion order."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    pool = ProcessPoolExecutor(max_workers=min(n_workers, len(todo)), mp_context=multiprocessing.get_context("spawn"))
    try:
        futs = {pool.submit(_run_one, job, paths[i]): i for i in todo}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(done, key=futs.__getitem__):
                try:
                    res = f.result()
                except BrokenProcessPool:
                    raise StudyError("a worker process of the local pool died (out of memory?); the frames "
                                     "finished so far are kept: run again to resume") from None
                on_done(futs[f], res)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while the block runs (in the main thread; elsewhere nothing changes).

    Processes started meanwhile inherit the ignored signal, so that Ctrl-C
    reaches this process alone, which then stops the cluster in order,
    instead of every worker printing its own KeyboardInterrupt.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _run_dask(job, paths, todo, on_done, *, address, n_workers, connect_timeout: float) -> None:
    """The frames on dask.distributed (:func:`startrack.study.schedulers.dask_client`), results as they arrive.

    A task whose worker dies while running it (dask gives up after its
    retries: ``KilledWorker``) becomes that frame's error; a cluster without
    a worker, or a scheduler that does not answer, for `connect_timeout` s
    ends the run with StudyError; pending tasks are cancelled on the way out.
    """
    try:  # its logging configuration is set up on import: quieten it after
        import distributed  # noqa: F401
    except ImportError:  # dask_client says what to install
        pass
    dlog = logging.getLogger("distributed")
    level = dlog.level
    if logging.getLogger().getEffectiveLevel() >= logging.WARNING:  # its lines only with -v: what matters is raised
        dlog.setLevel(logging.ERROR)
    try:
        with _sigint_ignored():  # the cluster's worker processes inherit it: Ctrl-C stops this process only
            client, cluster = dask_client(address, n_workers, connect_timeout)
    except BaseException:
        dlog.setLevel(level)
        raise
    resume = "the frames finished so far are kept: run again to resume"
    try:
        dask_map(client, _run_one, [(i, (job, paths[i])) for i in todo], on_done, connect_timeout=connect_timeout,
                 resume=resume, noun="frames", describe=lambda i: f"frame {paths[i]!r}",
                 on_error=lambda i, exc: ("failed", error_record(paths[i], exc), float("nan")))
    finally:
        try:
            client.close()
            if cluster is not None:
                cluster.close()
        finally:
            dlog.setLevel(level)


def process_batch(frames, out_dir, *, camera=None, scheduler: str = "local", address=None, n_workers=None,
                  connect_timeout: float = DEFAULT_CONNECT_TIMEOUT, progress: bool = False,
                  **settings) -> BatchResult:
    """Process many frame files (:func:`startrack.pipeline.process_frame`), one result file per frame.

    Parameters
    ----------
    frames, out_dir, scheduler, address, n_workers, connect_timeout, progress :
        As :func:`run_batch`.
    camera : dict, optional
        ``{"fov_deg": D}`` or ``{"focal_length_mm": F, "pixel_pitch_um": P}``;
        each frame gets a camera of its own shape
        (:func:`~startrack.batch.jobs.camera_for_shape`).
    **settings
        Keywords of :func:`~startrack.pipeline.process_frame` (plain JSON
        types: names, numbers, lists).

    Returns
    -------
    BatchResult
        The result files ``<stem>.process.json`` hold what ``startrack
        process FRAME --json`` prints, plus ``source``.

    Examples
    --------
    >>> import tempfile
    >>> from startrack.detector import Detector
    >>> from startrack.io import write_frame
    >>> from startrack.psf import PixelGaussian
    >>> from startrack.rendering import random_stars, render
    >>> tmp = tempfile.TemporaryDirectory()
    >>> d = tmp.name
    >>> det = Detector((96, 128), read_noise_e=10, offset_adu=100)
    >>> for k in range(3):
    ...     frame, _ = render(random_stars(5, det.shape, (5e3, 2e4), rng=k, min_separation=12, margin=8),
    ...                       PixelGaussian(0.7), det, rng=k)
    ...     _ = write_frame(f"{d}/f{k}.png", frame)
    >>> res = process_batch([f"{d}/f{k}.png" for k in range(3)], f"{d}/out", sigma_psf=0.7)
    >>> res.table["status"].tolist(), res.table["n_stars"].tolist()
    (['done', 'done', 'done'], [5, 5, 5])
    >>> process_batch([f"{d}/f{k}.png" for k in range(3)], f"{d}/out", sigma_psf=0.7).n_skipped
    3
    >>> tmp.cleanup()
    """
    return run_batch(frames, out_dir, ProcessJob(settings=settings, camera=camera), scheduler=scheduler,
                     address=address, n_workers=n_workers, connect_timeout=connect_timeout, progress=progress)


def solve_batch(frames, out_dir, fov_deg=None, *, epoch=None, saturation=None, scheduler: str = "local",
                address=None, n_workers=None, connect_timeout: float = DEFAULT_CONNECT_TIMEOUT,
                progress: bool = False, **settings) -> BatchResult:
    """Solve many frame files lost in space (:func:`startrack.pipeline.solve_frame`), one result file per frame.

    Parameters
    ----------
    frames, out_dir, scheduler, address, n_workers, connect_timeout, progress :
        As :func:`run_batch`.
    fov_deg : float, optional
        Nominal horizontal field of view, degrees (None: found).
    epoch : float, optional
        Epoch, decimal years, for all frames (None: each frame's own).
    saturation : float, optional
        Saturation level, stored units (None: from each frame's bit depth).
    **settings
        Other keywords of :func:`~startrack.pipeline.solve_frame`.

    Returns
    -------
    BatchResult
        The result files ``<stem>.solve.json`` hold what ``startrack solve
        FRAME --json`` prints, plus ``source``; a frame not solved is a
        result (``solved`` false, with the reason), not a failure.
    """
    job = SolveJob(fov_deg=fov_deg, epoch=epoch, saturation=saturation, settings=settings)
    return run_batch(frames, out_dir, job, scheduler=scheduler, address=address, n_workers=n_workers,
                     connect_timeout=connect_timeout, progress=progress)
