"""Benchmark of the full-frame pipeline against one pass over the frame, sep and photutils.

One 2048 x 2048 uint16 frame with 200 stars (sigma_psf 0.85 px, read noise
10 e-, background 100 e-, fluxes log-uniform in 1e3..1e5 e-), BLAS and
OpenCV pinned to one thread. Times are medians of repeated runs:

- ``frame.sum()``: one pass over the frame (numpy, uint16 -> uint64);
- ``process_frame`` with ``cog_lut`` 3x3 (background, search, ROIs,
  centroids, photometry, angles with a camera), and with ``mle`` 3x3 and 5x5
  (at sigma_psf 0.85 a 3x3 ROI holds 85% of the light: the 5x5 ROI lets the
  MLE use the rest);
- sep (where installed): ``Background`` + ``extract`` + ``winpos`` on the same
  frame (its float32 conversion included and reported separately);
- photutils (where installed): ``DAOStarFinder`` after a sigma-clipped
  background.

Each method's RMS x/y error against truth (matched stars, mutual nearest
within 2 px) and completeness are reported next to its time.

``false_detections``: the false-detection rate per frame of ``process_frame``
(``cog_lut`` 3x3, the default threshold of 5 noise sigma and the default
``min_snr``) on `--false-frames` further rendered frames of the same kind
(other seeds) and as many noise-only frames: a detection is false when no
true star lies within 2 px of it. Reported per frame: all false detections,
those left without the LOW_SNR flag, and the true stars that carry LOW_SNR.

Run::

    python scripts/bench_pipeline.py --json bench_pipeline.json
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)

from startrack.camera import Camera  # noqa: E402
from startrack.detector import Detector  # noqa: E402
from startrack.pipeline import match_to_truth, process_frame  # noqa: E402
from startrack.psf import PixelGaussian  # noqa: E402
from startrack.rendering import render_field  # noqa: E402
from startrack.table import to_jsonable  # noqa: E402


def timed(fn, repeats):
    """(median seconds, last result) of `repeats` calls of fn()."""
    ts, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out, ts


def score(xy, truth, shape):
    d2t, found, usable = match_to_truth(xy, truth, radius=2.0, shape=shape)
    m = d2t >= 0
    ex = xy[m, 0] - np.asarray(truth["x"])[d2t[m]]
    ey = xy[m, 1] - np.asarray(truth["y"])[d2t[m]]
    fin = np.isfinite(ex) & np.isfinite(ey)
    return {
        "n_detected": int(len(xy)),
        "n_matched": int(m.sum()),
        "n_false": int((~m).sum()),
        "completeness": float(found.sum() / usable.sum()),
        "rms_x": float(np.sqrt(np.mean(ex[fin] ** 2))),
        "rms_y": float(np.sqrt(np.mean(ey[fin] ** 2))),
        "max_abs_err": float(np.max(np.abs(np.concatenate([ex[fin], ey[fin]])))),
    }


def false_detections(det, shape, n_stars, sg, seed, n_frames, psf):
    """False detections per frame on rendered frames with truth and on noise-only frames (see module doc)."""
    from startrack.flags import Flag

    low = int(Flag.LOW_SNR)
    out = {}
    for kind in ("stars", "noise_only"):
        n_false, n_false_kept, n_true_low, snr_false = [], [], [], []
        for i in range(n_frames):
            s = seed + 1000 + i
            if kind == "stars":
                frame, truth, _ = render_field(shape, n_stars, psf, det, s, flux_range_e=(1e3, 1e5),
                                               min_separation=8.0)
                txy = truth.xy()
            else:
                frame = det.noise_frame(rng=s)
                txy = np.zeros((0, 2))
            stars = process_frame(frame, estimator="cog_lut", roi=3, sigma_psf=sg)
            xy = np.stack([np.asarray(stars["roi_x"], float), np.asarray(stars["roi_y"], float)], 1)
            est = stars.xy()
            xy = np.where(np.isfinite(est), est, xy)
            if len(txy):
                d2 = ((xy[:, None, :] - txy[None, :, :]) ** 2).sum(-1).min(axis=1)
            else:
                d2 = np.full(len(xy), np.inf)
            false = d2 > 4.0
            fl = np.asarray(stars["flags"], dtype=np.int64)
            n_false.append(int(false.sum()))
            n_false_kept.append(int((false & ((fl & low) == 0)).sum()))
            n_true_low.append(int((~false & ((fl & low) != 0)).sum()))
            snr_false.extend(np.asarray(stars["snr"])[false].tolist())
        out[kind] = {"frames": n_frames, "false_per_frame": float(np.mean(n_false)),
                     "false_without_low_snr_per_frame": float(np.mean(n_false_kept)),
                     "true_with_low_snr_per_frame": float(np.mean(n_true_low)),
                     "false_counts": n_false, "snr_of_false_median": float(np.median(snr_false)) if snr_false else None,
                     "snr_of_false_max": float(np.max(snr_false)) if snr_false else None}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--stars", type=int, default=200)
    ap.add_argument("--sigma-psf", type=float, default=0.85)
    ap.add_argument("--read-noise", type=float, default=10.0)
    ap.add_argument("--background", type=float, default=100.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=31, help="timed runs of the fast methods (median reported)")
    ap.add_argument("--slow-repeats", type=int, default=5, help="timed runs of sep and photutils")
    ap.add_argument("--json", default=None, help="write the results here (default: print only)")
    ap.add_argument("--false-frames", type=int, default=10,
                    help="rendered frames and noise-only frames for the false-detection rate (0: skip)")
    ap.add_argument("--pipeline", default="cog_lut:3,mle:3,mle:5",
                    help="process_frame runs as estimator:roi, comma-separated (cog_lut:3 is the timing target)")
    args = ap.parse_args(argv)

    shape = (args.size, args.size)
    sg = args.sigma_psf
    det = Detector(shape, read_noise_e=args.read_noise, background_e=args.background, offset_adu=100.0)
    frame, truth, settings = render_field(shape, args.stars, PixelGaussian(sg), det, args.seed,
                                          flux_range_e=(1e3, 1e5), min_separation=8.0)
    cam = Camera.from_fov(10.0, shape)
    res = {"settings": {"shape": list(shape), "n_stars": args.stars, "sigma_psf": sg, "read_noise_e": args.read_noise,
                        "background_e": args.background, "frame_dtype": str(frame.dtype), "seed": args.seed,
                        "repeats": args.repeats, "threads": 1, "cv2_threads": cv2.getNumThreads()},
           "methods": {}}

    t_sum, _, _ = timed(lambda: frame.sum(), args.repeats)
    res["frame_sum_ms"] = t_sum * 1e3

    for spec in args.pipeline.split(","):
        est, roi = spec.split(":")
        kw = dict(estimator=est, roi=int(roi), sigma_psf=sg, camera=cam)
        process_frame(frame, **kw)  # warm up: imports, model LUT (cached)
        t, stars, _ = timed(lambda kw=kw: process_frame(frame, **kw), args.repeats)
        steps = {}
        for _ in range(5):
            for k, v in process_frame(frame, **kw).meta["timings_ms"].items():
                steps.setdefault(k, []).append(v)
        entry = {"time_ms": t * 1e3, "steps_ms": {k: float(np.median(v)) for k, v in steps.items()}}
        entry.update(score(stars.xy(), truth, shape))
        res["methods"][f"process_frame[{est} {roi}x{roi}]"] = entry

    try:
        import sep

        def run_sep():
            data = frame.astype(np.float32)
            bkg = sep.Background(data)
            sub = data - bkg
            obj = sep.extract(sub, 5.0, err=bkg.globalrms)
            x, y, _ = sep.winpos(sub, obj["x"], obj["y"], np.full(len(obj), sg))
            return np.stack([x, y], axis=1)

        run_sep()
        t, xy, _ = timed(run_sep, args.slow_repeats)
        data = frame.astype(np.float32)
        t_conv, _, _ = timed(lambda: frame.astype(np.float32), args.repeats)
        entry = {"time_ms": t * 1e3, "float32_conversion_ms": t_conv * 1e3, "version": sep.__version__}
        entry.update(score(xy, truth, shape))
        # extract's own centroids (isophotal barycentres) for reference
        bkg = sep.Background(data)
        obj = sep.extract(data - bkg, 5.0, err=bkg.globalrms)
        entry["extract_only"] = score(np.stack([obj["x"], obj["y"]], 1), truth, shape)
        res["methods"]["sep"] = entry
    except ImportError:
        res["methods"]["sep"] = None

    try:
        import photutils
        from astropy.stats import sigma_clipped_stats
        from photutils.detection import DAOStarFinder

        def run_dao():
            data = frame.astype(np.float64)
            _, med, std = sigma_clipped_stats(data, sigma=3.0)
            finder = DAOStarFinder(fwhm=2.3548 * sg, threshold=5.0 * std)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tab = finder(data - med)
            cx, cy = ("x_centroid", "y_centroid") if "x_centroid" in tab.colnames else ("xcentroid", "ycentroid")
            return np.stack([np.asarray(tab[cx]), np.asarray(tab[cy])], axis=1)

        t, xy, _ = timed(run_dao, max(1, args.slow_repeats // 2))
        entry = {"time_ms": t * 1e3, "version": photutils.__version__}
        entry.update(score(xy, truth, shape))
        res["methods"]["photutils.DAOStarFinder"] = entry
    except ImportError:
        res["methods"]["photutils.DAOStarFinder"] = None

    if args.false_frames > 0:
        res["false_detections"] = false_detections(det, shape, args.stars, sg, args.seed, args.false_frames,
                                                   PixelGaussian(sg))
        res["false_detections"]["min_snr"] = 3.5
        res["false_detections"]["threshold"] = 5.0

    pf = res["methods"]["process_frame[cog_lut 3x3]"]
    mles = {k: v for k, v in res["methods"].items() if k.startswith("process_frame[mle")}
    mle_key = min(mles, key=lambda k: mles[k]["rms_x"] + mles[k]["rms_y"])
    pm = mles[mle_key]
    sp = res["methods"].get("sep")
    res["summary"] = {
        "process_frame_ms": pf["time_ms"],
        "process_frame_over_frame_sum": pf["time_ms"] / res["frame_sum_ms"],
        "target_process_frame_le_15ms": pf["time_ms"] <= 15.0,
    }
    if "false_detections" in res:
        fd = res["false_detections"]
        res["summary"].update({
            "false_detections_per_frame": fd["stars"]["false_per_frame"],
            "false_detections_without_low_snr_per_frame": fd["stars"]["false_without_low_snr_per_frame"],
            "noise_only_false_detections_per_frame": fd["noise_only"]["false_per_frame"],
            "noise_only_false_without_low_snr_per_frame": fd["noise_only"]["false_without_low_snr_per_frame"],
        })
    if sp:
        res["summary"].update({
            "sep_over_process_frame": sp["time_ms"] / pf["time_ms"],
            "target_7x_faster_than_sep": sp["time_ms"] / pf["time_ms"] >= 7.0,
            "mle_best": mle_key,
            "mle_rms_x_over_sep": pm["rms_x"] / sp["rms_x"],
            "mle_rms_y_over_sep": pm["rms_y"] / sp["rms_y"],
            "target_mle_at_or_below_sep": pm["rms_x"] <= sp["rms_x"] and pm["rms_y"] <= sp["rms_y"],
        })
    text = json.dumps(to_jsonable(res, nonfinite="null"), indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
