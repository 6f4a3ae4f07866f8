"""How close two equal stars may be before the BLENDED flag fires, and what the unflagged ones cost.

For each separation d (px), pairs of equal stars (flux `--flux` e- each,
pixel-integrated Gaussian PSF of radius `--sigma-psf` px) are rendered on a
grid of cells, 32 px apart, with a random sub-pixel position of the first
star and a random direction to the second; every other cell holds an
isolated star of the same flux. Background `--background` e-,
read noise `--read-noise` e-, Gaussian shot noise; float frames. Every frame
is processed with ``process_frame`` (acquisition, the known ``sigma_psf``,
or none with ``--without-sigma``: the PSF tests then use the frame's radius)
for each estimator and ROI size. ``docs/blending.md`` has the tables and the
commands.

Each true star is matched to the nearest detection within 2 px. Reported
per (estimator, ROI, d):

- ``flagged``: the fraction of the true stars whose detection carries
  BLENDED (a star without a detection within 2 px counts as lost, ``lost``);
- ``rms_err``, ``max_err``: position error against truth of the stars whose
  detection is not flagged, px;
- ``max_shift``: the largest shift that the neighbour causes on an unflagged
  star, px: the position measured with the pair minus the position measured
  on the same frame without the second star (same noise for the first star
  and the background), so that the estimator's own noise and bias cancel.

The column ``isolated`` gives the isolated stars of the same frames: their
BLENDED rate (false flags) and RMS error. The guarantee checked at the end: no unflagged star is shifted
by more than 0.1 px by its neighbour.

Run::

    python scripts/blend_study.py --pairs 400 --json blend_study.json
    python scripts/blend_study.py --pairs 400 --flux 2000 --json blend_study_2k.json
    python scripts/blend_study.py --pairs 400 --estimators cog --without-sigma --flux 2000 --json nosigma_2k.json

The exit status is 1 when an unflagged star is shifted by more than 0.1 px.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from startrack.flags import BLEND_SUSPECT  # noqa: E402
from startrack.pipeline import process_frame  # noqa: E402
from startrack.psf import PixelGaussian  # noqa: E402
from startrack.rendering import mean_signal  # noqa: E402
from startrack.table import Table, to_jsonable  # noqa: E402

CELL = 32


def pair_frames(n_pairs, sep, sigma, flux, background, read_noise, rng):
    """(pair frame, the same frame without the second stars, pair truth (n, 2, 2), isolated truth (n, 2)).

    Cells alternate between a pair and an isolated star of the same flux, so
    that half the stars of a frame are isolated as on a sky frame; float64
    frames in e-.
    """
    g = int(np.ceil(np.sqrt(2 * n_pairs)))
    shape = (g * CELL, g * CELL)
    cells = np.arange(2 * n_pairs)
    cx = (cells % g) * CELL + CELL / 2 + rng.uniform(-0.5, 0.5, len(cells))
    cy = (cells // g) * CELL + CELL / 2 + rng.uniform(-0.5, 0.5, len(cells))
    ax, ay = cx[0::2], cy[0::2]
    th = rng.uniform(0, 2 * np.pi, n_pairs)
    bx, by = ax + sep * np.cos(th), ay + sep * np.sin(th)
    psf = PixelGaussian(sigma)

    def signal(x, y):
        t = Table({"x": x, "y": y, "flux_e": np.full(len(x), flux)})
        return mean_signal(t, psf, shape)[0]

    sa = signal(cx, cy)
    sb = signal(bx, by)
    base = background + np.sqrt(read_noise**2 + background) * rng.standard_normal(shape)
    single = base + sa + np.sqrt(sa) * rng.standard_normal(shape)
    pair = single + sb + np.sqrt(sb) * rng.standard_normal(shape)
    truth = np.stack([np.stack([ax, ay], 1), np.stack([bx, by], 1)], axis=1)
    return pair, single, truth, np.stack([cx[1::2], cy[1::2]], 1)


def locate(stars, pts, radius=2.0):
    """The detection of each true point, -1 if none: each detection goes to its nearest point within `radius` px.

    A point with several detections keeps the nearest; a detection is never
    given to a second point, so that a star lost in its neighbour's
    detection counts as lost. Detections are placed at their estimates, or
    at their ROI centres where an estimate is NaN.
    """
    xy = stars.xy()
    roi = np.stack([np.asarray(stars["roi_x"], float), np.asarray(stars["roi_y"], float)], 1)
    xy = np.where(np.isfinite(xy), xy, roi)
    out = np.full(len(pts), -1)
    if len(xy) == 0 or len(pts) == 0:
        return out
    tree = cKDTree(pts)
    d, i = tree.query(xy, distance_upper_bound=radius)
    ok = np.isfinite(d)
    det = np.nonzero(ok)[0]
    order = det[np.argsort(-d[det])]  # farthest first, so that the nearest detection of a point is written last
    out[i[order]] = order
    return out


def cell_stats(pair_stars, single_stars, truth):
    """The reported numbers of one (estimator, ROI, d) cell."""
    n = len(truth)
    pts = truth.reshape(-1, 2)  # A0, B0, A1, B1, ...
    j = locate(pair_stars, pts)
    fl = np.asarray(pair_stars["flags"], dtype=np.int64)
    xy = pair_stars.xy()
    found = j >= 0
    blended = found & ((fl[np.maximum(j, 0)] & int(BLEND_SUSPECT)) != 0)
    clean = found & ~blended
    err = np.full(len(pts), np.nan)
    err[clean] = np.hypot(*(xy[j[clean]] - pts[clean]).T)
    # neighbour-caused shift of the first stars: pair estimate minus the single-star estimate
    ja = j[0::2]
    js = locate(single_stars, truth[:, 0])
    sxy = single_stars.xy()
    ok = clean[0::2] & (js >= 0)
    shift = np.full(n, np.nan)
    shift[ok] = np.hypot(*(xy[ja[ok]] - sxy[js[ok]]).T)
    fin = np.isfinite(err)
    fs = np.isfinite(shift)
    return {
        "n_stars": int(len(pts)),
        "flagged": float(blended.mean()),
        "lost": float((~found).mean()),
        "n_unflagged": int(clean.sum()),
        "rms_err": float(np.sqrt(np.mean(err[fin] ** 2))) if fin.any() else None,
        "max_err": float(err[fin].max()) if fin.any() else None,
        "max_shift": float(shift[fs].max()) if fs.any() else None,
        "n_shift_gt_0.1": int((shift[fs] > 0.1).sum()),
    }


def single_stats(stars, pts):
    """False BLENDED rate and errors of the isolated stars of a frame."""
    j = locate(stars, pts)
    fl = np.asarray(stars["flags"], dtype=np.int64)
    found = j >= 0
    blended = found & ((fl[np.maximum(j, 0)] & int(BLEND_SUSPECT)) != 0)
    clean = found & ~blended
    err = np.hypot(*(stars.xy()[j[clean]] - pts[clean]).T)
    err = err[np.isfinite(err)]
    return {"n_stars": int(len(pts)), "flagged": float(blended.mean()), "lost": float((~found).mean()),
            "n_unflagged": int(clean.sum()), "rms_err": float(np.sqrt(np.mean(err**2))) if len(err) else None,
            "max_err": float(err.max()) if len(err) else None}


def run(args):
    rng = np.random.default_rng(args.seed)
    seps = [float(s) for s in args.separations.split(",")]
    rois = [int(r) for r in args.rois.split(",")]
    ests = args.estimators.split(",")
    rows = []
    frames = {sep: pair_frames(args.pairs, sep, args.sigma_psf, args.flux, args.background, args.read_noise, rng)
              for sep in seps}
    for est in ests:
        for roi in rois:
            kw = dict(estimator=est, roi=roi, sigma_psf=None if args.without_sigma else args.sigma_psf)
            iso = []
            for sep in seps:
                pair, single, truth, lone = frames[sep]
                s_pair = process_frame(pair, **kw)
                st = cell_stats(s_pair, process_frame(single, **kw), truth)
                rows.append({"estimator": est, "roi": roi, "separation_px": sep, **st})
                iso.append(single_stats(s_pair, lone))
            n = sum(r["n_stars"] for r in iso)
            errs = [r["rms_err"] for r in iso if r["rms_err"] is not None]
            rows.append({"estimator": est, "roi": roi, "separation_px": float("inf"), "n_stars": n,
                         "flagged": sum(r["flagged"] * r["n_stars"] for r in iso) / n,
                         "lost": sum(r["lost"] * r["n_stars"] for r in iso) / n,
                         "n_unflagged": sum(r["n_unflagged"] for r in iso),
                         "rms_err": float(np.sqrt(np.mean(np.square(errs)))) if errs else None,
                         "max_err": max((r["max_err"] or 0.0) for r in iso), "max_shift": 0.0, "n_shift_gt_0.1": 0})
    return rows


def table_text(rows, rois, seps):
    """Markdown table: one line per (estimator, ROI), separations across (flagged fraction / max shift)."""
    head = "| estimator | ROI | " + " | ".join(f"d={s:g}" for s in seps) + " | isolated |"
    lines = [head, "|" + "---|" * (len(seps) + 3)]
    keys = []
    for r in rows:
        k = (r["estimator"], r["roi"])
        if k not in keys:
            keys.append(k)
    for est, roi in keys:
        cells = []
        for s in seps + [np.inf]:
            r = next(x for x in rows if x["estimator"] == est and x["roi"] == roi and x["separation_px"] == s)
            if not np.isfinite(s):
                rms = "-" if r["rms_err"] is None else f"{r['rms_err']:.3f}"
                cells.append(f"{r['flagged']:.3f} / {rms}")
                continue
            sh = "-" if r["max_shift"] is None else f"{r['max_shift']:.3f}"
            cells.append(f"{1.0 - r['n_unflagged'] / r['n_stars']:.2f} / {sh}")
        lines.append(f"| {est} | {roi} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=400, help="pairs per separation")
    ap.add_argument("--separations", default="1,1.5,2,2.5,3,3.5,4,5,6,7,8", help="px, comma-separated")
    ap.add_argument("--rois", default="3,5,7")
    ap.add_argument("--estimators", default="cog,cog_lut,mle")
    ap.add_argument("--sigma-psf", type=float, default=0.85)
    ap.add_argument("--flux", type=float, default=1e4, help="e- per star")
    ap.add_argument("--background", type=float, default=100.0, help="e- per pixel")
    ap.add_argument("--read-noise", type=float, default=10.0, help="e- RMS")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--without-sigma", action="store_true",
                    help="process without sigma_psf (the PSF tests use the frame's radius; "
                         "estimators that need no sigma, e.g. cog)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = run(args)
    seps = [float(s) for s in args.separations.split(",")]
    worst = max((r["max_shift"] or 0.0) for r in rows)
    n_bad = sum(r["n_shift_gt_0.1"] for r in rows)
    out = {"settings": vars(args), "rows": rows, "max_unflagged_shift_px": worst, "n_unflagged_shift_gt_0.1": n_bad,
           "seconds": time.perf_counter() - t0}
    print(table_text(rows, args.rois, seps))
    print(f"\nlargest neighbour shift of an unflagged star: {worst:.3f} px; unflagged stars shifted > 0.1 px: {n_bad}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(to_jsonable(out, nonfinite="null"), fh, indent=1)
    return 0 if n_bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
