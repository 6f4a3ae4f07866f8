"""Robustness of the frame pipeline to real-sensor effects, with and without their handling.

Every condition renders frames through a :class:`startrack.sensor.Sensor`
(one effect at a realistic and at a severe level, plus the two combinations
the docs name) and measures, without handling and with it:

- completeness (matched true stars / true stars on the frame), false
  detections per frame (detections with no true star within 2 px; also
  those without LOW_SNR), and the centroid RMS (per axis, matched stars
  without SATURATED/EDGE/BAD flags) against the Cramer-Rao bound
  (:func:`startrack.theory.crlb` for each star's collected flux, after
  vignetting and response, and the pixel noise of read noise and sky), on
  random fields of 300 stars, 2048 x 2048 px;
- the solve rate of :func:`startrack.pipeline.solve_frame` (a solution
  within 60 arcsec of the true boresight) on catalogue fields (BSC5 to V
  6.5) seen at random attitudes with the same sensor.

Handling: ``dark`` (a master dark of 12 dark frames of the same sensor,
gain 1 e-/ADU given: subtraction and its hot/telegraphic pixels masked), ``flat`` (a master
flat of 12 uniformly lit frames of 20000 e-), ``cosmic_rays="reject"`` (the PSF-sharpness
test of :mod:`startrack.acquire.cosmics`), or ``background="local"`` for
stray light; the clean condition runs all of the first three, to show they
cost nothing. The frames: PSF sigma 0.85 px (pixel-integrated Gaussian),
read noise 10 e-, sky 100 e-/px, offset 100 ADU, 16 bits, 0.5 s exposure,
5.5 um pixels (2048 x 2048 = 1.27 cm^2), fluxes log-uniform in 1e3..1e5 e-.
``cog_lut`` 3 x 3, threshold 5, sigma_psf given. ``--cosmic-methods``
also times the sharpness test against L.A.Cosmic (astroscrappy, if
installed) on the cosmic-ray frames.

BLAS and OpenCV are held to one thread; times are medians. Run::

    python scripts/bench_robustness.py --frames 8 --sky 8 --json docs/robustness.json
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

from startrack.acquire import global_background  # noqa: E402
from startrack.acquire.calibration import master_dark, master_flat  # noqa: E402
from startrack.acquire.cosmics import lacosmic_map, sharpness_map  # noqa: E402
from startrack.camera import Camera  # noqa: E402
from startrack.detector import Detector  # noqa: E402
from startrack.flags import EXCLUDE_SCORING, Flag  # noqa: E402
from startrack.pipeline import process_frame, solve_frame  # noqa: E402
from startrack.psf import PixelGaussian  # noqa: E402
from startrack.rendering import random_stars, render, render_sky  # noqa: E402
from startrack.sensor import Sensor  # noqa: E402
from startrack.sky import attitude_matrix, read_bsc5  # noqa: E402
from startrack.table import Table, to_jsonable  # noqa: E402
from startrack.theory import crlb  # noqa: E402

cv2.setNumThreads(1)

SHAPE = (2048, 2048)
SIGMA = 0.85
READ_NOISE = 10.0
SKY_E = 100.0
EXPOSURE_S = 0.5
FOV_DEG = 15.0
N_STARS = 300
FLAT_E = 20000.0
STACK = 12

#: (name, level, sensor keywords, handling keywords of process_frame; "dark"/"flat" are made per condition)
CONDITIONS = [
    ("clean", "-", {}, {"dark": True, "flat": True, "cosmic_rays": "reject"}),
    ("hot pixels", "1e-4", {"hot_pixels": 1e-4}, {"dark": True}),
    ("hot pixels", "1e-3", {"hot_pixels": 1e-3}, {"dark": True}),
    ("cosmic rays", "5 /cm2/s", {"cosmic_rate": 5.0}, {"cosmic_rays": "reject"}),
    ("cosmic rays", "100 /cm2/s", {"cosmic_rate": 100.0}, {"cosmic_rays": "reject"}),
    ("hot + cosmic", "1e-4, 5 /cm2/s", {"hot_pixels": 1e-4, "cosmic_rate": 5.0},
     {"dark": True, "cosmic_rays": "reject"}),
    ("DSNU", "20 e-/s", {"dsnu_e_s": 20.0}, {"dark": True}),
    ("DSNU", "100 e-/s", {"dsnu_e_s": 100.0}, {"dark": True}),
    ("PRNU", "2 %", {"prnu": 0.02}, {"flat": True}),
    ("PRNU", "5 %", {"prnu": 0.05}, {"flat": True}),
    ("vignetting", "30 %", {"vignetting": 0.3}, {"flat": True}),
    ("vignetting", "50 %", {"vignetting": 0.5}, {"flat": True}),
    ("PRNU + vignetting", "2 %, 30 %", {"prnu": 0.02, "vignetting": 0.3}, {"dark": True, "flat": True}),
    ("stray light", "300 e-", {"stray_light_e": 300.0}, {"background": "local"}),
    ("stray light", "3000 e-", {"stray_light_e": 3000.0}, {"background": "local"}),
]


def detector(background_e=SKY_E):
    return Detector(SHAPE, read_noise_e=READ_NOISE, background_e=background_e, offset_adu=100.0,
                    exposure_s=EXPOSURE_S)


def masters(sensor, want, seed):
    """The master dark and flat of `sensor` (STACK frames each) as far as `want` asks for them."""
    out = {}
    empty = Table({"x": np.zeros(0), "y": np.zeros(0), "flux_e": np.zeros(0)})
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([seed, 7]).spawn(2 * STACK)]
    psf = PixelGaussian(SIGMA)
    if want.get("dark") or want.get("flat"):
        darks = [render(empty, psf, detector(0.0), rng=rngs[i], sensor=sensor)[0] for i in range(STACK)]
        out["dark"] = master_dark(darks, gain_e_per_adu=1.0)
    if want.get("flat"):
        flats = [render(empty, psf, detector(FLAT_E), rng=rngs[STACK + i], sensor=sensor)[0] for i in range(STACK)]
        out["flat"] = master_flat(flats, dark=out["dark"])
    return out


def handling_kw(want, cal):
    kw = {k: v for k, v in want.items() if k not in ("dark", "flat")}
    for k in ("dark", "flat"):
        if want.get(k):
            kw[k] = cal[k]
    return kw


def collected_flux(sensor, truth):
    """Each star's collected electrons: its flux times the vignetting and the response at its pixel."""
    f = np.asarray(truth["flux_e"], float).copy()
    ix = np.clip(np.round(truth["x"]).astype(int), 0, SHAPE[1] - 1)
    iy = np.clip(np.round(truth["y"]).astype(int), 0, SHAPE[0] - 1)
    if sensor.vignetting:
        f *= sensor.vignetting_map(SHAPE)[iy, ix]
    if sensor.prnu:
        f *= sensor.maps(SHAPE).response[iy, ix]
    return f


