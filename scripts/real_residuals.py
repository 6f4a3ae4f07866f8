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

Rows ", joint camera" refit the same stars with ONE camera for the four frames
(:func:`startrack.attitude.calibrate_camera`: shared focal length, k1 and
principal point, an attitude per frame; 16 instead of 20 parameters).

Variants: "(sx, sy)" gives the estimator the fitted pair (sigma_x, sigma_y)
(elliptical, axis-aligned pixel-integrated Gaussian: mle, lsq, cog_lut with one
table per axis); "+ blind LUT" corrects the estimator's raw offsets with
:func:`startrack.calibration.blind_lut` made from the clean SNR >= 10
detections of the OTHER three frames (no truth, no catalogue: it assumes only
uniform sub-pixel phases), so no frame is corrected with its own stars.
"+ model LUT with fitted response" corrects them star by star
(:func:`startrack.lut.response.response_correct`) with the pixel response -- an optical
Gaussian (sigma_x, sigma_y) collected through nearest-neighbour crosstalk
(alpha_x, alpha_y) -- fitted to the other three frames' catalogue-free
statistics (:func:`startrack.lut.response.fit_response`: the bright stars'
fitted widths and <cos 2 pi phase> of the cog 3x3, cog 5x5 and mle 5x5
detections, modelled with each detection's own noise and flux); each star's
correction is E[true | measured] over uniform phases with its own noise (its
Cramer-Rao bound) and, for the mle, at its own flux against the frame's pixel noise.
``--analyse`` also fits the pixel-phase amplitude jointly with each frame's camera
(:func:`joint_phase_amplitude`).

``--analyse`` adds the residual-floor analysis (docs/validation.md, section
"What limits the residuals on the real frames"): the zenith from the nominal
altitudes and the differential refraction R = r0 tan z; the correlation of
neighbouring stars' residuals against a white-noise null passed through the
same fit; the pixel-phase term a sin(2 pi phase) fitted on three frames and
tested on the fourth; the uniformity of measured sub-pixel phases; lens models
with one lens for the four frames and a free principal point; BSC5 rounding.

Run::

    OPENBLAS_NUM_THREADS=1 python scripts/real_residuals.py [--analyse] [--out real_residuals.json]

It prints a Markdown table (and the analysis). Takes about 40 s on this machine (the response fits).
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

#: (label, estimator, roi[, "pair"]): "pair" gives the estimator the fitted (sigma_x, sigma_y) (elliptical PSF)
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
    ("cog_lut 3x3 (sx, sy)", "cog_lut", 3, "pair"),
    ("lsq 5x5 (sx, sy)", "lsq", 5, "pair"),
    ("lsq 5x5", "lsq", 5),
    ("mle 5x5 (sx, sy)", "mle", 5, "pair"),
    ("mle 7x7 (sx, sy)", "mle", 7, "pair"),
    ("cog 3x3 + blind LUT", "cog", 3, "blind"),
    ("mle 5x5 (sx, sy) + blind LUT", "mle", 5, "pair", "blind"),
    ("cog 3x3 + model LUT with fitted response", "cog", 3, "model"),
    ("mle 5x5 (sx, sy) + model LUT with fitted response", "mle", 5, "pair", "model"),
]

#: the detections whose phase statistics fit the pixel response ("model" rows): label -> (estimator, roi)
RESPONSE_FIT_LABELS = {"cog 3x3": ("cog", 3), "cog 5x5": ("cog", 5), "mle 5x5 (sx, sy)": ("mle", 5)}
#: how the response is fitted: with the bright stars' fitted widths as observables, and which parameters are tied
#: and whether the model observables carry each detection's own noise and flux (fit_response's `detections`)
RESPONSE_FIT = {"widths": True, "tie": "none", "star_noise": True}

#: rows refitted with one camera for the four frames (attitude.calibrate_camera: shared f, k1, principal point)
JOINT = ["cog 5x5", "mle 5x5 (sx, sy)", "cog 3x3 + blind LUT", "mle 5x5 (sx, sy) + blind LUT",
         "cog 3x3 + model LUT with fitted response", "mle 5x5 (sx, sy) + model LUT with fitted response"]


