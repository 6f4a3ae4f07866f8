"""Benchmark the renderer: 2048 x 2048 frames with 200 and 5000 stars, static and streaked, against the noise alone.

Usage::

    OPENBLAS_NUM_THREADS=1 python scripts/bench_render.py [--repeats 7] [--json out.json]

For each star count it times ``render(stars, psf, detector, rng)`` (mean image
from stamps + Poisson + read noise + ADC) and, in the same run, interleaved,
``detector.noise_frame(rng)`` (the frame's noise alone: Poisson on the
background, read noise, ADC). It reports medians (wall time, and for the
renders also the CPU time of the process, which a busy machine inflates
less) and the ratio
render / noise (target <= 1.5 for 200 stars). For the star counts of
``--streak-stars`` (default 200) it also times, interleaved with the static
frame, the same stars streaked by ``--streak-px`` (default 20) px at 30 deg
(``render(..., smear_px=(dx, dy))``, the PSF integrated along each streak;
target well under 1 s). JSON goes to stdout (or --json).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from startrack.detector import Detector
from startrack.psf import Airy, PixelGaussian
from startrack.rendering import mean_signal, random_stars, render


def _time(fn, repeats, cpu=None):
    """Wall times of `repeats` calls; the CPU times of the process are appended to `cpu` when given."""
    out = []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
        if cpu is not None:
            cpu.append(time.process_time() - c0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", type=int, nargs=2, default=[2048, 2048])
    ap.add_argument("--stars", type=int, nargs="+", default=[200, 5000])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--sigma-psf", type=float, default=0.85)
    ap.add_argument("--streak-px", type=float, default=20.0, help="streak length of the smeared frames, px")
    ap.add_argument("--streak-stars", type=int, nargs="*", default=[200],
                    help="star counts also rendered streaked (default 200; none: no streaked frames)")
    ap.add_argument("--airy", action="store_true",
                    help="also time an Airy PSF (0.55 um, f/4, 5 um pixels), exact and as_image_psf() table")
    ap.add_argument("--json", default="-", help="output file, '-' for stdout (default)")
    args = ap.parse_args(argv)
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass
    shape = tuple(args.shape)
    det = Detector(shape, read_noise_e=10.0, background_e=100.0, offset_adu=100.0)
    psfs = [(PixelGaussian(args.sigma_psf), None)]
    if args.airy:
        airy = Airy(0.55, 4.0, 5.0)
        psfs += [(airy, None), (airy.as_image_psf(), airy.stamp_size())]
    rng = np.random.default_rng(0)
    results = []
    for psf, k in psfs:
        for n in args.stars:
            stars = random_stars(n, shape, (1e3, 1e5), rng=1, margin=10)
            render(stars, psf, det, rng=rng, stamp_size=k)  # warm-up
            streak = n in args.streak_stars
            smear = (args.streak_px * np.cos(np.radians(30.0)), args.streak_px * np.sin(np.radians(30.0)))
            if streak:
                render(stars, psf, det, rng=rng, stamp_size=k, smear_px=smear)  # warm-up
            t_render, t_noise, t_signal, t_streak, t_streak_signal = [], [], [], [], []
            c_render, c_streak = [], []
            for _ in range(args.repeats):  # interleaved so that machine noise hits both alike
                t_noise += _time(lambda: det.noise_frame(rng), 1)
                t_render += _time(lambda stars=stars, psf=psf, k=k: render(stars, psf, det, rng=rng, stamp_size=k), 1,
                                  c_render)
                t_signal += _time(lambda stars=stars, psf=psf, k=k: mean_signal(stars, psf, shape, stamp_size=k), 1)
                if streak:
                    t_streak += _time(lambda stars=stars, psf=psf, k=k, smear=smear: render(
                        stars, psf, det, rng=rng, stamp_size=k, smear_px=smear), 1, c_streak)
                    t_streak_signal += _time(lambda stars=stars, psf=psf, k=k, smear=smear: mean_signal(
                        stars, psf, shape, stamp_size=k, smear_px=smear), 1)
            pairs = [("render_s", t_render), ("noise_s", t_noise), ("signal_only_s", t_signal),
                     ("render_cpu_s", c_render)]
            if streak:
                pairs += [("render_streaked_s", t_streak), ("signal_only_streaked_s", t_streak_signal),
                          ("render_streaked_cpu_s", c_streak)]
            med = {k: float(np.median(v)) for k, v in pairs}
            if streak:
                med["streak_px"] = float(args.streak_px)
                med["ratio_streaked_to_static"] = med["render_streaked_s"] / med["render_s"]
            results.append({
                "psf": {kk: v for kk, v in psf.describe().items() if kk != "image"},
                "stamp_size": k or psf.stamp_size(), "stars": n, "repeats": args.repeats, **med,
                "ratio_render_to_noise": med["render_s"] / med["noise_s"],
                "min_render_s": float(np.min(t_render)), "min_noise_s": float(np.min(t_noise)),
            })
    out = {
        "benchmark": "render", "shape": list(shape), "detector": det.describe(), "results": results,
        "target": "ratio_render_to_noise <= 1.5 for 200 stars; render_streaked_s well under 1 s for 200 stars",
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": sys.version.split()[0], "numpy": np.__version__, "machine": platform.machine(),
        "cpu_count": os.cpu_count(), "threads": {"OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS")},
    }
    text = json.dumps(out, indent=2)
    if args.json == "-":
        print(text)
    else:
        from startrack.table import atomic_write_text

        atomic_write_text(args.json, text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