def field_metrics(stars, bound):
    """completeness, false detections (all, not LOW_SNR), RMS per axis, CRLB RMS of the same stars, n."""
    tid = np.asarray(stars["truth_id"])
    flags = np.asarray(stars["flags"]).astype(np.int64)
    unmatched = tid < 0
    good = (tid >= 0) & ((flags & int(EXCLUDE_SCORING)) == 0)
    ex, ey = np.asarray(stars["err_x"])[good], np.asarray(stars["err_y"])[good]
    b = bound[tid[good]]
    fin = np.isfinite(ex) & np.isfinite(ey) & np.isfinite(b)
    rms = float(np.sqrt(np.mean(np.concatenate([ex[fin], ey[fin]]) ** 2)))
    return {"completeness": float(stars.meta["completeness"]), "false": int(unmatched.sum()),
            "false_not_low_snr": int((unmatched & ((flags & int(Flag.LOW_SNR)) == 0)).sum()),
            "rms_px": rms, "crlb_px": float(np.sqrt(np.mean(b[fin] ** 2))), "n": int(fin.sum()),
            "flagged_defect": int(np.count_nonzero(flags & int(Flag.DEFECT))),
            "flagged_cosmic": int(np.count_nonzero(flags & int(Flag.COSMIC_RAY)))}