def _real_dir():
    env = os.environ.get("STARTRACK_SHARED_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data" / "real"


def _raw_offsets(table, exclude, snr_min=10.0, *, with_flux=False):
    """Raw estimator offsets (x - roi_x, y - roi_y) of the clean detections with SNR >= `snr_min`, (n, 2)
    (and, `with_flux`, their flux_e (n,))."""
    off = np.column_stack([np.asarray(table["x"]) - table["roi_x"], np.asarray(table["y"]) - table["roi_y"]])
    ok = ((np.asarray(table["flags"]) & exclude) == 0) & (np.asarray(table["snr"]) >= snr_min)
    ok &= np.isfinite(off).all(axis=1) & (np.abs(off) < 1.0).all(axis=1)
    if with_flux:
        return off[ok], np.maximum(np.nan_to_num(np.asarray(table["flux_e"], dtype=float)[ok], nan=1.0), 1.0)
    return off[ok]


def _star_noise(flux_e, sigma, noise_e):
    """Per-star centroid noise, px: the Cramer-Rao bound of each star's flux (e-) in pixel noise `noise_e`."""
    from startrack.theory import crlb

    return np.asarray(crlb(np.maximum(np.asarray(flux_e, dtype=float), 1.0), sigma, noise_e), dtype=float)


def _apply_lut(table, lut, lut_y=None):
    """A copy of a star table with (x, y) corrected by `lut` (applied to the offsets from the ROI centre pixel).

    With `lut_y`, `lut` corrects x and `lut_y` corrects y (a response that differs between the axes).
    """
    off = np.column_stack([np.asarray(table["x"]) - table["roi_x"], np.asarray(table["y"]) - table["roi_y"]])
    cor = lut.apply(off)
    if lut_y is not None:
        cor[:, 1] = lut_y.apply(off)[:, 1]
    out = table.copy()
    out["x"] = table["roi_x"] + cor[:, 0]
    out["y"] = table["roi_y"] + cor[:, 1]
    return out


def fit_frames_response(frames, exclude, *, snr_min=10.0):
    """The pixel response fitted to the phase statistics of `frames` (RESPONSE_FIT_LABELS' clean detections with
    SNR >= `snr_min`, and the bright stars' fitted widths); :func:`startrack.lut.response.fit_response`."""
    from startrack.lut.response import fit_response

    sx = float(np.median([f["sigma_x"] for f in frames]))
    sy = float(np.median([f["sigma_y"] for f in frames]))
    est = {lab: (e, k, {"sigma_psf": (sx, sy)} if e == "mle" else {}) for lab, (e, k) in RESPONSE_FIT_LABELS.items()}
    off, det = {}, {}
    for lab in est:
        rows = [(f, *_raw_offsets(f["raw"][lab], exclude, snr_min, with_flux=True)) for f in frames]
        off[lab] = np.concatenate([o for _, o, _ in rows])
        noise_e = [np.full(len(o), f["noise_adu"] * f["gain"]) for f, o, _ in rows]
        det[lab] = {"flux_e": np.concatenate([fl for _, _, fl in rows]), "read_noise_e": np.concatenate(noise_e),
                    "noise_px": np.concatenate([_star_noise(fl, f["sigma"], n[0] if len(n) else 1.0)
                                                for (f, _, fl), n in zip(rows, noise_e)])}
    return fit_response(np.concatenate([f["widths"] for f in frames]) if RESPONSE_FIT["widths"] else None, off, est,
                        tie=RESPONSE_FIT["tie"], detections=det if RESPONSE_FIT["star_noise"] else None)


def run(real_dir, estimators=ESTIMATORS, *, log=print):
    import cv2

    import startrack.attitude as A
    from startrack.camera import Camera
    from startrack.flags import BAD, Flag
    from startrack.io.real import read_real_frame
    from startrack.lut import blind_lut
    from startrack.lut.response import response_correct
    from startrack.pipeline import process_frame, solve_frame
    from startrack.pipeline.sigma import estimate_sigma
    from startrack.sky.catalog import angular_separation
    from startrack.units import RAD_PER_ARCSEC

    cv2.setNumThreads(1)
    exclude = int(BAD | Flag.SATURATED | Flag.EDGE | Flag.BLENDED | Flag.HOT_PIXEL)
    per_frame = []
    for name in FRAMES:
        rf = read_real_frame(Path(real_dir) / name)
        sx, sy, sig_info = estimate_sigma(rf.data, saturation=rf.saturation)
        sigma = float(np.sqrt(sx * sy))
        ref, _ = solve_frame(rf.data, 11.4, epoch=rf.epoch, saturation=rf.saturation)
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
        tables = {}
        for label, est, roi, *mode in estimators:
            sig = (float(sx), float(sy)) if "pair" in mode else sigma
            tables[label] = process_frame(rf.data, estimator=est, roi=roi, sigma_psf=sig, background="local",
                                          saturation=rf.saturation, gain_e_per_adu=gain)
        per_frame.append({"name": name, "sigma_x": sx, "sigma_y": sy, "ref": ref, "tables": tables,
                          "widths": np.column_stack([sig_info["sigma_x_each"], sig_info["sigma_y_each"]]),
                          "shape": rf.data.shape, "stars": stars_ref, "idrow": idrow, "sigma": sigma,
                          "noise_adu": noise, "gain": gain, "flux_by_id": flux})
        if any("model" in mode for _, _, _, *mode in estimators):
            per_frame[-1]["raw"] = {lab: tables[lab] if lab in tables else process_frame(
                rf.data, estimator=e, roi=k, sigma_psf=(float(sx), float(sy)) if e == "mle" else sigma,
                background="local", saturation=rf.saturation, gain_e_per_adu=gain)
                for lab, (e, k) in RESPONSE_FIT_LABELS.items()}
    # "blind" variants: the estimator's raw offsets corrected by a blind LUT (calibration.blind_lut: no truth, no
    # catalogue, uniform sub-pixel phases assumed) made from the detections of the OTHER three frames
    blind_info = {}
    for label, est, roi, *mode in estimators:
        if "blind" not in mode:
            continue
        for i, fr in enumerate(per_frame):
            others = [_raw_offsets(f["tables"][label], exclude) for j, f in enumerate(per_frame) if j != i]
            lut = blind_lut(np.concatenate(others), estimator=est, roi=roi, min_samples=50, bootstrap=0)
            fr["tables"][label] = _apply_lut(fr["tables"][label], lut)
            blind_info.setdefault(label, []).append({"n_samples": int(2 * sum(len(o) for o in others)),
                                                     "n_nodes": int(len(lut.true))})
    # "model" variants: the raw offsets corrected by model LUTs (one per axis) of the pixel response fitted to the
    # phase statistics of the OTHER three frames' detections (lut.response.fit_response: no catalogue, no truth)
    model_info = {}
    for label, est, roi, *mode in estimators:
        if "model" not in mode:
            continue
        for i, fr in enumerate(per_frame):
            fit = fit_frames_response([f for j, f in enumerate(per_frame) if j != i], exclude)
            sig = (fr["sigma_x"], fr["sigma_y"]) if "pair" in mode else fr["sigma"]
            # each star is corrected with its own noise (its Cramer-Rao bound, in e- through the background gain)
            # and, for the mle, at its own flux against the frame's pixel noise (the noise model it was measured
            # with): lut.response.response_correct, E[true | measured, noise] under uniform true phases
            raw = fr["tables"][label]
            noise_e = float(fr["noise_adu"] * fr["gain"])
            flux = np.maximum(np.nan_to_num(np.asarray(raw["flux_e"], dtype=float), nan=1.0), 1.0)
            s_px = _star_noise(flux, fr["sigma"], noise_e)
            off = np.column_stack([np.asarray(raw["x"]) - raw["roi_x"], np.asarray(raw["y"]) - raw["roi_y"]])
            cor = response_correct(fit, est, roi, off, noise_px=s_px, flux_e=flux, read_noise_e=noise_e,
                                   sigma_psf=None if est == "cog" else sig)
            tab = raw.copy()
            tab["x"] = raw["roi_x"] + cor[:, 0]
            tab["y"] = raw["roi_y"] + cor[:, 1]
            fr["tables"][label] = tab
            kw = {"noise_px": float(np.median(s_px))}
            model_info.setdefault(label, []).append({"held_out": fr["name"], "noise_px": kw["noise_px"],
                                                     **fit.as_dict()})
            log(f"{label}, {fr['name']}: response fitted on the other frames: sigma "
                + ", ".join(f"{k} {v:.4f} +- {e:.4f}" for k, v, e in zip(("sx", "sy", "ax", "ay"), fit.values,
                                                                            fit.errors))
                + f", chi2 {fit.chi2:.1f} / {fit.dof}")
    for fr in per_frame:
        ref, stars_ref = fr["ref"], fr["stars"]
        kept = {}
        for label, *_ in estimators:
            st = fr["tables"][label]
            xy = np.column_stack([st["x"], st["y"]])
            mask = (np.asarray(st["flags"]) & exclude) == 0
            res = A.track(xy, fr["shape"], ref.rotation, focal_length_px=ref.focal_length_px, k1=ref.k1,
                          stars=stars_ref, fit_mask=mask, match_radius_px=2.0)
            m = res.matches
            ok = m["inlier"] & mask[m["det_index"]]
            kept[label] = {int(c): (float(x), float(y)) for c, x, y in zip(m["cat_id"][ok], m["x"][ok], m["y"][ok])}
        common = sorted(set.intersection(*(set(v) for v in kept.values())))
        log(f"{fr['name']}: sigma_psf {fr['sigma_x']:.3f} x {fr['sigma_y']:.3f} (used {fr['sigma']:.3f}), reference "
            f"{ref.n_matches} matches, {len(common)} stars common to all estimators, gain ~{fr['gain']:.3f} e-/unit")
        fr.update(common=common, kept=kept, flux=np.array([fr["flux_by_id"].get(c, np.nan) for c in common]))
        # catalogue-free check of a pixel-phase bias: the measured sub-pixel phases of bright clean detections
        # should be uniform, <cos 2 pi phi> = 0 +- 1/sqrt(2n); a pull towards pixel centres makes it positive
        fr["phases"] = {label: _raw_offsets(fr["tables"][label], exclude, snr_min=20.0) for label in fr["tables"]}
        del fr["tables"]
        fr.pop("raw", None)
    rows = []
    fits = {}
    for label, *_ in estimators:
        res_all, ang_all, n_par = [], [], 0
        fits[label] = []
        for fr in per_frame:
            ids = fr["common"]
            xy = np.array([fr["kept"][label][c] for c in ids])
            vec = fr["stars"].vectors[[fr["idrow"][c] for c in ids]]
            ref = fr["ref"]
            R, lens, _, res = A.fit_camera(xy, vec, ref.rotation, ref.lens, fit_focal=True, fit_distortion=True,
                                           clip=np.inf)
            res_all.append(res)
            fits[label].append({"xy": xy, "vec": vec, "R": R, "lens": lens, "res": res})
            v_det = lens.pixels_to_vectors(xy)
            ang_all.append(angular_separation(v_det, vec @ R.T) / RAD_PER_ARCSEC)
            n_par += 5
        res = np.concatenate(res_all)
        ang = np.concatenate(ang_all)
        n = len(res)
        rms = np.sqrt(np.mean(res**2, axis=0))
        dof = np.sqrt(2 * n / (2 * n - n_par))
        rows.append({"estimator": label, "n_stars": n, "rms_x_px": float(rms[0]), "rms_y_px": float(rms[1]),
                     "rms_x_px_dof": float(rms[0] * dof), "rms_y_px_dof": float(rms[1] * dof),
                     "rms_arcsec": float(np.sqrt(np.mean(ang**2)))})
    # one camera for the four frames: f, k1 and the principal point shared, an attitude per frame
    # (attitude.calibrate_camera on exactly the same stars, no rejection)
    joint = {}
    for label in JOINT:
        if label not in fits:
            continue
        F = fits[label]
        h, w = per_frame[0]["shape"]
        start = Camera(shape=(h, w), focal_length_px=float(np.median([ft["lens"].focal_length_px for ft in F])),
                       dist_coeffs=[float(np.median([ft["lens"].k1 for ft in F])), 0.0, 0.0, 0.0])
        cal = A.calibrate_camera([(ft["xy"], ft["vec"], ft["R"]) for ft in F], (h, w), lens=start, clip=np.inf)
        rows.append({"estimator": f"{label}, joint camera", "n_stars": int(cal.n_fit.sum()),
                     "rms_x_px": float(cal.pooled_rms_px[0]), "rms_y_px": float(cal.pooled_rms_px[1]),
                     "rms_x_px_dof": float(cal.pooled_rms_px_dof[0]), "rms_y_px_dof": float(cal.pooled_rms_px_dof[1]),
                     "rms_arcsec": float(cal.pooled_rms_arcsec)})
        joint[label] = {"focal_length_px": cal.lens.focal_length_px, "k1": cal.lens.k1,
                        "principal_point": [cal.lens.cx, cal.lens.cy], "fov_deg": cal.fov_deg, "sigma": cal.sigma,
                        "n_params": cal.n_params, "per_frame_k1": [float(ft["lens"].k1) for ft in F],
                        "per_frame_f": [float(ft["lens"].focal_length_px) for ft in F]}
        log(f"joint camera, {label}: f {cal.lens.focal_length_px:.2f} +- {cal.sigma['focal_length_px']:.2f} px, "
            f"k1 {cal.lens.k1:.4f} +- {cal.sigma['k1']:.4f} (per frame {np.round(joint[label]['per_frame_k1'], 3)}), "
            f"principal point ({cal.lens.cx:.1f} +- {cal.sigma['cx']:.1f}, "
            f"{cal.lens.cy:.1f} +- {cal.sigma['cy']:.1f}), "
            f"FOV {cal.fov_deg:.5f} deg; RMS {cal.pooled_rms_px[0]:.4f}/{cal.pooled_rms_px[1]:.4f} px "
            f"({cal.n_params} parameters)")
    # noise floor: the Cramer-Rao bound of each common star, in electrons with the gain estimated from the
    # background (flux from CoG 5x5; the background noise, shot noise of the sky, as pixel noise)
    from startrack.theory import crlb

    cr = np.concatenate([crlb(np.maximum(f["flux"], 1.0) * f["gain"], f["sigma"], f["noise_adu"] * f["gain"])
                         for f in per_frame])
    rows.append({"estimator": "CRLB (noise floor)", "n_stars": int(len(cr)), "rms_x_px": float(np.sqrt(np.mean(cr**2))),
                 "rms_y_px": float(np.sqrt(np.mean(cr**2))), "rms_x_px_dof": float("nan"),
                 "rms_y_px_dof": float("nan"), "rms_arcsec": float("nan")})
    info = {"blind_luts": blind_info, "model_luts": model_info, "joint_camera": joint,
            "frames": [{"name": f["name"], "sigma_x": f["sigma_x"], "sigma_y": f["sigma_y"], "gain": f["gain"],
                        "n_common": len(f["common"]), "common_hr": f["common"]} for f in per_frame]}
    return rows, info, {"fits": fits, "frames": per_frame}


ARCSEC = np.pi / 180 / 3600
NOMINAL_ALT_DEG = [40.0, 60.0, 60.0, 60.0]  # from the file names
NOMINAL_AZ_DEG = [-45.0, -45.0, 45.0, 135.0]


def _zenith(per_frame):
    """The zenith (ICRS unit vector) that puts the four boresights at their nominal altitudes (least squares).

    Returns the zenith, the latitude and local sidereal time it implies (deg, h), and the boresights'
    azimuths (deg, from north through east) for comparison with the names.
    """
    from scipy.optimize import least_squares

    B = np.array([f["ref"].rotation.T @ np.array([0.0, 0.0, 1.0]) for f in per_frame])

    def zen(p):
        return np.array([np.cos(p[0]) * np.cos(p[1]), np.cos(p[0]) * np.sin(p[1]), np.sin(p[0])])

    def fun(p):
        return np.degrees(np.arcsin(np.clip(B @ zen(p), -1, 1))) - np.array(NOMINAL_ALT_DEG)

    best = min((least_squares(fun, [la, ls]) for la in np.radians([10, 30, 50, 70])
                for ls in np.radians(np.arange(0, 360, 30))), key=lambda r: r.cost)
    Z = zen(best.x)
    north = np.array([0.0, 0.0, 1.0]) - Z[2] * Z
    north /= np.linalg.norm(north)
    east = np.cross(north, Z)
    h = B - (B @ Z)[:, None] * Z
    az = np.degrees(np.arctan2(h @ east, h @ north))
    return Z, float(np.degrees(best.x[0])), float(np.degrees(best.x[1]) % 360 / 15), az, fun(best.x)


def _refract(v, zenith, r0_arcsec):
    """Apparent directions: each star lifted towards the zenith by R = r0 tan z (plane-parallel refraction)."""
    c = v @ zenith
    t = zenith[None, :] - c[:, None] * v
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    r = r0_arcsec * ARCSEC * np.tan(np.arccos(np.clip(c, -1, 1)))
    return v * np.cos(r)[:, None] + t * np.sin(r)[:, None]


def _phase_terms(fit_list, axis):
    """Design (n, 2) sin, cos(2 pi phase) of the PREDICTED position along `axis`, and the residuals, per frame."""
    out = []
    for ft in fit_list:
        pred = ft["xy"] - ft["res"]
        ph = 2 * np.pi * (pred[:, axis] - np.round(pred[:, axis]))
        out.append((np.column_stack([np.sin(ph), np.cos(ph)]), ft["res"][:, axis]))
    return out


def _neighbour_correlation(res_list, xy_list, bins):
    """C(d) = mean over star pairs in a separation bin of r_i . r_j, over the mean |r|^2 (same frame only)."""
    num = np.zeros(len(bins) - 1)
    cnt = np.zeros(len(bins) - 1)
    den = np.mean(np.concatenate([np.sum(r**2, axis=1) for r in res_list]))
    for r, xy in zip(res_list, xy_list):
        iu = np.triu_indices(len(r), 1)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=2)[iu]
        k = np.digitize(d, bins) - 1
        ok = (k >= 0) & (k < len(num))
        np.add.at(num, k[ok], (r @ r.T)[iu][ok])
        np.add.at(cnt, k[ok], 1)
    return num / np.maximum(cnt, 1) / den, cnt


