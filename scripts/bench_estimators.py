"""Benchmark every registered centroid estimator: ROIs per second, ratio to cog, RMS error.

Runs each estimator on the same batch of ROIs (tracking case of the paper:
centres uniform in [-1/2, 1/2], Poisson + Gaussian read noise, no background)
for each ROI size and dtype, on one core, and prints/writes:

- ROIs per second (median of --repeat runs, CPU time of this process: the
  machine may be shared, and CPU time is less sensitive to that than wall time;
  wall-clock medians are recorded too),
- the time per ROI as a ratio to ``cog`` in the same run (median over rounds
  of the ratio of back-to-back timings of the estimator and cog), beside the
  paper's Table 1 ratios (Matlab, 7x7),
- the RMS x error of each estimator on the same data, with theory.crlb and
  theory.centroid_error for reference,
- the issue's speed targets and whether they are met.

``ilsqf`` (Nelder-Mead, one ROI at a time) and photutils' ``centroid_2dg``
(a per-image Gaussian fit) run on a subset (--n-slow) and their per-ROI time
is extrapolated.

Usage::

    python scripts/bench_estimators.py --n 100000 --out bench_estimators.json
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from startrack import theory  # noqa: E402
from startrack.centroid import get_centroider  # noqa: E402
from startrack.psf import PixelGaussian  # noqa: E402

#: the paper's Table 1 (relative time to the CoG, Matlab, 7x7 ROI), in the order of the paper's Table 1
#: (docs/paper_notes.md)
PAPER_TABLE1 = {
    "cog": 1.0, "cog_linear": 1.0, "cog_lut": 3.4, "iwcog": 13.7, "cog_threshold": 2.5,
    "gauss_regression": 16.8, "ilsqf": 2595.0,
}
#: the issue's targets: max ratio to cog
TARGET_RATIO = {
    "cog_lut": 1.5, "cog_linear": 1.2, "cog_threshold": 2.0, "iwcog": 8.0, "gauss_regression": 5.0, "mle": 30.0,
}
TARGET_MLE_RATE_7 = 300_000.0
TARGET_LSQ_SPEEDUP = 100.0


def estimators(sigma, k, read_noise_e):
    """(label, registry name, settings) of every estimator benchmarked."""
    return [
        ("cog", "cog", {}),
        ("cog_linear", "cog_linear", {"sigma_psf": sigma, "roi": k}),
        ("cog_lut", "cog_lut", {"sigma_psf": sigma, "roi": k}),
        ("cog_threshold", "cog_threshold", {"read_noise_e": read_noise_e}),
        ("iwcog", "iwcog", {"sigma_psf": sigma}),
        ("iwcog_sqrt2", "iwcog", {"sigma_psf": sigma, "sigma_w": np.sqrt(2) * sigma}),
        ("iwcog_plain", "iwcog", {"sigma_psf": sigma, "accelerate": False}),
        ("gauss_regression", "gauss_regression", {"filter_sigma": 1.0 if k >= 5 else 0.0}),
        ("lsq", "lsq", {"sigma_psf": sigma}),
        ("mle", "mle", {"sigma_psf": sigma, "read_noise_e": read_noise_e}),
        ("mle_fixed_bg", "mle", {"sigma_psf": sigma, "read_noise_e": read_noise_e, "background": 0.0}),
    ]


def paired(fn, ref, repeat):
    """Median over `repeat` rounds of CPU time of `fn` and of `ref` run right after it, and of their ratio.

    Timing the estimator and cog back to back in each round, and taking the
    median of the per-round ratios, cancels most of the drift of a shared machine.
    """
    t_fn, t_ref, ratios, out = [], [], [], None
    for _ in range(repeat):
        c0 = time.process_time()
        out = fn()
        c1 = time.process_time()
        ref()
        c2 = time.process_time()
        t_fn.append(c1 - c0)
        t_ref.append(c2 - c1)
        ratios.append((c1 - c0) / max(c2 - c1, 1e-9))
    return float(np.median(t_fn)), float(np.median(t_ref)), float(np.median(ratios)), out


def timed(fn, repeat):
    cpu, wall, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return float(np.median(cpu)), float(np.median(wall)), out


def photutils_2dg(rois):
    """photutils.centroids.centroid_2dg on each ROI (a per-image fit: loop). Offsets from the centre pixel."""
    from photutils.centroids import centroid_2dg

    k = rois.shape[-1]
    out = np.empty((rois.shape[0], 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for m, r in enumerate(rois):
            out[m] = np.asarray(centroid_2dg(r), dtype=float) - k // 2
    return out


def run(n, sizes, dtypes, sigma, n_photons, read_noise_e, repeat, n_slow, seed):
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass
    results = []
    for k in sizes:
        rng = np.random.default_rng([seed, k])
        x0 = rng.uniform(-0.5, 0.5, n)
        y0 = rng.uniform(-0.5, 0.5, n)
        mean = n_photons * PixelGaussian(sigma).stamp(x0, y0, k)
        data64 = rng.poisson(mean) + rng.normal(0.0, read_noise_e, mean.shape)
        crlb = float(theory.crlb(n_photons, sigma, read_noise_e))
        for dtype in dtypes:
            data = data64.astype(dtype)
            rows = {}
            cog = get_centroider("cog")
            for label, name, settings in estimators(sigma, k, read_noise_e):
                est = get_centroider(name, **settings)
                est(data[:100])  # warm-up: LUTs, caches
                cpu, cpu_cog, ratio, xy = paired(
                    lambda est=est, data=data: est(data), lambda cog=cog, data=data: cog(data), repeat
                )
                err = xy[:, 0].astype(float) - x0
                rows[label] = {
                    "name": name,
                    "settings": {a: (b if not isinstance(b, float) else round(b, 6)) for a, b in settings.items()},
                    "n": n, "cpu_s": cpu, "cog_cpu_s_paired": cpu_cog, "paired_ratio": ratio, "rois_per_s": n / cpu,
                    "rms_x": float(np.sqrt(np.nanmean(err**2))), "nan_fraction": float(np.isnan(err).mean()),
                }
            m = min(n_slow, n)
            slow = [("ilsqf", lambda d: get_centroider("ilsqf", sigma_psf=sigma)(d), "ilsqf")]
            try:
                import photutils  # noqa: F401

                slow.append(("photutils_centroid_2dg", photutils_2dg, None))
            except ImportError:  # pragma: no cover
                pass
            for label, fn, name in slow:
                cpu, wall, xy = timed(lambda fn=fn, data=data, m=m: fn(data[:m]), 1)
                err = xy[:, 0].astype(float) - x0[:m]
                rows[label] = {
                    "name": name, "n": m, "cpu_s": cpu, "wall_s": wall, "rois_per_s": m / cpu, "extrapolated": True,
                    "rms_x": float(np.sqrt(np.nanmean(err**2))), "nan_fraction": float(np.isnan(err).mean()),
                }
            # RMS of the fast estimators on the same subset, for the like-for-like comparison
            for label in ("lsq", "mle", "cog"):
                name, settings = next((nm, st) for lb, nm, st in estimators(sigma, k, read_noise_e) if lb == label)
                xy = get_centroider(name, **settings)(data[:m])
                rows[label]["rms_x_subset"] = float(np.sqrt(np.nanmean((xy[:, 0] - x0[:m]) ** 2)))
            base = rows["cog"]["cpu_s"] / rows["cog"]["n"]
            for label, r in rows.items():
                # paired ratio (median of back-to-back rounds) where measured, else per-ROI time / cog's
                r["ratio_to_cog"] = r.get("paired_ratio", (r["cpu_s"] / r["n"]) / base)
                r["paper_table1_ratio"] = PAPER_TABLE1.get(label)
                tgt = TARGET_RATIO.get(label)
                if label == "mle_fixed_bg":
                    tgt = TARGET_RATIO["mle"]
                r["target_ratio"] = tgt
                r["meets_target"] = None if tgt is None else bool(r["ratio_to_cog"] <= tgt)
            lsq_speedup = rows["ilsqf"]["cpu_s"] / rows["ilsqf"]["n"] / (rows["lsq"]["cpu_s"] / rows["lsq"]["n"])
            results.append({
                "roi": k, "dtype": np.dtype(dtype).name, "sigma_psf": sigma, "n_photons": n_photons,
                "read_noise_e": read_noise_e, "crlb_x": crlb,
                "theory_centroid_error": {c: float(theory.centroid_error(n_photons, sigma, k, read_noise_e, c))
                                          for c in ("none", "full", "linear")},
                "estimators": rows,
                "lsq_speedup_over_ilsqf": lsq_speedup,
                "targets": {
                    "mle_rois_per_s_7x7": TARGET_MLE_RATE_7 if k == 7 else None,
                    "mle_meets_rate": bool(rows["mle"]["rois_per_s"] >= TARGET_MLE_RATE_7) if k == 7 else None,
                    "lsq_speedup_target": TARGET_LSQ_SPEEDUP,
                    "lsq_meets_speedup": bool(lsq_speedup >= TARGET_LSQ_SPEEDUP),
                },
            })
    return results


def print_table(results):
    for res in results:
        print(f"\n== ROI {res['roi']}x{res['roi']}, {res['dtype']}, sigma_psf {res['sigma_psf']}, "
              f"Np {res['n_photons']:g}, read noise {res['read_noise_e']} e-; CRLB {res['crlb_x']:.5f} px; "
              f"theory CoG/full/linear {res['theory_centroid_error']['none']:.5f}/"
              f"{res['theory_centroid_error']['full']:.5f}/"
              f"{res['theory_centroid_error']['linear']:.5f} px")
        print(f"{'estimator':24s} {'n':>7s} {'ROIs/s':>12s} {'x cog':>9s} {'paper':>7s} {'target':>7s} "
              f"{'RMS x px':>9s} {'RMS/CRLB':>8s} {'NaN':>6s}")
        for label, r in res["estimators"].items():
            paper = "" if r["paper_table1_ratio"] is None else f"{r['paper_table1_ratio']:g}"
            tgt = "" if r["target_ratio"] is None else f"<={r['target_ratio']:g}" + ("" if r["meets_target"] else "!")
            print(f"{label:24s} {r['n']:7d} {r['rois_per_s']:12.0f} {r['ratio_to_cog']:9.2f} {paper:>7s} {tgt:>7s} "
                  f"{r['rms_x']:9.5f} {r['rms_x'] / res['crlb_x']:8.3f} {r['nan_fraction']:6.3f}")
        print(f"lsq / ilsqf speed-up: {res['lsq_speedup_over_ilsqf']:.0f} x (target >= {TARGET_LSQ_SPEEDUP:g}); "
              f"RMS on the ilsqf subset: ilsqf {res['estimators']['ilsqf']['rms_x']:.5f}, lsq "
              f"{res['estimators']['lsq']['rms_x_subset']:.5f}, mle {res['estimators']['mle']['rms_x_subset']:.5f}, "
              f"photutils {res['estimators'].get('photutils_centroid_2dg', {}).get('rms_x', float('nan')):.5f}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=100_000, help="ROIs per batch (default 1e5)")
    p.add_argument("--sizes", type=int, nargs="+", default=[3, 7])
    p.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    p.add_argument("--sigma", type=float, default=0.6, help="PSF sigma in px (default 0.6)")
    p.add_argument("--n-photons", type=float, default=1e4)
    p.add_argument("--read-noise", type=float, default=10.0)
    p.add_argument("--repeat", type=int, default=5, help="runs per estimator; the median is reported")
    p.add_argument("--n-slow", type=int, default=300, help="ROIs for ilsqf and photutils (extrapolated)")
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--out", default="bench_estimators.json", help="JSON output file")
    a = p.parse_args(argv)
    results = run(a.n, a.sizes, a.dtypes, a.sigma, a.n_photons, a.read_noise, a.repeat, a.n_slow, a.seed)
    print_table(results)
    cmd_args = argv if argv is not None else __import__("sys").argv[1:]
    meta = {"command": "python scripts/bench_estimators.py " + " ".join(cmd_args),
            "python": platform.python_version(), "numpy": np.__version__, "machine": platform.machine(),
            "cpu_count": os.cpu_count(), "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "timing": "median CPU time (time.process_time) of --repeat runs, one thread"}
    with open(a.out, "w") as fh:
        json.dump({"meta": meta, "results": results}, fh, indent=1)
    print(f"\nwrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