def run_fields(sensor, kw_handled, n_frames, seed):
    psf = PixelGaussian(SIGMA)
    rows = {"plain": [], "handled": []}
    times = {"plain": [], "handled": []}
    pix_noise = np.sqrt(READ_NOISE**2 + SKY_E)
    for i in range(n_frames):
        srng, nrng = (np.random.default_rng(s) for s in np.random.SeedSequence([seed, i]).spawn(2))
        stars = random_stars(N_STARS, SHAPE, (1e3, 1e5), srng, margin=5.0, min_separation=8.0)
        frame, truth = render(stars, psf, detector(), rng=nrng, sensor=sensor)
        bound = np.asarray(crlb(collected_flux(sensor, truth), SIGMA, pix_noise), float)
        for mode, kw in (("plain", {}), ("handled", kw_handled)):
            kw = dict(kw)
            kw.setdefault("background", "global")
            t0 = time.perf_counter()
            st = process_frame(frame, estimator="cog_lut", roi=3, sigma_psf=SIGMA, truth=truth, **kw)
            times[mode].append(time.perf_counter() - t0)
            rows[mode].append(field_metrics(st, bound))
    out = {}
    for mode, rs in rows.items():
        n_truth = N_STARS * len(rs)
        agg = {"completeness": float(np.mean([r["completeness"] for r in rs])),
               "false_per_frame": float(np.mean([r["false"] for r in rs])),
               "false_not_low_snr_per_frame": float(np.mean([r["false_not_low_snr"] for r in rs])),
               "rms_px": float(np.sqrt(np.sum([r["rms_px"] ** 2 * r["n"] for r in rs]) / np.sum([r["n"] for r in rs]))),
               "crlb_px": float(np.sqrt(np.sum([r["crlb_px"] ** 2 * r["n"] for r in rs]) /
                                        np.sum([r["n"] for r in rs]))),
               "flagged_defect_per_frame": float(np.mean([r["flagged_defect"] for r in rs])),
               "flagged_cosmic_per_frame": float(np.mean([r["flagged_cosmic"] for r in rs])),
               "n_truth": n_truth, "median_ms": float(np.median(times[mode]) * 1e3)}
        agg["rms_over_crlb"] = agg["rms_px"] / agg["crlb_px"]
        out[mode] = agg
    return out


def run_sky(sensor, kw_handled, n_sky, seed, catalog):
    psf = PixelGaussian(SIGMA)
    cam = Camera.from_fov(FOV_DEG, SHAPE)
    ok = {"plain": 0, "handled": 0}
    for i in range(n_sky):
        rng = np.random.default_rng([seed, 1000 + i])
        z = rng.uniform(-1, 1)
        ra, dec, roll = rng.uniform(0, 360), np.degrees(np.arcsin(z)), rng.uniform(0, 360)
        R = attitude_matrix(ra, dec, roll)
        frame, _ = render_sky(catalog, cam, R, psf, detector(), aperture_mm=25.0, mag_limit=6.5, rng=rng,
                              sensor=sensor)
        axis = R.T @ np.array([0.0, 0.0, 1.0])
        for mode, kw in (("plain", {}), ("handled", kw_handled)):
            kw = dict(kw)
            bg = kw.pop("background", "local")
            res, _ = solve_frame(frame, FOV_DEG, sigma_psf=SIGMA, background=bg, process_kw=kw)
            if res.solved:
                r, d = np.radians(res.ra_deg), np.radians(res.dec_deg)
                v = np.array([np.cos(d) * np.cos(r), np.cos(d) * np.sin(r), np.sin(d)])
                if np.degrees(np.arccos(np.clip(v @ axis, -1, 1))) * 3600 < 60:
                    ok[mode] += 1
    return {mode: ok[mode] / n_sky for mode in ok}


