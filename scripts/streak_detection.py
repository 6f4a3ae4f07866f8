"""Completeness of streak detection against flux: static search, matched filter (rate known), bank (rate unknown).

Frames of ``--size`` x ``--size`` pixels hold a grid of streaks of one
length (10 and 20 px), one direction per frame (random), random sub-pixel
positions, all of one total flux; the noise is Poisson (background 100 e-)
plus 5 e- read noise. Each frame is searched three ways by the pipeline's
detection stage (:func:`startrack.pipeline.stages.find_stars`, threshold 5):

- ``static``: the maximum search on the frame (``smear_px=None``);
- ``matched``: the matched filter of the true streak (``smear_px=(dx, dy)``);
- ``bank``: the bank of lengths and directions (``smear_px="auto"``).

Flux is in units of F5, the total flux a static, pixel-centred star of
sigma_psf needs for its peak pixel to reach the 5-sigma threshold,
``F5 = 5 sigma / f_peak``. A star is found when a detection lies on its
streak (within L/2 + 1.5 px along it and 1.5 px across). False detections
per frame come from ``--noise-frames`` frames without stars. The filtered
searches run at an SNR of 4 and keep each maximum's SNR, so one run gives
their completeness both at the pipeline's threshold (5, or the bank's
raised one) and at the threshold where their false detections per frame
equal the static search's.

Run::

    OPENBLAS_NUM_THREADS=1 python scripts/streak_detection.py --noise-frames 100 \\
        --out docs/streak_detection.json --figure docs/figures/streak_completeness.png
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from startrack.acquire.streaks import bank_threshold, streak_bank, streak_stamp
from startrack.pipeline import PipelineSettings
from startrack.pipeline.stages import find_stars
from startrack.psf import PixelGaussian, smear_nodes

FACTORS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0, 12.0)
LENGTHS = (10.0, 20.0)
METHODS = ("static", "matched", "bank")


def add_streaks(image, xy, flux, smear, sigma):
    """Add streaks (mid-exposure at `xy`, vector `smear`, total `flux` e-) to `image`; light off the frame is lost."""
    dx, dy = smear
    u, w = smear_nodes(math.hypot(dx, dy))
    half = math.ceil(max(abs(dx), abs(dy)) / 2 + 5 * sigma) + 1
    k = 2 * half + 1
    cx = np.floor(xy[:, 0] + 0.5).astype(int)
    cy = np.floor(xy[:, 1] + 0.5).astype(int)
    ox = (xy[:, 0] - cx)[:, None] + u[None, :] * dx
    oy = (xy[:, 1] - cy)[:, None] + u[None, :] * dy
    st = PixelGaussian(sigma).stamp(ox.ravel(), oy.ravel(), k).reshape(len(xy), len(u), k, k)
    stamps = np.einsum("m,nmji->nji", w, st) * flux
    offs = np.arange(-half, half + 1)
    rows = np.broadcast_to(cy[:, None, None] + offs[None, :, None], stamps.shape)
    cols = np.broadcast_to(cx[:, None, None] + offs[None, None, :], stamps.shape)
    ok = (rows >= 0) & (rows < image.shape[0]) & (cols >= 0) & (cols < image.shape[1])
    np.add.at(image, (rows[ok], cols[ok]), stamps[ok])


def noisy(mean, read_noise_e, rng):
    return rng.poisson(mean).astype(np.float32) + rng.normal(0.0, read_noise_e, mean.shape).astype(np.float32)


def grid_positions(size, spacing, rng):
    c = np.arange(spacing, size - spacing + 1, spacing, dtype=float)
    gx, gy = np.meshgrid(c, c)
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return xy + rng.uniform(-spacing / 8, spacing / 8, xy.shape)


TIMES_MS: dict = {}


#: threshold the filtered searches run at (below any threshold evaluated): detections above a higher
#: threshold are the subset with a higher SNR (a weaker maximum never removes a stronger one)
LOW_THRESHOLD = 4.0


def detect(frame, method, smear, sigma):
    """Detections (n, 2) and their filtered SNR (None for the static search, which runs at 5 sigma)."""
    smear_px = {"static": None, "matched": smear, "bank": "auto"}[method]
    threshold = 5.0 if method == "static" else LOW_THRESHOLD
    t0 = time.perf_counter()
    found = find_stars(frame, PipelineSettings(sigma_psf=sigma, smear_px=smear_px, threshold=threshold, roi=3))
    TIMES_MS.setdefault(method, []).append((time.perf_counter() - t0) * 1e3)
    snr = None if method == "static" else (np.zeros(0) if found.empty else found.streak_snr)
    if found.empty:
        return np.zeros((0, 2)), snr
    return np.stack([found.x, found.y], axis=1).astype(float), snr


def nominal_threshold(method, n_filters):
    """The pipeline's threshold at `threshold`=5: 5 for one kernel, raised for the bank's trials."""
    return bank_threshold(5.0, n_filters) if method == "bank" else 5.0


def equal_rate_threshold(snrs, n_frames, rate):
    """The lowest SNR threshold whose false detections per frame (from noise-frame maxima) are at most `rate`."""
    v = np.sort(np.concatenate(snrs))[::-1]
    allowed = int(math.floor(rate * n_frames))
    if allowed >= len(v):
        return LOW_THRESHOLD
    return float(v[allowed])


def match(det, xy, smear, along_tol, across_tol):
    """Found flags of the true streaks and the number of detections on no streak."""
    length = math.hypot(*smear)
    e = np.asarray(smear) / length
    if len(det) == 0:
        return np.zeros(len(xy), bool), 0
    d = det[:, None, :] - xy[None, :, :]
    along = np.abs(d[..., 0] * e[0] + d[..., 1] * e[1])
    across = np.abs(d[..., 0] * e[1] - d[..., 1] * e[0])
    on = (along <= length / 2 + along_tol) & (across <= across_tol)
    near = (along <= length / 2 + 2 * along_tol + 1) & (across <= 2 * across_tol + 1)
    return on.any(axis=0), int(np.count_nonzero(~near.any(axis=1)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1024, help="frame side, px (default 1024)")
    ap.add_argument("--frames", type=int, default=3, help="star frames per length and flux (default 3)")
    ap.add_argument("--noise-frames", type=int, default=100, help="frames without stars (default 100)")
    ap.add_argument("--sigma-psf", type=float, default=0.6)
    ap.add_argument("--background-e", type=float, default=100.0)
    ap.add_argument("--read-noise-e", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=20261215)
    ap.add_argument("--out", default=None, help="JSON file of the results")
    ap.add_argument("--figure", default=None, help="PNG of completeness against flux")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    ss = np.random.SeedSequence(args.seed)
    seeds = iter(ss.spawn(100000))
    sigma = args.sigma_psf
    noise = math.sqrt(args.background_e + args.read_noise_e**2)
    f_peak = float(PixelGaussian(sigma).stamp(0.0, 0.0, 1)[0, 0, 0])
    f5 = 5.0 * noise / f_peak
    spacing = 64
    t0 = time.perf_counter()

    # false detections per frame: frames without stars; the filters keep the SNR of every maximum
    n_bank = len(streak_bank(sigma))
    noise_snr = {"static": [], "matched_10": [], "matched_20": [], "bank": []}
    for _ in range(args.noise_frames):
        rng = np.random.default_rng(next(seeds))
        frame = noisy(np.full((args.size, args.size), args.background_e), args.read_noise_e, rng)
        theta = rng.uniform(0, math.pi)
        noise_snr["static"].append(np.zeros(len(detect(frame, "static", None, sigma)[0])))
        noise_snr["bank"].append(detect(frame, "bank", None, sigma)[1])
        for length in LENGTHS:
            smear = (length * math.cos(theta), length * math.sin(theta))
            noise_snr[f"matched_{length:g}"].append(detect(frame, "matched", smear, sigma)[1])
    static_rate = float(np.mean([len(v) for v in noise_snr["static"]]))
    false = {"static": {"threshold": 5.0, "mean": static_rate, "total": int(sum(len(v) for v in noise_snr["static"]))}}
    for key, snrs in noise_snr.items():
        if key == "static":
            continue
        method = key.split("_")[0]
        t_nom = nominal_threshold(method, n_bank)
        t_eq = equal_rate_threshold(snrs, args.noise_frames, static_rate)
        false[key] = {"threshold": t_nom, "mean": float(np.mean([np.count_nonzero(v > t_nom) for v in snrs])),
                      "total": int(sum(np.count_nonzero(v > t_nom) for v in snrs)), "equal_rate_threshold": t_eq,
                      "equal_rate_mean": float(np.mean([np.count_nonzero(v > t_eq) for v in snrs]))}
    for v in false.values():
        v["frames"] = args.noise_frames

    rows = []
    for length in LENGTHS:
        t = streak_stamp((length, 0.0), sigma)
        norm = math.sqrt(float(np.sum(t * t)))
        for factor in FACTORS:
            found = {m: [] for m in (*METHODS, "matched_equal", "bank_equal")}
            extra = dict.fromkeys(METHODS, 0)
            cuts = {"matched": (5.0, false[f"matched_{length:g}"]["equal_rate_threshold"]),
                    "bank": (nominal_threshold("bank", n_bank), false["bank"]["equal_rate_threshold"])}
            for _ in range(args.frames):
                rng = np.random.default_rng(next(seeds))
                xy = grid_positions(args.size, spacing, rng)
                theta = rng.uniform(0, math.pi)
                smear = (length * math.cos(theta), length * math.sin(theta))
                mean = np.full((args.size, args.size), args.background_e)
                add_streaks(mean, xy, factor * f5, smear, sigma)
                frame = noisy(mean, args.read_noise_e, rng)
                for m in METHODS:
                    det, snr = detect(frame, m, smear, sigma)
                    if m == "static":
                        ok, n_extra = match(det, xy, smear, 1.5, 1.5)
                    else:
                        t_nom, t_eq = cuts[m]
                        ok, n_extra = match(det[snr > t_nom], xy, smear, 1.5, 1.5)
                        found[f"{m}_equal"].append(match(det[snr > t_eq], xy, smear, 1.5, 1.5)[0])
                    found[m].append(ok)
                    extra[m] += n_extra
            row = {"length_px": length, "flux_over_f5": factor, "flux_e": factor * f5,
                   "filtered_snr": factor * f5 * norm / noise}
            for m in found:
                ok = np.concatenate(found[m])
                row[f"completeness_{m}"] = float(ok.mean())
                row[f"n_{m}"] = int(ok.size)
            for m in METHODS:
                row[f"unmatched_per_frame_{m}"] = extra[m] / args.frames
            rows.append(row)
            print(f"L={length:g} F/F5={factor:g}: " + ", ".join(f"{m} {row[f'completeness_{m}']:.3f}" for m in METHODS),
                  file=sys.stderr)

    false_rate = false
    result = {
        "settings": {"size": args.size, "sigma_psf": sigma, "background_e": args.background_e,
                     "read_noise_e": args.read_noise_e, "noise_e": noise, "threshold": 5.0, "f5_e": f5,
                     "f_peak": f_peak, "frames": args.frames, "noise_frames": args.noise_frames, "seed": args.seed},
        "false_per_frame": false_rate,
        "rows": rows,
        "detection_ms_median": {m: float(np.median(v)) for m, v in TIMES_MS.items()},
        "elapsed_s": time.perf_counter() - t0,
    }
    print(f"F5 = {f5:.1f} e- (noise {noise:.2f} e-, peak fraction {f_peak:.4f})")
    print("false detections per frame (frames without stars): "
          + ", ".join(f"{m} {v['mean']:.3f} ({v['total']}/{v['frames']}) at {v['threshold']:.2f}"
                      for m, v in false_rate.items()))
    print("thresholds at the static search's false rate: "
          + ", ".join(f"{m} {v['equal_rate_threshold']:.2f} ({v['equal_rate_mean']:.2f} per frame)"
                      for m, v in false_rate.items() if "equal_rate_threshold" in v))
    print("median detection time per frame, ms: "
          + ", ".join(f"{m} {v:.0f}" for m, v in result["detection_ms_median"].items()))
    print("| L (px) | F / F5 | filtered SNR | static | matched | bank | matched, equal rate | bank, equal rate |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['length_px']:g} | {r['flux_over_f5']:g} | {r['filtered_snr']:.2f} "
              f"| {r['completeness_static']:.3f} | {r['completeness_matched']:.3f} | {r['completeness_bank']:.3f} "
              f"| {r['completeness_matched_equal']:.3f} | {r['completeness_bank_equal']:.3f} |")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(LENGTHS), figsize=(10, 4), sharey=True)
        for ax, length in zip(axes, LENGTHS):
            sel = [r for r in rows if r["length_px"] == length]
            for m, style in zip((*METHODS, "matched_equal", "bank_equal"), ("o-", "s-", "^-", "s:", "^:")):
                label = m.replace("_equal", ", static's false rate")
                ax.plot([r["flux_over_f5"] for r in sel], [r[f"completeness_{m}"] for r in sel], style, label=label,
                        color={"static": "C0", "matched": "C1", "bank": "C2"}[m.split("_")[0]],
                        mfc="none" if "equal" in m else None)
            ax.axvline(2.5, color="0.6", lw=0.8)
            ax.axhline(0.9, color="0.6", lw=0.8)
            ax.set_xscale("log")
            ax.set_xlabel("total flux / F5 (F5: static star at the 5-sigma threshold)")
            ax.set_title(f"streak {length:g} px, sigma_psf {sigma:g} px")
        axes[0].set_ylabel("completeness")
        axes[0].legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
