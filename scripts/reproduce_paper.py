"""Reproduce the paper's Tables 1-2 and Figs. 3-7 (full trial counts unless --quick).

Usage (from the repository root)::

    OPENBLAS_NUM_THREADS=1 python scripts/reproduce_paper.py --out runs/paper --scheduler dask --workers 2
    python scripts/reproduce_paper.py --out runs/quick --quick fig4 fig6

Each target writes CSV, PNG and report.md under OUT/<target>/ and resumes
there if stopped. ``--figures docs/figures`` copies the PNGs used by
REPRODUCTION.md. Wall times go to OUT/timings.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from startrack.paper import reproduce

TARGETS = ["table2", "table1", "fig3", "fig4", "fig5", "fig6", "fig7"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("targets", nargs="*", default=TARGETS, choices=TARGETS + [[]], metavar="TARGET")
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--scheduler", default="local", choices=["local", "dask"])
    p.add_argument("--address", default=None)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--progress", action="store_true")
    p.add_argument("--figures", default=None, help="copy the PNGs here (e.g. docs/figures)")
    a = p.parse_args(argv)
    out = Path(a.out)
    tpath = out / "timings.json"
    timings = json.loads(tpath.read_text()) if tpath.exists() else {}
    for t in a.targets or TARGETS:
        # table1 times estimators: keep it in-process, whatever the scheduler
        sched = "local" if t == "table1" else a.scheduler
        t0 = time.perf_counter()
        s = reproduce(t, out / t, quick=a.quick, n_trials=a.trials, scheduler=sched, address=a.address,
                      n_workers=a.workers, progress=a.progress)
        timings[t] = {"wall_s": round(time.perf_counter() - t0, 1), "scheduler": sched, "quick": a.quick,
                      "studies_wall_s": {k: round(v, 1) for k, v in s["study_wall_s"].items()}}
        print(f"{t}: {timings[t]['wall_s']} s -> {s['report']}")
        for name, c in s["checks"].items():
            print(f"  {'PASS' if c['pass'] else 'FAIL'} {name}: {c['detail']}")
        out.mkdir(parents=True, exist_ok=True)
        tpath.write_text(json.dumps(timings, indent=1) + "\n")
        if a.figures:
            Path(a.figures).mkdir(parents=True, exist_ok=True)
            for f in s["files"]:
                if f.endswith(".png"):
                    shutil.copy(out / t / f, Path(a.figures) / f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
