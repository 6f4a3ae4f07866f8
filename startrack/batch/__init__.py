"""Many frames at once: process or solve a list of files in parallel, resumably.

:func:`process_batch` and :func:`solve_batch` run
:func:`startrack.pipeline.process_frame` or :func:`startrack.pipeline.solve_frame`
on every frame file of a list and write one result file per frame into an
output folder, as it arrives; :func:`run_batch` does it for any job.

- Schedulers: ``"local"`` (in this process, or a pool of ``n_workers``
  processes) and ``"dask"`` (a dask.distributed LocalCluster, or the cluster
  at ``address``; an address where no Dask scheduler answers is an error
  within ``connect_timeout`` seconds).
- Resumable: a batch started again on the same folder skips the frames whose
  result file was made from the frame file as it is now; results are written
  atomically, so an interrupted run (Ctrl-C, a kill) leaves only whole files.
  A folder holding a batch of other settings is refused.
- The same results whatever the scheduler: every frame is processed on its
  own, with the same settings (frames of different shapes mix freely; each
  gets a camera of its own shape).
- A frame that fails (an unreadable file, a frame the pipeline refuses)
  gets an error record (``<stem>.error.json``) and the rest go on.

Modules: :mod:`~startrack.batch.jobs` (what is done to one frame),
:mod:`~startrack.batch.folder` (the output folder),
:mod:`~startrack.batch.runner` (the schedulers, :func:`run_batch`).
"""

from __future__ import annotations

from startrack.batch.folder import BatchFolder, result_names
from startrack.batch.jobs import JOB_KINDS, ProcessJob, SolveJob, camera_for_shape
from startrack.batch.runner import SCHEDULERS, BatchResult, process_batch, run_batch, solve_batch

__all__ = [
    "SCHEDULERS",
    "JOB_KINDS",
    "BatchResult",
    "BatchFolder",
    "ProcessJob",
    "SolveJob",
    "camera_for_shape",
    "result_names",
    "run_batch",
    "process_batch",
    "solve_batch",
]