def cosmic_methods(n_frames, seed):
    """Sharpness test against L.A.Cosmic on severe cosmic-ray frames: hit pixels found, star pixels lost, time."""
    psf = PixelGaussian(SIGMA)
    sensor = Sensor(cosmic_rate=100.0, seed=seed)
    noise = np.sqrt(READ_NOISE**2 + SKY_E)
    res = {"sharpness": [], "lacosmic": []}
    for i in range(n_frames):
        srng, nrng = (np.random.default_rng(s) for s in np.random.SeedSequence([seed, 50 + i]).spawn(2))
        stars = random_stars(N_STARS, SHAPE, (1e3, 1e5), srng, margin=5.0, min_separation=8.0)
        det = detector()
        mean, _ = render(stars, psf, det, noise=False)
        hit_e = sensor.cosmic_hits(SHAPE, EXPOSURE_S, nrng).image(SHAPE)
        frame = det.record(mean + hit_e, nrng)
        star_e = mean - SKY_E
        shown = hit_e > np.maximum(5 * noise, 2 * star_e)  # hits not buried in a star's own light
        star_px = (star_e > 5 * noise) & ~cv2.dilate((hit_e > 0).astype(np.uint8), np.ones((3, 3))).astype(bool)
        bg = global_background(frame)
        for name in res:
            if not isinstance(res[name], list):
                continue
            t0 = time.perf_counter()
            try:
                m = (sharpness_map(frame, bg.level, bg.noise, sigma_psf=SIGMA).mask if name == "sharpness"
                     else lacosmic_map(frame, bg.noise, sigma_psf=SIGMA).mask)
            except Exception as exc:  # astroscrappy missing: report why
                res[name] = {"error": str(exc)}
                continue
            dt = time.perf_counter() - t0
            res[name].append({"ms": dt * 1e3, "hit_px_found": float(m[shown].mean()) if shown.any() else np.nan,
                              "star_px_masked": int((m & star_px).sum()), "pixels": int(m.sum())})
    out = {}
    for name, rs in res.items():
        if isinstance(rs, dict):
            out[name] = rs
            continue
        out[name] = {"median_ms": float(np.median([r["ms"] for r in rs])),
                     "hit_pixels_found": float(np.nanmean([r["hit_px_found"] for r in rs])),
                     "star_pixels_masked_per_frame": float(np.mean([r["star_px_masked"] for r in rs])),
                     "pixels_per_frame": float(np.mean([r["pixels"] for r in rs]))}
    return out


def table(results):
    lines = ["| effect | level | handling | completeness | false / frame | RMS px | RMS / CRLB | solve rate |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        for mode in ("plain", "handled"):
            f = r["fields"][mode]
            h = "none" if mode == "plain" else r["handling"]
            lines.append(f"| {r['effect']} | {r['level']} | {h} | {f['completeness']:.4f} | "
                         f"{f['false_per_frame']:.2f} ({f['false_not_low_snr_per_frame']:.2f}) | {f['rms_px']:.4f} | "
                         f"{f['rms_over_crlb']:.2f} | {r['sky'][mode]:.2f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=8, help="random fields per condition (default 8)")
    ap.add_argument("--sky", type=int, default=8, help="catalogue fields per condition for the solve rate (default 8)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--only", nargs="*", default=None, help="effect names to run (default all)")
    ap.add_argument("--cosmic-methods", type=int, default=0, metavar="N",
                    help="also compare the cosmic-ray methods on N severe frames")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    catalog = read_bsc5()
    results = []
    t_start = time.perf_counter()
    for k, (effect, level, sensor_kw, want) in enumerate(CONDITIONS):
        if args.only and effect not in args.only:
            continue
        sensor = Sensor(seed=args.seed + k, **sensor_kw)
        cal = masters(sensor, want, args.seed + k)
        kw = handling_kw(want, cal)
        # the same star fields, attitudes and photon noise in every condition: only the sensor differs
        fields = run_fields(sensor, kw, args.frames, args.seed * 1000)
        sky = run_sky(sensor, kw, args.sky, args.seed * 1000, catalog) if args.sky else {"plain": np.nan,
                                                                                              "handled": np.nan}
        handling = ", ".join(k2 if v is True else f"{k2}={v}" for k2, v in want.items())
        results.append({"effect": effect, "level": level, "sensor": sensor_kw, "handling": handling,
                        "fields": fields, "sky": sky})
        print(f"[{time.perf_counter() - t_start:.0f} s] {effect} {level}: plain {fields['plain']} | handled "
              f"{fields['handled']} | solve {sky}", flush=True)
    out = {"settings": {"shape": SHAPE, "sigma_psf": SIGMA, "read_noise_e": READ_NOISE, "sky_e": SKY_E,
                        "exposure_s": EXPOSURE_S, "pixel_pitch_um": 5.5, "n_stars": N_STARS, "flux_range_e": [1e3, 1e5],
                        "fov_deg": FOV_DEG, "frames": args.frames, "sky": args.sky, "seed": args.seed,
                        "stack": STACK, "flat_e": FLAT_E},
           "results": results}
    if args.cosmic_methods:
        out["cosmic_methods"] = cosmic_methods(args.cosmic_methods, args.seed)
        print(json.dumps(out["cosmic_methods"], indent=1))
    print(table(results))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(to_jsonable(out, nonfinite="null"), fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
