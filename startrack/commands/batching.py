"""The options and the output of commands that run over many frames (``process``, ``solve`` with ``--out DIR``).

``--out DIR`` writes one result file per frame into DIR
(:func:`startrack.batch.run_batch`: resumable, a frame that fails is reported
and the rest go on); ``--scheduler local|dask``, ``--address ADDR`` and
``--workers N`` say where the frames run. No science here.
"""

from __future__ import annotations

__all__ = ["add_batch_options", "check_batch_options", "run_batch_command"]

import sys

from startrack.batch import SCHEDULERS, run_batch
from startrack.commands.options import add_no_progress, count, show_progress
from startrack.commands.paths import check_distinct_inputs, check_input, check_out_dir
from startrack.errors import ParameterError
from startrack.study.schedulers import MAX_LOCAL_WORKERS

#: failed frames listed at the end of a run
MAX_LISTED = 10


def add_batch_options(parser, *, what: str) -> None:
    """``--out DIR``, ``--scheduler``, ``--address``, ``--workers`` (and ``--no-progress`` if missing) on `parser`."""
    g = parser.add_argument_group(
        "many frames (one result file per frame in --out DIR; a rerun skips the frames done, a failed frame is "
        "reported and the rest go on)")
    g.add_argument("--out", default=None, metavar="DIR",
                   help=f"write the {what} of each FRAME to DIR/<name>.{what}.json (as --json writes it), "
                        "errors to DIR/<name>.error.json and a table of all frames to DIR/summary.csv")
    g.add_argument("--scheduler", choices=SCHEDULERS, default="local",
                   help="local: in this process, or a pool of --workers processes; dask: a Dask LocalCluster of "
                        "--workers processes (default 2), or the cluster at --address (default local)")
    g.add_argument("--address", default=None, metavar="ADDR",
                   help="with --scheduler dask: the scheduler of a running Dask cluster, tcp://host:port")
    g.add_argument("--workers", type=count, default=None, metavar="N",
                   help=f"worker processes, 1-{MAX_LOCAL_WORKERS} (default 1 for local, 2 for dask)")
    if not any("--no-progress" in a.option_strings for a in parser._actions):
        add_no_progress(parser)


def check_batch_options(args, frames, *, single: dict, one_without_out: bool = False) -> bool:
    """Whether the command runs as a batch (``--out`` given); refuse contradictory options before any work.

    Parameters
    ----------
    args : argparse.Namespace
        With ``out``, ``scheduler``, ``address``, ``workers``.
    frames : list of str
        The FRAME arguments.
    single : dict
        ``{option: value}`` of the options that write one file (or need one
        frame) and so cannot go with ``--out``.
    one_without_out : bool
        Without ``--out`` the command takes one FRAME only.

    Raises
    ------
    ParameterError
        ``--scheduler dask``, ``--address`` or ``--workers`` without ``--out``;
        a single-frame option with ``--out``; ``--address`` without ``--scheduler
        dask`` or with ``--workers``; ``--workers`` out of range; a FRAME
        missing, a folder or given twice; ``--out`` a file or one of the FRAMEs.
    """
    batch = args.out is not None
    if not batch:
        if one_without_out and len(frames) > 1:
            raise ParameterError(f"{len(frames)} FRAMEs: give `--out DIR` for one result file per frame, "
                                 "or one FRAME")
        extra = [o for o, given in (("--scheduler dask", args.scheduler != "local"), ("--address", args.address),
                                    ("--workers", args.workers is not None)) if given]
        if extra:
            raise ParameterError(f"`{extra[0]}` runs many frames into a folder: give `--out DIR` too")
        return False
    used = [o for o, v in single.items() if v not in (None, False)]
    if used:
        raise ParameterError(f"`{used[0]}` writes one file for one frame; with `--out DIR` every frame's result "
                             "goes into DIR: leave one of them out")
    if args.address is not None and args.scheduler != "dask":
        raise ParameterError(f"`--address` {args.address!r} is a Dask scheduler's: give `--scheduler dask` too")
    if args.address is not None and args.workers is not None:
        raise ParameterError(f"`--workers` {args.workers} starts local workers; the cluster at `--address` has its "
                             "own: give one of them")
    if args.workers is not None and not 1 <= args.workers <= MAX_LOCAL_WORKERS:
        raise ParameterError(f"`--workers` must be 1-{MAX_LOCAL_WORKERS}, got {args.workers}")
    for f in frames:
        check_input(f, "FRAME", what="frame")
    check_distinct_inputs(frames, "FRAME")
    check_out_dir(args.out, "--out", inputs=frames)
    return True


def run_batch_command(args, frames, job) -> int:
    """Run `job` on `frames` into ``--out`` and print what happened.

    Returns 0 when every frame has a result (and, for a solve, every frame
    was solved), else 1.
    """
    res = run_batch(frames, args.out, job, scheduler=args.scheduler, address=args.address, n_workers=args.workers,
                    progress=show_progress(args))
    t = res.table
    n = len(t)
    line = (f"{job.kind}: {n} frame(s): {res.n_run - res.n_failed} done now, {res.n_skipped} done before, "
            f"{res.n_failed} failed")
    if "solved" in t:
        line += f"; {int(sum(bool(v) for v in t['solved']))} solved"
    print(line + f"; results in {res.out_dir} (summary.csv)")
    failed = [i for i in range(n) if t["status"][i] == "failed"]
    for i in failed[:MAX_LISTED]:
        print(f"  failed {t['frame'][i]}: {t['error'][i]}", file=sys.stderr)
    if len(failed) > MAX_LISTED:
        print(f"  ... {len(failed) - MAX_LISTED} more failed (see summary.csv)", file=sys.stderr)
    unsolved = "solved" in t and not all(bool(v) for v in t["solved"])
    return 0 if not failed and not unsolved else 1
