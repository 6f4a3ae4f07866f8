"""The star tracker over synthetic sequences: accuracy, honesty of the uncertainties, rate, speed and recovery.

Sequences from the Yale Bright Star Catalogue (packaged BSC5), 11.4 deg x 8.6
deg field, 1024 x 768 pixels, 10 Hz, 50 ms exposures, 12-bit ADC, sigma_psf
0.7 px, 10 e- read noise, 20 mm aperture; every star's image integrated along
its path during the exposure (smear). Random starting attitudes (boresight
uniform on the sphere, roll uniform), constant body rates about the boresight
(z) and across it (a random direction in the x-y plane).

1. The table: 200 frames at 0.1, 1 and 3 deg/s, both axes, with the
   smear-aware tracker (``Tracker(exposure_s=...)``): solved and tracked
   fractions, false attitudes, RMS cross-boresight and roll errors against the
   reported sigmas, mean NEES (3 when the covariance is honest), rate error
   after 10 frames, median time per tracking frame and per lost-in-space solve
   of the same frames (every 10th frame solved again from scratch).
2. The figure: tracked fraction, errors, rate error and time per frame
   against the rate across the boresight, 0-5 deg/s, with and without the
   smeared model (``smear_aware=False``: every star a static spot, ``cog_lut``).
3. Recovery: 5 blank frames (a blinded sensor) and a sudden 10 deg slew in
   the middle of a 1 deg/s sequence.

Run (one core; the times are medians)::

    OPENBLAS_NUM_THREADS=1 python scripts/tracker_study.py --json tracker_study.json \\
        --figure docs/figures/tracking_rate.png

``--quick`` runs a small version (40 frames, fewer rates).
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from startrack.camera import Camera  # noqa: E402
from startrack.detector import Detector  # noqa: E402
from startrack.motion import Trajectory  # noqa: E402
from startrack.psf import PixelGaussian  # noqa: E402
from startrack.sequence import Tracker  # noqa: E402
from startrack.sequence.evaluate import attitude_errors  # noqa: E402
from startrack.sequence.files import sequence_frames  # noqa: E402
from startrack.table import to_jsonable  # noqa: E402

cv2.setNumThreads(1)

SHAPE = (768, 1024)
FOV = 11.4
FPS = 10.0
EXPOSURE = 0.05
SIGMA = 0.7


def setup():
    cam = Camera.from_fov(FOV, SHAPE)
    det = Detector(SHAPE, read_noise_e=10.0, exposure_s=EXPOSURE, bit_depth=12)
    return cam, det, PixelGaussian(SIGMA)


def random_start(rng):
    """(ra, dec, roll) deg: boresight uniform on the sphere, roll uniform."""
    v = rng.normal(size=3)
    v /= np.linalg.norm(v)
    return (float(np.degrees(np.arctan2(v[1], v[0])) % 360), float(np.degrees(np.arcsin(v[2]))),
            float(rng.uniform(0, 360)))


def rate_vector(rate, axis, rng):
    if axis == "boresight":
        return [0.0, 0.0, float(rate)]
    a = rng.uniform(0, 2 * np.pi)
    return [float(rate * np.cos(a)), float(rate * np.sin(a)), 0.0]


def run(traj, n, seed, *, smear_aware=True, blank=(), slew_at=None, lis_every=0):
    """Track one sequence; per-frame records and the lost-in-space times of every `lis_every`-th frame."""
    cam, det, psf = setup()
    trajs = [traj]
    if slew_at is not None:  # a sudden 10 deg turn about the camera x axis between two frames
        t_slew = (slew_at - 0.25) / FPS
        R1 = Rotation.from_rotvec([np.radians(10.0), 0, 0]) * traj.at(t_slew)
        trajs.append(Trajectory.constant_rate(R1, traj.rate_deg_s(0.0)[0], t_slew))
    gens = [sequence_frames(t, n_frames=n, fps=FPS, camera=cam, detector=det, psf=psf, seed=seed, blank_frames=blank)
            for t in trajs]
    tr = Tracker(fov_deg=FOV, saturation=det.saturation_adu, exposure_s=EXPOSURE, smear_aware=smear_aware,
                 sigma_psf=SIGMA)
    lis = Tracker(fov_deg=FOV, saturation=det.saturation_adu, exposure_s=EXPOSURE, smear_aware=smear_aware,
                  sigma_psf=SIGMA)
    recs, lis_ms = [], []
    for k in range(n):
        items = [next(g) for g in gens]
        which = 1 if slew_at is not None and k >= slew_at else 0
        t, frame, _ = items[which]
        R_true = trajs[which].at(t).as_matrix()
        w_true = trajs[which].rate_deg_s(t)[0]
        r = tr.step(frame, t)
        rec = {"frame": k, "t_s": t, "mode": r.mode, "solved": r.solved, "reason": r.reason, "n_stars": r.n_stars,
               "time_ms": r.time_ms, "sigma_cross_arcsec": r.sigma_cross_arcsec,
               "sigma_roll_arcsec": r.sigma_roll_arcsec, "rate_source": r.rate_source}
        if r.solved:
            rec.update(attitude_errors(r.rotation, r.covariance, R_true))
            rec["err_rate_deg_s"] = float(np.linalg.norm(r.rate_deg_s - w_true))
        recs.append(rec)
        if lis_every and k % lis_every == 5:
            lis.reset()
            lr = lis.step(frame, t)
            if lr.solved:
                lis_ms.append(lr.time_ms)
    return recs, lis_ms


def timing(n, seed, rate=0.1, rng=None, passes=3):
    """Median time per frame, ms: tracking (static cog_lut path: 0.1 deg/s smears under 1 px) and lost in space.

    The same frames (rendered first) go through a warm tracker `passes` times; lost in space solves each
    frame from scratch (``Tracker.reset()`` before every step). The medians of the passes' medians.
    """
    cam, det, psf = setup()
    rng = np.random.default_rng(seed) if rng is None else rng
    traj = Trajectory.constant_rate(random_start(rng), rate_vector(rate, "across", rng))
    frames = list(sequence_frames(traj, n_frames=n, fps=FPS, camera=cam, detector=det, psf=psf, seed=seed))
    kw = dict(fov_deg=FOV, saturation=det.saturation_adu, exposure_s=EXPOSURE, sigma_psf=SIGMA)
    warm = Tracker(**kw)
    warm.step(frames[0][1], frames[0][0])
    trk, lis, trk_cpu, lis_cpu = [], [], [], []

    def step(tracker, f, t):
        c0 = time.process_time()
        r = tracker.step(f, t)
        return r, (time.process_time() - c0) * 1e3

    for _ in range(passes):
        tr = Tracker(**kw)
        ms = [step(tr, f, t) for t, f, _ in frames]
        ok = [(r, c) for r, c in ms if r.solved and r.mode == "tracking"]
        trk.append(np.median([r.time_ms for r, _ in ok]))
        trk_cpu.append(np.median([c for _, c in ok]))
        ls = Tracker(**kw)
        out, cpu = [], []
        for t, f, _ in frames[::2]:
            ls.reset()
            r, c = step(ls, f, t)
            if r.solved:
                out.append(r.time_ms)
                cpu.append(c)
        lis.append(np.median(out))
        lis_cpu.append(np.median(cpu))
    return {"rate_deg_s": rate, "frames": n, "ms_tracking": float(np.median(trk)),
            "ms_lost_in_space": float(np.median(lis)), "ratio": float(np.median(lis) / np.median(trk)),
            "cpu_ms_tracking": float(np.median(trk_cpu)), "cpu_ms_lost_in_space": float(np.median(lis_cpu)),
            "load_average": os.getloadavg()[0]}


def summary(recs, lis_ms=()):
    def arr(key, where=None):
        v = np.array([r.get(key, np.nan) for r in recs if where is None or where(r)], dtype=float)
        return v[np.isfinite(v)]

    def rms(v):
        return float(np.sqrt(np.mean(v ** 2))) if len(v) else float("nan")

    n = len(recs)
    lock, late = 0, []
    for r in recs:
        lock = lock + 1 if r["solved"] and r["rate_source"] == "fit" else 0
        if lock > 10:
            late.append(r["err_rate_deg_s"])
    trk = arr("time_ms", lambda r: r["solved"] and r["mode"] == "tracking")
    out = {
        "frames": n,
        "solved_after_first": float(np.mean([r["solved"] for r in recs[1:]])),
        "tracked": float(np.mean([r["solved"] and r["mode"] == "tracking" for r in recs])),
        "false": int(np.count_nonzero(arr("err_cross_arcsec") > 60.0)),
        "rms_cross_arcsec": rms(arr("err_cross_arcsec")),
        "sigma_cross_arcsec": rms(arr("sigma_cross_arcsec", lambda r: r["solved"])),
        "rms_roll_arcsec": rms(arr("err_roll_arcsec")),
        "sigma_roll_arcsec": rms(arr("sigma_roll_arcsec", lambda r: r["solved"])),
        "mean_nees": float(np.mean(arr("nees"))) if len(arr("nees")) else float("nan"),
        "rms_rate_deg_s": rms(np.array(late, dtype=float)),
        "ms_tracking": float(np.median(trk)) if len(trk) else float("nan"),
        "ms_lost_in_space": float(np.median(lis_ms)) if len(lis_ms) else float("nan"),
        "mean_stars": float(np.mean(arr("n_stars", lambda r: r["solved"]))),
    }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--rates", type=float, nargs="+", default=[0.1, 1.0, 3.0])
    ap.add_argument("--sweep", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0])
    ap.add_argument("--sweep-frames", type=int, default=60)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--figure", default=None)
    ap.add_argument("--timing-only", action="store_true", help="only the tracking / lost-in-space timing")
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.sweep, args.sweep_frames = 40, [0.0, 1.0, 3.0], 30
    rng = np.random.default_rng(args.seed)
    doc = {"table": [], "sweep": [], "recovery": {}}
    t0 = time.time()
    if args.timing_only:
        doc["timing"] = timing(40 if args.quick else 100, args.seed)
        print(json.dumps(doc["timing"]))
        if args.json:
            with open(args.json, "w") as fh:
                json.dump(to_jsonable(doc, nonfinite="null"), fh, indent=1)
        return
    for rate in args.rates:
        for axis in ("boresight", "across"):
            start, w = random_start(rng), None
            w = rate_vector(rate, axis, rng)
            seed = int(rng.integers(2 ** 31))
            recs, lis_ms = run(Trajectory.constant_rate(start, w), args.frames, seed, lis_every=10)
            row = {"rate_deg_s": rate, "axis": axis, "start_deg": start, "w_deg_s": w, **summary(recs, lis_ms)}
            doc["table"].append(row)
            print(json.dumps(to_jsonable(row)), f"[{time.time() - t0:.0f} s]", flush=True)
    for rate in args.sweep:
        start = random_start(rng)
        w = rate_vector(rate, "across", rng)
        seed = int(rng.integers(2 ** 31))
        for aware in (True, False):
            recs, _ = run(Trajectory.constant_rate(start, w), args.sweep_frames, seed, smear_aware=aware)
            row = {"rate_deg_s": rate, "smear_aware": aware, "start_deg": start, **summary(recs)}
            doc["sweep"].append(row)
            print(json.dumps(to_jsonable(row)), f"[{time.time() - t0:.0f} s]", flush=True)
    n_rec = max(args.frames // 4, 30)
    start = random_start(rng)
    w = rate_vector(1.0, "across", rng)
    for name, kw in (("blank", {"blank": range(n_rec // 2, n_rec // 2 + 5)}), ("slew", {"slew_at": n_rec // 2})):
        recs, _ = run(Trajectory.constant_rate(start, w), n_rec, int(rng.integers(2 ** 31)), **kw)
        k0 = n_rec // 2
        doc["recovery"][name] = {**summary(recs), "window": [
            {k: r[k] for k in ("frame", "mode", "solved", "reason", "n_stars")} for r in recs[k0 - 2:k0 + 9]]}
        print(name, json.dumps(to_jsonable(doc["recovery"][name]["window"])), flush=True)
    doc["elapsed_s"] = time.time() - t0
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(to_jsonable(doc, nonfinite="null"), fh, indent=1)
    print_table(doc)
    if args.figure:
        figure(doc, args.figure)


def print_table(doc):
    print("| rate deg/s | axis | solved after 1st | tracked | false | RMS cross \" | sigma cross \" | RMS roll \" "
          "| sigma roll \" | mean NEES | rate RMS deg/s | ms tracking | ms lost in space | stars |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in doc["table"]:
        print(f"| {r['rate_deg_s']:g} | {r['axis']} | {100 * r['solved_after_first']:.1f} % "
              f"| {100 * r['tracked']:.1f} % | {r['false']} | {r['rms_cross_arcsec']:.2f} "
              f"| {r['sigma_cross_arcsec']:.2f} | "
              f"{r['rms_roll_arcsec']:.1f} | {r['sigma_roll_arcsec']:.1f} | {r['mean_nees']:.2f} | "
              f"{r['rms_rate_deg_s']:.4f} | {r['ms_tracking']:.1f} | {r['ms_lost_in_space']:.1f} | "
              f"{r['mean_stars']:.1f} |")


def figure(doc, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    variants = ((True, "o-", "smeared model (mle, smear_px)"), (False, "s--", "static spots (cog_lut)"))
    for aware, style, label in variants:
        rows = [r for r in doc["sweep"] if r["smear_aware"] == aware]
        x = [r["rate_deg_s"] for r in rows]
        ax[0, 0].plot(x, [100 * r["tracked"] for r in rows], style, label=label)
        ax[0, 1].semilogy(x, [r["rms_cross_arcsec"] for r in rows], style, label=f"cross, {label}")
        ax[0, 1].semilogy(x, [r["rms_roll_arcsec"] for r in rows], style, alpha=0.5, label=f"roll, {label}")
        ax[1, 0].semilogy(x, [max(r["rms_rate_deg_s"], 1e-5) for r in rows], style, label=label)
        ax[1, 1].plot(x, [r["ms_tracking"] for r in rows], style, label=label)
    rows = [r for r in doc["sweep"] if r["smear_aware"]]
    ax[0, 1].semilogy([r["rate_deg_s"] for r in rows], [r["sigma_cross_arcsec"] for r in rows], "k:",
                      label="reported sigma cross (smeared model)")
    ax[0, 0].set_ylabel("frames tracked (%)")
    ax[0, 1].set_ylabel("RMS attitude error (arcsec)")
    ax[1, 0].set_ylabel("RMS rate error after 10 frames (deg/s)")
    ax[1, 1].set_ylabel("median time per tracking frame (ms)")
    for a in ax.ravel():
        a.set_xlabel("rate across the boresight (deg/s)")
        a.grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8)
    ax[0, 1].legend(fontsize=6)
    fig.suptitle("Star tracker against rate: 11.4 x 8.6 deg, 1024 x 768, 10 Hz, 50 ms exposures (BSC5)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