def _camera_fit(fit_list, *, shared_lens=False, principal_point=False, vec_fn=None):
    """Attitude per frame plus a lens fitted to all frames together or per frame; returns (residuals, n_params, lens).

    Lens: pinhole + OpenCV k1 (``camera.Camera``); `shared_lens`: one focal length and k1 for the four frames (one
    camera, one night); `principal_point`: a free (cx, cy) common to the frames (else the image centre).
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    nf = len(fit_list)
    lens0 = fit_list[0]["lens"]
    n_lens = 2 if shared_lens else 2 * nf

    def unpack(p):
        rv = p[:3 * nf].reshape(nf, 3)
        lp = p[3 * nf:3 * nf + n_lens].reshape(-1, 2)
        lp = np.repeat(lp, nf, axis=0) if shared_lens else lp
        cxy = p[3 * nf + n_lens:] if principal_point else (lens0.cx, lens0.cy)
        return rv, lp, cxy

    def resid(p):
        rv, lp, cxy = unpack(p)
        out = []
        for j, ft in enumerate(fit_list):
            R = Rotation.from_rotvec(rv[j]).as_matrix() @ ft["R"]
            lens = ft["lens"].replace(focal_length_px=lens0.focal_length_px * (1 + lp[j, 0]), k1=float(lp[j, 1]),
                                      cx=float(cxy[0]), cy=float(cxy[1]))
            v = ft["vec"] if vec_fn is None else vec_fn(ft["vec"])
            out.append(lens.vectors_to_pixels(v @ R.T) - ft["xy"])
        return np.concatenate(out)

    k1 = [ft["lens"].k1 for ft in fit_list]
    lp0 = [[0.0, float(np.mean(k1))]] if shared_lens else [[ft["lens"].focal_length_px / lens0.focal_length_px - 1, k]
                                                           for ft, k in zip(fit_list, k1)]
    p0 = np.concatenate([np.zeros(3 * nf), np.ravel(lp0)]
                        + ([np.array([lens0.cx, lens0.cy])] if principal_point else []))
    sol = least_squares(lambda p: resid(p).ravel(), p0, method="lm", x_scale="jac")
    return resid(sol.x), len(p0), unpack(sol.x)


def analyse(per_frame, fits, labels=("mle 5x5", "mle 5x5 (sx, sy)", "cog_threshold 5x5", "gauss_regression 5x5",
                                     "cog_lut 3x3 (sx, sy)", "cog 3x3"), *, n_null=100, rng=0, log=print):
    """What limits the residuals: field terms (refraction, smooth patterns), white per-star errors, pixel phase.

    Prints (and returns as a dict) the numbers quoted in docs/validation.md, section "What limits the
    residuals on the real frames". Each test uses the same 65 common stars and the per-frame attitude + f + k1 fit.
    """
    import startrack.attitude as A
    from startrack.sky.catalog import read_bsc5

    out = {}
    rng = np.random.default_rng(rng)
    # 1. the zenith from the nominal altitudes, and differential refraction R = r0 tan z
    Z, lat, lst, az, alt_res = _zenith(per_frame)
    zb = [float(np.degrees(np.arccos(f["ref"].rotation.T[:, 2] @ Z))) for f in per_frame]
    log(f"zenith fit: latitude {lat:.1f} deg, LST {lst:.2f} h; "
        f"boresight altitude residuals {np.round(alt_res, 1)} deg, "
        f"azimuths {np.round(az, 1)} (names {NOMINAL_AZ_DEG}); zenith distances {np.round(zb, 1)} deg")
    out["zenith"] = {"latitude_deg": lat, "lst_h": lst, "azimuth_deg": az.tolist(), "zenith_distance_deg": zb}
    # size of the refraction pattern left by the fit (model positions refitted without refraction)
    pat = []
    for _f, ft in zip(per_frame, fits[labels[0]]):
        xy_model = ft["lens"].vectors_to_pixels(_refract(ft["vec"], Z, 57.0) @ ft["R"].T)
        _, _, _, r = A.fit_camera(xy_model, ft["vec"], ft["R"], ft["lens"], clip=np.inf)
        pat.append(np.sqrt(np.mean(r**2, axis=0)))
    log("refraction (r0 = 57\"): pattern left after the attitude + f + k1 fit, RMS x/y px per frame: "
        + ", ".join(f"{a:.4f}/{b:.4f}" for a, b in pat))
    out["refraction_pattern_px"] = [p.tolist() for p in pat]
    scan = {}
    for lab in labels:
        row = []
        for r0 in (0.0, 30.0, 57.0, 90.0):
            res = np.concatenate([
                A.fit_camera(ft["xy"], _refract(ft["vec"], Z, r0), ft["R"], ft["lens"], clip=np.inf)[3]
                for ft in fits[lab]
            ])
            row.append(np.sqrt(np.mean(res**2, axis=0)).tolist())
        scan[lab] = row
        log(f"  {lab}: RMS x/y with r0 = 0, 30, 57, 90\": " + ", ".join(f"{a:.4f}/{b:.4f}" for a, b in row))
    out["refraction_scan"] = scan
    # 2. spatial correlation of neighbours' residuals vs a white-noise null through the same fit
    bins = np.array([0, 100, 200, 350, 600, 1300])
    lab = labels[0]
    F = fits[lab]
    c_obs, cnt = _neighbour_correlation([ft["res"] for ft in F], [ft["xy"] for ft in F], bins)
    rms = np.sqrt(np.mean(np.concatenate([ft["res"] for ft in F]) ** 2, axis=0))
    null = []
    for _ in range(n_null):
        rs = []
        for ft in F:
            sim = ft["xy"] - ft["res"] + rng.normal(0, 1, ft["xy"].shape) * rms
            rs.append(A.fit_camera(sim, ft["vec"], ft["R"], ft["lens"], clip=np.inf)[3])
        null.append(_neighbour_correlation(rs, [ft["xy"] for ft in F], bins)[0])
    null = np.array(null)
    z = (c_obs - null.mean(axis=0)) / null.std(axis=0)
    log(f"neighbour correlation ({lab}), separation bins {bins.tolist()} px, pairs {cnt.astype(int).tolist()}:\n"
        f"  observed {np.round(c_obs, 3).tolist()}\n  white null {np.round(null.mean(0), 3).tolist()} "
        f"+- {np.round(null.std(0), 3).tolist()}  (z {np.round(z, 1).tolist()})")
    out["neighbour_correlation"] = {"bins_px": bins.tolist(), "pairs": cnt.tolist(), "observed": c_obs.tolist(),
                                    "null_mean": null.mean(0).tolist(), "null_sd": null.std(0).tolist()}
    # 3. pixel phase: residual = a sin(2 pi phase) + b cos(2 pi phase), fitted on 3 frames, tested on the 4th
    out["pixel_phase"] = {}
    for lab in labels + tuple(k for k in fits if k.endswith("blind LUT")):
        amp, before, after = [], np.zeros(2), np.zeros(2)
        for axis in (0, 1):
            terms = _phase_terms(fits[lab], axis)
            for hold in range(len(terms)):
                X = np.concatenate([t[0] for j, t in enumerate(terms) if j != hold])
                y = np.concatenate([t[1] for j, t in enumerate(terms) if j != hold])
                coef = np.linalg.lstsq(X, y, rcond=None)[0]
                amp.append(float(coef[0]))
                before[axis] += np.sum(terms[hold][1] ** 2)
                after[axis] += np.sum((terms[hold][1] - terms[hold][0] @ coef) ** 2)
        n = sum(len(ft["res"]) for ft in fits[lab])
        b, a = np.sqrt(before / n), np.sqrt(after / n)
        amp = np.array(amp).reshape(2, -1)
        log(f"pixel phase {lab}: sin amplitude x {amp[0].mean():.3f} y {amp[1].mean():.3f} px (4 folds); "
            f"held-out RMS {b[0]:.4f}/{b[1]:.4f} -> {a[0]:.4f}/{a[1]:.4f}")
        out["pixel_phase"][lab] = {"amp_x": amp[0].tolist(), "amp_y": amp[1].tolist(), "rms_before": b.tolist(),
                                   "rms_after": a.tolist()}
    # the same amplitude fitted jointly with each frame's attitude + f + k1 (Frisch-Waugh: the residuals regressed on
    # the sin / cos regressors passed through that fit), which the regression on the residuals alone underestimates
    out["pixel_phase_joint"] = {}
    for lab in labels + tuple(k for k in fits if k.endswith(("LUT", "response"))):
        j = joint_phase_amplitude(fits[lab], per_frame)
        out["pixel_phase_joint"][lab] = j
        log(f"pixel phase {lab}, fitted with the camera: a_x {j['a'][0]:.4f} +- {j['se'][0]:.4f}, "
            f"a_y {j['a'][1]:.4f} +- {j['se'][1]:.4f} px (the residual-only regression: {j['naive'][0]:.4f}, "
            f"{j['naive'][1]:.4f}; the camera fit keeps {np.round(j['kept'], 2).tolist()} of the sin regressors); "
            f"<cos 2 pi phase> of the predicted positions {np.round(j['c_pred'], 3).tolist()} +- {j['c_se']:.3f}, "
            f"of the measured {np.round(j['c_meas'], 3).tolist()}")
    out["phase_uniformity"] = {}
    for lab in per_frame[0]["phases"]:
        ph = np.concatenate([f["phases"][lab] for f in per_frame])
        c = np.mean(np.cos(2 * np.pi * ph), axis=0)
        out["phase_uniformity"][lab] = {"n": int(len(ph)), "mean_cos": c.tolist(),
                                        "sd": float(1 / np.sqrt(2 * len(ph)))}
        if lab in labels or lab.endswith("blind LUT"):
            log(f"measured phases, {lab}: n {len(ph)} (SNR >= 20), <cos 2 pi phi> x {c[0]:.3f} y {c[1]:.3f} "
                f"(uniform: 0 +- {1 / np.sqrt(2 * len(ph)):.3f})")
    # 4. lens model: one lens for the four frames, with and without a free principal point
    out["lens_models"] = {}
    for lab in labels[:4] + tuple(k for k in fits if k.endswith("blind LUT")):
        rows = []
        for name, kw in (("per-frame f, k1", {}), ("shared f, k1", {"shared_lens": True}),
                         ("per-frame f, k1 + principal point", {"principal_point": True}),
                         ("shared f, k1 + principal point", {"shared_lens": True, "principal_point": True})):
            r, m, (_, lp, cxy) = _camera_fit(fits[lab], **kw)
            n = len(r)
            rms = np.sqrt(np.mean(r**2, axis=0))
            dof = np.sqrt(2 * n / (2 * n - m))
            rows.append({"model": name, "n_params": m, "rms": rms.tolist(), "rms_dof": (rms * dof).tolist(),
                         "cx": float(cxy[0]), "cy": float(cxy[1]), "rss": float(np.sum(r**2))})
        out["lens_models"][lab] = rows
        log(f"lens models, {lab}: "
            + "; ".join(f"{q['model']} ({q['n_params']} par) {q['rms'][0]:.4f}/{q['rms'][1]:.4f}"
                        f" dof-corr {q['rms_dof'][0]:.4f}/{q['rms_dof'][1]:.4f}"
                        for q in rows)
            + f"; principal point ({rows[-1]['cx']:.1f}, {rows[-1]['cy']:.1f}) vs centre (511.5, 383.5)")
    # 5. catalogue rounding (ASCII BSC5: RA to 0.1 s, Dec to 1"), checked on the binary, RMS per axis
    cat = read_bsc5()
    row = {int(h): i for i, h in enumerate(np.asarray(cat["id"]))}
    dec = np.asarray(cat["dec"])[[row[c] for f in per_frame for c in f["common"]]]
    ra_s = np.degrees(np.asarray(cat["ra"])) / 15 * 3600
    on_grid = float(np.max(np.abs(ra_s / 0.1 - np.round(ra_s / 0.1))))
    rq = (float(np.sqrt(np.mean((1.5 * np.cos(dec)) ** 2) / 12)), float(1 / np.sqrt(12)))
    log(f"BSC5 rounding: RA on a 0.1 s grid (max deviation {on_grid:.1e} of a step); RMS rounding error RA cos Dec "
        f"{rq[0]:.2f}\", Dec {rq[1]:.2f}\" = {rq[0] / 40.3:.4f}, {rq[1] / 40.3:.4f} px")
    out["bsc_rounding_arcsec"] = rq
    return out


def joint_phase_amplitude(fit_list, per_frame, *, eps=1e-3):
    """Pixel-phase amplitudes a (x, y) of residual = a sin(2 pi phase) + b cos(2 pi phase), fitted jointly with each
    frame's attitude, focal length and k1.

    The per-frame camera fit (5 parameters on some 16 stars) absorbs part of any per-star pattern, so regressing its
    residuals on sin(2 pi phase) underestimates a by the fraction of the regressor the fit removes. By Frisch-Waugh,
    the joint estimate is the regression of the residuals on the regressors passed through the same fit
    (``(I - H) X``, computed by refitting with the detections shifted by eps X). Phases are those of the predicted
    positions. Returns a, its standard error, the residual-only estimate, the kept fraction
    <X (I - H) X> / <X X> per regressor, and <cos 2 pi phase> of the predicted positions (0 +- c_se if uniform)
    and of the measured ones.
    """
    import startrack.attitude as A

    Xs, Ps, ys, cp = [], [], [], []
    for ft, fr in zip(fit_list, per_frame):
        xy, vec, res, ref = ft["xy"], ft["vec"], ft["res"], fr["ref"]

        def resid(d, vec=vec, ref=ref):
            return A.fit_camera(d, vec, ref.rotation, ref.lens, fit_focal=True, fit_distortion=True, clip=np.inf)[3]

        r0 = resid(xy)
        pred = xy - res
        cols = []
        for ax in (0, 1):
            ph = 2 * np.pi * (pred[:, ax] - np.round(pred[:, ax]))
            cp.append((ax, np.cos(ph), np.cos(2 * np.pi * xy[:, ax])))
            for f in (np.sin(ph), np.cos(ph)):
                c = np.zeros_like(xy)
                c[:, ax] = f
                cols.append(c)
        Xs.append(np.stack([c.ravel() for c in cols], 1))
        Ps.append(np.stack([((resid(xy + eps * c) - r0) / eps).ravel() for c in cols], 1))
        ys.append(r0.ravel())
    X, P, y = np.concatenate(Xs), np.concatenate(Ps), np.concatenate(ys)
    coef = np.linalg.lstsq(P, y, rcond=None)[0]
    naive = np.linalg.lstsq(X, y, rcond=None)[0]
    dof = max(len(y) - 5 * len(fit_list) - 4, 1)
    cov = np.sum((y - P @ coef) ** 2) / dof * np.linalg.inv(P.T @ P)
    kept = [float(np.sum(P[:, k] * X[:, k]) / np.sum(X[:, k] ** 2)) for k in range(4)]
    c_pred = [float(np.mean(np.concatenate([c for a, c, _ in cp if a == ax]))) for ax in (0, 1)]
    c_meas = [float(np.mean(np.concatenate([c for a, _, c in cp if a == ax]))) for ax in (0, 1)]
    n = len(y) // 2
    return {"a": [float(coef[0]), float(coef[2])], "se": [float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[2, 2]))],
            "naive": [float(naive[0]), float(naive[2])], "kept": kept, "c_pred": c_pred, "c_meas": c_meas,
            "c_se": float(np.sqrt(0.5 / n)), "n": n}


def crosstalk_bias(cases=((0.55, 0.0), (0.45, 0.05), (0.40, 0.08), (0.35, 0.10), (0.30, 0.12)), *, log=print):
    """Simulation: the pixel-phase bias left by a blur applied AFTER pixel sampling (e.g. crosstalk).

    A pixel-integrated Gaussian of width `s` (x offsets uniform over a pixel, y centred) is convolved in the
    pixel domain with [c, 1 - 2c, c] per axis; its width is measured as on the frames
    (:func:`startrack.psf_fit.fit_star`, 9x9 stamp), the estimators are given that width, and the
    amplitude a of their error a sin(2 pi x0) is fitted (negative: pulled towards pixel centres).
    """
    from scipy.ndimage import convolve1d

    from startrack.centroid import get_centroider
    from startrack.psf import PixelGaussian
    from startrack.psf.width import fit_star

    x0 = np.linspace(-0.5, 0.5, 41)
    out = []
    for s_true, c in cases:
        st = 1e5 * PixelGaussian(s_true).stamp(x0, np.zeros_like(x0), 11)
        ker = np.array([c, 1 - 2 * c, c])
        st = convolve1d(convolve1d(st, ker, axis=1, mode="constant"), ker, axis=2, mode="constant")[:, 1:-1, 1:-1]
        s_fit = float(np.nanmedian([fit_star(a)[3] for a in st]))
        amps = {}
        for name, kw, k in (("mle 5x5", {"sigma_psf": s_fit, "read_noise_e": 10.0}, 5),
                            ("cog_lut 3x3", {"sigma_psf": max(s_fit, 0.43), "roi": 3}, 3), ("cog 3x3", {}, 3)):
            sl = slice(4 - k // 2, 4 + k // 2 + 1)
            err = get_centroider(name.split()[0], **kw)(st[:, sl, sl])[:, 0] - x0
            amps[name] = float(np.linalg.lstsq(np.sin(2 * np.pi * x0)[:, None], err, rcond=None)[0][0])
        out.append({"sigma_true": s_true, "crosstalk": c, "sigma_fit": s_fit, **amps})
        log(f"crosstalk sim: sigma {s_true:.2f}, c {c:.2f} -> fitted sigma {s_fit:.3f}; sin amplitude "
            + ", ".join(f"{k} {v:.3f}" for k, v in amps.items()))
    return out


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
    ap.add_argument("--analyse", action="store_true",
                    help="also run the residual-floor analysis (refraction, neighbour correlation, pixel phase)")
    args = ap.parse_args(argv)
    real_dir = Path(args.real_dir) if args.real_dir else _real_dir()
    if not (real_dir / FRAMES[0]).exists():
        print(f"frames not found in {real_dir}", file=sys.stderr)
        return 2
    rows, info, detail = run(real_dir)
    print()
    print(table_markdown(rows))
    if args.analyse:
        print()
        info["analysis"] = analyse(detail["frames"], detail["fits"])
        info["analysis"]["crosstalk_sim"] = crosstalk_bias()
    if args.out:
        Path(args.out).write_text(json.dumps({"rows": rows, **info}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
