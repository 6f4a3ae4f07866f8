"""Per-axis residuals of each centroid estimator on the real tetra3 frames, after an attitude fit.

For the four tetra3 frames in ../shared/data/real ("ESA/Gustav Pettersson CC
BY-SA 3.0 IGO"):

1. read the frame (12-bit data shifted by 4, saturation 65520), estimate the
   PSF width on it (:func:`startrack.psf_fit.estimate_sigma`; sigma =
   sqrt(sigma_x sigma_y) for the estimators that need one);
2. solve it lost in space from the nominal 11.4 deg with CoG 5x5: the
   reference attitude, focal length and k1;
3. for every estimator, detect and centroid (local background; electrons
   through the gain estimated from the background as level / noise^2, about
   0.16 e- per stored unit, which matters for the noise model of ``mle``
   only), match to the
   BSC (V <= 6.5, proper motion to 2019.57) by tracking from the reference
   solution, and keep the stars that are clean (not saturated, edge, blended,
   hot) and fit inliers;
4. take the stars kept by EVERY estimator (the intersection, per frame), and
   for each estimator refit attitude + focal length + k1 on exactly that set
   with no further rejection;
5. pool the residuals of the four frames: per-axis RMS in px (raw, and
   corrected for the 5 fitted parameters per frame), and in arcsec;
6. for scale, the Cramer-Rao bound of the same stars (:func:`startrack.theory.crlb`
   with the CoG 5x5 flux, the fitted sigma and the frame's background noise,
   in electrons through a gain estimated from the background as level /
   noise^2, i.e. assuming a shot-noise-limited sky), RMS over the stars.

Run::

    OPENBLAS_NUM_THREADS=1 python scripts/real_residuals.py [--out notes/real_residuals.json]

It prints a Markdown table. Takes about half a minute on this machine.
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

#: (label, estimator, roi)
ESTIMATORS = [
    ("cog 3x3", "cog", 3),
    ("cog 5x5", "cog", 5),
    ("cog 7x7", "cog", 7),
    ("cog_lut 3x3", "cog_lut", 3),
    ("cog_lut 5x5", "cog_lut", 5),
    ("iwcog 7x7", "iwcog", 7),
    ("gauss_regression 5x5", "gauss_regression", 5),
    ("mle 5x5", "mle", 5),
    ("mle 7x7", "mle", 7),
    ("cog_threshold 5x5", "cog_threshold", 5),
]


def _real_dir():
    env = os.environ.get("STARTRACK_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data" / "real"


def run(real_dir, estimators=ESTIMATORS, *, log=print):
    import cv2

    from startrack import attitude as A
    from startrack.flags import BAD, Flag
    from startrack.pipeline import process_frame
    from startrack.psf_fit import estimate_sigma
    from startrack.realframe import read_real_frame

    cv2.setNumThreads(1)
    exclude = int(BAD | Flag.SATURATED | Flag.EDGE | Flag.BLENDED | Flag.HOT_PIXEL)
    per_frame = []
    for name in FRAMES:
        rf = read_real_frame(Path(real_dir) / name)
        sx, sy, _ = estimate_sigma(rf.data, saturation=rf.saturation)
        sigma = float(np.sqrt(sx * sy))
        ref, _ = A.solve_frame(rf.data, 11.4, epoch=rf.epoch, saturation=rf.saturation)
        if not ref.solved:
            raise SystemExit(f"{name}: reference solve failed: {ref.reason}")
        stars_ref = A.reference_stars(epoch=rf.epoch)
        idrow = {int(h): i for i, h in enumerate(stars_ref.ids)}
        # fluxes (CoG 5x5) and noise for the Cramer-Rao floor
        st = process_frame(rf.data, estimator="cog", roi=5, sigma_psf=sigma, background="local",
                           saturation=rf.saturation)
        res = A.track(np.column_stack([st["x"], st["y"]]), rf.data.shape, ref.rotation,
                      focal_length_px=ref.focal_length_px, k1=ref.k1, stars=stars_ref, match_radius_px=2.0)
        flux = {int(c): float(st["flux_e"][d]) for c, d in zip(res.matches["cat_id"], res.matches["det_index"])}
        noise = float(st.meta["noise_adu"])
        # gain from the background, assumed shot-noise limited: g = level / noise^2 (e- per stored unit);
        # a black-level offset in `level` makes g too large and the bound below optimistic
        gain = float(st.meta["background_adu"]) / noise**2
        kept = {}
        for label, est, roi in estimators:
            st = process_frame(rf.data, estimator=est, roi=roi, sigma_psf=sigma, background="local",
                               saturation=rf.saturation, gain_e_per_adu=gain)
            xy = np.column_stack([st["x"], st["y"]])
            mask = (np.asarray(st["flags"]) & exclude) == 0
            res = A.track(xy, rf.data.shape, ref.rotation, focal_length_px=ref.focal_length_px, k1=ref.k1,
                          stars=stars_ref, fit_mask=mask, match_radius_px=2.0)
            m = res.matches
            ok = m["inlier"] & mask[m["det_index"]]
            kept[label] = {int(c): (float(x), float(y)) for c, x, y in zip(m["cat_id"][ok], m["x"][ok], m["y"][ok])}
        common = sorted(set.intersection(*(set(v) for v in kept.values())))
        log(f"{name}: sigma_psf {sx:.3f} x {sy:.3f} (used {sigma:.3f}), reference {ref.n_matches} matches, "
            f"{len(common)} stars common to all estimators, gain ~{gain:.3f} e-/unit")
        per_frame.append({"name": name, "sigma_x": sx, "sigma_y": sy, "common": common, "kept": kept, "ref": ref,
                          "stars": stars_ref, "idrow": idrow, "sigma": sigma, "noise_adu": noise, "gain": gain,
                          "flux": np.array([flux.get(c, np.nan) for c in common])})
    rows = []
    for label, _, _ in estimators:
        res_all, ang_all, n_par = [], [], 0
        for fr in per_frame:
            ids = fr["common"]
            xy = np.array([fr["kept"][label][c] for c in ids])
            vec = fr["stars"].vectors[[fr["idrow"][c] for c in ids]]
            ref = fr["ref"]
            R, lens, _, res = A.fit_camera(xy, vec, ref.rotation, ref.lens, fit_focal=True, fit_distortion=True,
                                           clip=np.inf)
            res_all.append(res)
            v_det = lens.unproject(xy)
            ang_all.append(A._starid.separation(v_det, vec @ R.T) / A.ARCSEC)
            n_par += 5
        res = np.concatenate(res_all)
        ang = np.concatenate(ang_all)
        n = len(res)
        rms = np.sqrt(np.mean(res**2, axis=0))
        dof = np.sqrt(2 * n / (2 * n - n_par))
        rows.append({"estimator": label, "n_stars": n, "rms_x_px": float(rms[0]), "rms_y_px": float(rms[1]),
                     "rms_x_px_dof": float(rms[0] * dof), "rms_y_px_dof": float(rms[1] * dof),
                     "rms_arcsec": float(np.sqrt(np.mean(ang**2)))})
    # noise floor: the Cramer-Rao bound of each common star, in electrons with the gain estimated from the
    # background (flux from CoG 5x5; the background noise, shot noise of the sky, as pixel noise)
    from startrack.theory import crlb

    cr = np.concatenate([crlb(np.maximum(f["flux"], 1.0) * f["gain"], f["sigma"], f["noise_adu"] * f["gain"])
                         for f in per_frame])
    rows.append({"estimator": "CRLB (noise floor)", "n_stars": int(len(cr)), "rms_x_px": float(np.sqrt(np.mean(cr**2))),
                 "rms_y_px": float(np.sqrt(np.mean(cr**2))), "rms_x_px_dof": float("nan"),
                 "rms_y_px_dof": float("nan"), "rms_arcsec": float("nan")})
    info = {"frames": [{"name": f["name"], "sigma_x": f["sigma_x"], "sigma_y": f["sigma_y"], "gain": f["gain"],
                        "n_common": len(f["common"]), "common_hr": f["common"]} for f in per_frame]}
    return rows, info


def table_markdown(rows) -> str:
    out = ["| estimator | stars | RMS x px | RMS y px | RMS x, y px (dof-corrected) | RMS arcsec |",
           "|---|---|---|---|---|---|"]
    for r in rows:
        if not np.isfinite(r["rms_x_px_dof"]):
            out.append(f"| {r['estimator']} | {r['n_stars']} | {r['rms_x_px']:.3f} | {r['rms_y_px']:.3f} | | |")
            continue
        out.append(f"| {r['estimator']} | {r['n_stars']} | {r['rms_x_px']:.3f} | {r['rms_y_px']:.3f} | "
                   f"{r['rms_x_px_dof']:.3f}, {r['rms_y_px_dof']:.3f} | {r['rms_arcsec']:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real-dir", default=None, help="folder of the frames (default ../shared/data/real)")
    ap.add_argument("--out", default=None, help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    real_dir = Path(args.real_dir) if args.real_dir else _real_dir()
    if not (real_dir / FRAMES[0]).exists():
        print(f"frames not found in {real_dir}", file=sys.stderr)
        return 2
    rows, info = run(real_dir)
    print()
    print(table_markdown(rows))
    if args.out:
        Path(args.out).write_text(json.dumps({"rows": rows, **info}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
