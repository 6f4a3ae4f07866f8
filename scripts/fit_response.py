"""Fit the pixel response (optical Gaussian + nearest-neighbour crosstalk) to the real tetra3 frames, no catalogue.

For the four tetra3 frames in ../shared/data/real (as scripts/real_residuals.py):
the bright isolated stars' fitted widths (:func:`startrack.pipeline.sigma.estimate_sigma`)
and the sub-pixel phase statistics <cos 2 pi phase> of the clean SNR >= 10
detections of cog 3x3, cog 5x5 and mle 5x5 (sx, sy) go into
:func:`startrack.lut.response.fit_response`; it prints the fitted optical
widths and crosstalk per axis with their uncertainties (Jacobian, scaled by
chi^2/dof when above 1), the observables against the model, the four
leave-one-frame-out fits, and (``--simulate``) the pixel-phase bias
a sin(2 pi phase) that frames rendered with the fitted (round) response show
for mle 5x5, against truth.

Run::

    OPENBLAS_NUM_THREADS=1 python scripts/fit_response.py [--simulate] [--intrapixel 0.1 0.2 0.3] [--out fit.json]

Takes about 30 s on this machine (a minute with --simulate).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FRAMES = [
    "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff",
    "tetra3_2019-07-29T204726_Alt60_Azi-45_Try1.tiff",
    "tetra3_2019-07-29T204726_Alt60_Azi45_Try1.tiff",
    "tetra3_2019-07-29T204726_Alt60_Azi135_Try1.tiff",
]
#: the detections whose phase statistics are fitted: label -> (estimator, roi)
LABELS = {"cog 3x3": ("cog", 3), "cog 5x5": ("cog", 5), "mle 5x5 (sx, sy)": ("mle", 5)}


def _real_dir():
    env = os.environ.get("STARTRACK_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data" / "real"


def frame_statistics(real_dir, *, snr_min: float = 10.0):
    """Per frame: the fitted widths (m, 2), (sigma_x, sigma_y), and label -> raw offsets (n, 2) of clean detections."""
    import cv2

    from startrack.flags import BAD, Flag
    from startrack.io.real import read_real_frame
    from startrack.pipeline import process_frame
    from startrack.pipeline.sigma import estimate_sigma
    from startrack.theory import crlb

    cv2.setNumThreads(1)
    exclude = int(BAD | Flag.SATURATED | Flag.EDGE | Flag.BLENDED | Flag.HOT_PIXEL)
    out = []
    for name in FRAMES:
        rf = read_real_frame(Path(real_dir) / name)
        sx, sy, info = estimate_sigma(rf.data, saturation=rf.saturation)
        st = process_frame(rf.data, estimator="cog", roi=5, sigma_psf=float(np.sqrt(sx * sy)), background="local",
                           saturation=rf.saturation)
        gain = float(st.meta["background_adu"]) / float(st.meta["noise_adu"]) ** 2
        noise_e = float(st.meta["noise_adu"]) * gain
        offsets, detections = {}, {}
        for lab, (est, roi) in LABELS.items():
            t = process_frame(rf.data, estimator=est, roi=roi, sigma_psf=(float(sx), float(sy)) if est == "mle"
                              else float(np.sqrt(sx * sy)), background="local", saturation=rf.saturation,
                              gain_e_per_adu=gain)
            off = np.column_stack([np.asarray(t["x"]) - t["roi_x"], np.asarray(t["y"]) - t["roi_y"]])
            ok = ((np.asarray(t["flags"]) & exclude) == 0) & (np.asarray(t["snr"]) >= snr_min)
            ok &= np.isfinite(off).all(axis=1) & (np.abs(off) < 1.0).all(axis=1)
            offsets[lab] = off[ok]
            flux = np.maximum(np.nan_to_num(np.asarray(t["flux_e"], dtype=float)[ok], nan=1.0), 1.0)
            detections[lab] = {"flux_e": flux, "read_noise_e": np.full(len(flux), noise_e),
                               "noise_px": np.asarray(crlb(flux, float(np.sqrt(sx * sy)), noise_e), dtype=float)}
        out.append({"name": name, "sigma": (float(sx), float(sy)), "offsets": offsets, "detections": detections,
                    "widths": np.column_stack([info["sigma_x_each"], info["sigma_y_each"]])})
    return out


def fit_frames(frames, *, star_noise=True, widths=True, **kw):
    """:func:`startrack.lut.response.fit_response` on the pooled statistics of `frames` (with each detection's
    noise and flux in the model when `star_noise`, the bright stars' widths as observables when `widths`)."""
    from startrack.lut.response import fit_response

    sx = float(np.median([f["sigma"][0] for f in frames]))
    sy = float(np.median([f["sigma"][1] for f in frames]))
    est = {lab: (e, k, {"sigma_psf": (sx, sy)} if e == "mle" else {}) for lab, (e, k) in LABELS.items()}
    off = {lab: np.concatenate([f["offsets"][lab] for f in frames]) for lab in LABELS}
    det = None
    if star_noise:
        det = {lab: {k: np.concatenate([f["detections"][lab][k] for f in frames]) for k in frames[0]["detections"][lab]}
               for lab in LABELS}
    return fit_response(np.concatenate([f["widths"] for f in frames]) if widths else None, off, est, detections=det,
                        **kw)


def simulate_bias(sigma_px, alpha, *, n_frames=4, seed=0, log=print):
    """The sin(2 pi phase) amplitude of mle 5x5 (sx, sy) errors on frames rendered through crosstalk `alpha`.

    Random fields (1024 x 768, 400 stars, 2e3 to 2e5 e-, background 300 e-, read noise 5 e-) with a
    PixelGaussian(`sigma_px`) seen through Sensor(crosstalk=alpha); the width is estimated on each frame
    as on the real ones, the estimator given it, and the amplitude a of err_x = a sin(2 pi x_true) + b
    cos(...) fitted over the matched clean stars (SNR >= 10). Returns (a_x, a_y, n).
    """
    from startrack.detector import Detector
    from startrack.flags import BAD, Flag
    from startrack.pipeline import process_frame
    from startrack.pipeline.sigma import estimate_sigma
    from startrack.psf import PixelGaussian
    from startrack.rendering import render_field
    from startrack.sensor import Sensor

    exclude = int(BAD | Flag.SATURATED | Flag.EDGE | Flag.BLENDED)
    det = Detector((768, 1024), read_noise_e=5.0, background_e=300.0)
    sensor = Sensor(crosstalk=alpha)
    rows = []
    for k in range(n_frames):
        frame, truth, _ = render_field((768, 1024), 400, PixelGaussian(sigma_px), det, seed + k,
                                       flux_range_e=(2e3, 2e5), min_separation=12.0, sensor=sensor)
        sx, sy, _ = estimate_sigma(frame)
        st = process_frame(frame, estimator="mle", roi=5, sigma_psf=(sx, sy), background="local", truth=truth,
                           gain_e_per_adu=1.0)
        ok = ((np.asarray(st["flags"]) & exclude) == 0) & (np.asarray(st["snr"]) >= 10) & np.isfinite(st["truth_x"])
        rows.append(np.column_stack([st["x"][ok], st["y"][ok], st["truth_x"][ok], st["truth_y"][ok]]))
    r = np.concatenate(rows)
    c_true = np.mean(np.cos(2 * np.pi * r[:, 2:4]), axis=0)
    log(f"selection check: <cos 2 pi phase> of the TRUE positions of the selected stars {np.round(c_true, 3).tolist()} "
        f"(uniform: 0 +- {np.sqrt(0.5 / len(r)):.3f})")
    amps = []
    for ax in (0, 1):
        ph = 2 * np.pi * (r[:, 2 + ax] - np.round(r[:, 2 + ax]))
        X = np.column_stack([np.sin(ph), np.cos(ph), np.ones_like(ph)])
        amps.append(float(np.linalg.lstsq(X, r[:, ax] - r[:, 2 + ax], rcond=None)[0][0]))
    log(f"rendered with sigma {sigma_px:.3f} px, crosstalk {alpha:.4f}: mle 5x5 (sx, sy) error = a sin(2 pi phase), "
        f"a_x {amps[0]:.4f}, a_y {amps[1]:.4f} px over {len(r)} stars")
    return amps[0], amps[1], int(len(r))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real-dir", default=None, help="folder of the frames (default ../shared/data/real)")
    ap.add_argument("--out", default=None, help="also write the fits as JSON here")
    ap.add_argument("--intrapixel", type=float, nargs="*", default=[],
                    help="also fit with these fixed intra-pixel sensitivity depths")
    ap.add_argument("--simulate", action="store_true",
                    help="also render frames with the fitted response and measure their pixel-phase bias")
    args = ap.parse_args(argv)
    real_dir = Path(args.real_dir) if args.real_dir else _real_dir()
    if not (real_dir / FRAMES[0]).exists():
        print(f"frames not found in {real_dir}", file=sys.stderr)
        return 2
    frames = frame_statistics(real_dir)
    out = {}
    for tie in ("none", "round"):
        fit = fit_frames(frames, tie=tie)
        out[tie] = fit.as_dict()
        print(f"fit ({'per axis' if tie == 'none' else 'round: one sigma, one alpha'}), four frames: "
              + ", ".join(f"{k} {v:.4f} +- {e:.4f}" for k, v, e in zip(("sigma_x", "sigma_y", "alpha_x", "alpha_y"),
                                                                          fit.values, fit.errors))
              + f"; chi2 {fit.chi2:.2f} / {fit.dof}")
        for n, o, e, p in zip(fit.labels, fit.observed, fit.observed_se, fit.predicted):
            print(f"    {n:24s} observed {o:.4f} +- {e:.4f}   model {p:.4f}")
    out["star_noise_off"] = fit_frames(frames, star_noise=False).as_dict()
    out["no_widths"] = fit_frames(frames, widths=False).as_dict()
    for tag in ("star_noise_off", "no_widths"):
        d = out[tag]
        print(f"fit ({'noise-free model at 1e5 e-' if tag == 'star_noise_off' else 'phase statistics only'}): "
              + ", ".join(f"{k} {v:.4f} +- {d['errors'][k]:.4f}" for k, v in d["params"].items())
              + f"; chi2 {d['chi2']:.2f} / {d['dof']}")
    for depth in args.intrapixel:
        d = fit_frames(frames, response={"intrapixel": depth}).as_dict()
        out[f"intrapixel_{depth}"] = d
        print(f"fit with intra-pixel depth {depth}: " + ", ".join(f"{k} {v:.4f}" for k, v in d["params"].items())
              + f"; chi2 {d['chi2']:.2f} / {d['dof']}")
    loo = []
    for i in range(len(frames)):
        fit = fit_frames([f for j, f in enumerate(frames) if j != i])
        loo.append(fit.values.tolist())
        print(f"without {frames[i]['name']}: " + ", ".join(f"{v:.4f}" for v in fit.values))
    out["leave_one_out"] = loo
    print(f"leave-one-out spread (sd): {np.round(np.std(loo, axis=0, ddof=1), 4).tolist()}")
    if args.simulate:
        v = out["round"]["params"]
        a = simulate_bias(v["sigma_x"], v["alpha_x"])
        out["simulated_bias"] = {"sigma_px": v["sigma_x"], "alpha": v["alpha_x"], "a_x": a[0], "a_y": a[1],
                                 "n_stars": a[2]}
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
