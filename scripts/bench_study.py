"""Throughput of the study engine: acquisition trials per second per core.

Acquisition scenario (13x13 noisy patch, maximum search, ROIs 3, 5 and 7 cut
from the same patch) with all cheap estimators on every trial: cog, cog_lut,
cog_linear, cog_threshold (3 s_eta), iwcog (pixel weight), gauss_regression.
Runs in-process on one core; reports trials per CPU-second (robust on a
shared machine) and per wall-second, medians of --repeats runs.

    OPENBLAS_NUM_THREADS=1 python scripts/bench_study.py --trials 20000 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from startrack.study import StudyConfig, run_study

CHEAP = ["cog", "cog_lut", "cog_linear", {"name": "cog_threshold", "settings": {"n_sigma": 3.0}, "label": "thr3"},
         {"name": "iwcog", "settings": {"weight": "pixel"}, "label": "iwcog_pix"}, "gauss_regression"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=20000, help="trials per cell (4 cells)")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass
    for label, ests in (("render + search only (cog on 3x3)", ["cog"]), ("all cheap estimators", CHEAP)):
        cpu, wall = [], []
        for r in range(a.repeats):
            cfg = StudyConfig(scenario="acquisition", sigma_psf=[0.6, 1.0], n_photons=[1e3, 1e4],
                              roi=[3] if len(ests) == 1 else [3, 5, 7], estimators=ests, n_trials=a.trials,
                              block_size=10000, seed=r)
            n = 4 * a.trials
            c0, w0 = time.process_time(), time.perf_counter()
            run_study(cfg)
            cpu.append(n / (time.process_time() - c0))
            wall.append(n / (time.perf_counter() - w0))
        print(f"{label}: {np.median(cpu):,.0f} trials per CPU-second (median of {a.repeats}), "
              f"{np.median(wall):,.0f} per wall-second")


if __name__ == "__main__":
    main()
