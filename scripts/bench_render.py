"""Benchmark the renderer: 2048 x 2048 frames with 200 and 5000 stars, against the noise alone.

Usage::

    OPENBLAS_NUM_THREADS=1 python scripts/bench_render.py [--repeats 7] [--json out.json]

For each star count it times ``render(stars, psf, detector, rng)`` (mean image
from stamps + Poisson + read noise + ADC) and, in the same run, interleaved,
``detector.noise_frame(rng)`` (the frame's noise alone: Poisson on the
background, read noise, ADC). It reports medians and the ratio
render / noise (target <= 1.5 for 200 stars). JSON goes to stdout (or --json).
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


def _time(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", type=int, nargs=2, default=[2048, 2048])
    ap.add_argument("--stars", type=int, nargs="+", default=[200, 5000])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--sigma-psf", type=float, default=0.85)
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
            t_render, t_noise, t_signal = [], [], []
            for _ in range(args.repeats):  # interleaved so that machine noise hits both alike
                t_noise += _time(lambda: det.noise_frame(rng), 1)
                t_render += _time(lambda stars=stars, psf=psf, k=k: render(stars, psf, det, rng=rng, stamp_size=k), 1)
                t_signal += _time(lambda stars=stars, psf=psf, k=k: mean_signal(stars, psf, shape, stamp_size=k), 1)
            med = {k: float(np.median(v)) for k, v in
                   (("render_s", t_render), ("noise_s", t_noise), ("signal_only_s", t_signal))}
            results.append({
                "psf": {kk: v for kk, v in psf.describe().items() if kk != "image"},
                "stamp_size": k or psf.stamp_size(), "stars": n, "repeats": args.repeats, **med,
                "ratio_render_to_noise": med["render_s"] / med["noise_s"],
                "min_render_s": float(np.min(t_render)), "min_noise_s": float(np.min(t_noise)),
            })
    out = {
        "benchmark": "render", "shape": list(shape), "detector": det.describe(), "results": results,
        "target": "ratio_render_to_noise <= 1.5 for 200 stars",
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
