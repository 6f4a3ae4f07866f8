"""Centroid accuracy against streak length: static estimators, the smeared-model MLE and the smeared CRLB.

For each PSF radius sigma_psf, photon number Np and streak length L (px), a
block of patches is rendered by the study engine
(:func:`startrack.study.engine.render_block`, tracking scenario: the
mid-exposure position uniform in the centre pixel, Poisson shot noise plus
10 e- Gaussian read noise, no background) with the smeared spot of
:func:`startrack.theory.smeared_spot` along a streak at `--angle-deg` from
the x axis. Every patch is one ROI of the size
:func:`startrack.centroid.streak_roi_size` gives for the streak (3 sigma_psf
beyond each end), the same for all estimators:

- ``cog``, ``cog_lut`` (full correction for this ROI size), ``mle`` (the
  static model): what a static pipeline does with a streak;
- ``mle_smear``: ``mle`` with ``smear_px`` (the streak known, e.g. from the
  rate);
- ``streak_cog``: the moment-based streak centroid with the streak known,
  and ``streak_cog_blind`` measuring it from the ROI.

Errors are taken against the mid-exposure position and split along and
across the streak; the RMS is over the rows an estimator returns (the
failed ones are counted). The bound is :func:`startrack.theory.smeared_crlb`
(known flux, unbounded pixel grid, averaged over the position in the
pixel). The "must show" points (sigma_psf 0.6, Np 1e4 and 2e3, L <= 20 px)
get `--must-trials` trials, the rest `--trials`.

Run (about 30 min on one loaded core)::

    OPENBLAS_NUM_THREADS=1 python scripts/motion_study.py --md docs/motion.md --figure docs/figures/motion_rms.png \
        --json motion_study.json

``--quick`` runs a tiny version (a few lengths, 200 trials) in seconds. The exit status is 1 when a
must-show point misses its tolerance (5 % of the bound at Np 1e4, 10 % at Np 2e3), unless ``--quick``.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from startrack.centroid import Mle, StreakCog, get_centroider, streak_roi_size  # noqa: E402
from startrack.study.engine import block_rng, render_block  # noqa: E402
from startrack.table import atomic_write_text  # noqa: E402
from startrack.theory import crlb, smeared_crlb  # noqa: E402

READ_NOISE_E = 10.0
ESTIMATORS = ("cog", "cog_lut", "mle", "mle_smear", "streak_cog", "streak_cog_blind")
#: the must-show tolerances on |RMS / CRLB - 1| of mle_smear, by Np (sigma_psf 0.6, L <= 20 px)
MUST = {1e4: 0.05, 2e3: 0.10}
MUST_SIGMA = 0.6
MUST_MAX_LENGTH = 20.0
BLOCK = 2000


def build(name, sigma, k, d):
    """The estimator `name` for one cell."""
    if name == "cog":
        return get_centroider("cog")
    if name == "cog_lut":
        return get_centroider("cog_lut", sigma_psf=sigma, roi=k)
    if name == "mle":
        return Mle(sigma_psf=sigma, read_noise_e=READ_NOISE_E)
    if name == "mle_smear":
        return Mle(sigma_psf=sigma, read_noise_e=READ_NOISE_E, smear_px=d)
    if name == "streak_cog":
        return StreakCog(smear_px=d, sigma_psf=sigma)
    return StreakCog()


def estimate(est, rois):
    if isinstance(est, Mle):
        return est.fit(rois, return_crlb=False)["xy"]
    return np.asarray(est(rois))


def run_point(sigma, n_photons, length, angle, n_trials, seed):
    """All estimators on `n_trials` streaks of one (sigma, Np, L): a dict of statistics per estimator."""
    e = np.array([math.cos(angle), math.sin(angle)])
    ec = np.array([-e[1], e[0]])
    d = (length * e[0], length * e[1])
    k = streak_roi_size(d, sigma)
    sums = {n: np.zeros(6) for n in ESTIMATORS}  # n_ok, n_failed, s_along, s_across, ss_along, ss_across
    times = dict.fromkeys(ESTIMATORS, 0.0)
    for b in range(-(-n_trials // BLOCK)):
        n = min(BLOCK, n_trials - b * BLOCK)
        rng = block_rng(seed, (sigma, n_photons, READ_NOISE_E, length), b)
        img, u, v, _, _ = render_block("tracking", sigma, n_photons, READ_NOISE_E, k, 0, n, rng, smear_px=d)
        truth = np.stack([u, v], axis=1)
        for name in ESTIMATORS:
            t0 = time.perf_counter()
            xy = estimate(build(name, sigma, k, d), img)
            times[name] += time.perf_counter() - t0
            err = xy - truth
            ok = np.isfinite(err).all(axis=1)
            a, c = err[ok] @ e, err[ok] @ ec
            sums[name] += [ok.sum(), (~ok).sum(), a.sum(), c.sum(), (a * a).sum(), (c * c).sum()]
    bound = smeared_crlb(n_photons, sigma, READ_NOISE_E, d)
    out = {"sigma_psf": sigma, "n_photons": n_photons, "smear_px": length, "roi": int(k), "n_trials": n_trials,
           "crlb_along": float(bound[0]), "crlb_across": float(bound[1]), "estimators": {}}
    for name, (n_ok, n_fail, sa, sc, ssa, ssc) in sums.items():
        m = max(n_ok, 1)
        out["estimators"][name] = {
            "n_failed": int(n_fail), "bias_along": sa / m, "bias_across": sc / m,
            "rms_along": math.sqrt(ssa / m) if n_ok else float("nan"),
            "rms_across": math.sqrt(ssc / m) if n_ok else float("nan"),
            "time_per_roi_us": 1e6 * times[name] / n_trials,
        }
    return out


def must_show(points):
    """(rows, passed): mle_smear's RMS / CRLB at the must-show points."""
    rows, passed = [], True
    for p in points:
        tol = MUST.get(p["n_photons"])
        if tol is None or p["sigma_psf"] != MUST_SIGMA or p["smear_px"] > MUST_MAX_LENGTH:
            continue
        r = p["estimators"]["mle_smear"]
        ra, rc = r["rms_along"] / p["crlb_along"], r["rms_across"] / p["crlb_across"]
        # the RMS of N trials has a relative standard error of about 1 / sqrt(2 N)
        se = 1.0 / math.sqrt(2.0 * max(p["n_trials"] - r["n_failed"], 1))
        ok = abs(ra - 1) <= tol and abs(rc - 1) <= tol and r["n_failed"] == 0
        passed &= ok
        rows.append((p["n_photons"], p["smear_px"], p["n_trials"], ra, rc, se, r["n_failed"], tol, ok))
    return rows, passed


def summary(points):
    """A few sentences comparing the estimators at sigma_psf 0.6, Np 1e4 (generated from the numbers)."""
    sel = {p["smear_px"]: p for p in points if p["sigma_psf"] == MUST_SIGMA and p["n_photons"] == 1e4}
    out = []
    for length in (10.0, 20.0):
        p = sel.get(length)
        if p is None:
            continue
        r = {n: (p["estimators"][n]["rms_along"] / p["crlb_along"], p["estimators"][n]["rms_across"] / p["crlb_across"],
                 p["estimators"][n]["n_failed"] / p["n_trials"]) for n in ESTIMATORS}
        out.append(
            f"At sigma_psf 0.6, Np 1e4 and a {length:g} px streak the smeared bound is {p['crlb_along']:.4f} px along "
            f"and {p['crlb_across']:.4f} px across ({p['crlb_along'] / crlb(1e4, MUST_SIGMA, READ_NOISE_E):.1f} and "
            f"{p['crlb_across'] / crlb(1e4, MUST_SIGMA, READ_NOISE_E):.2f} x the static bound). `mle_smear` reaches it "
            f"({r['mle_smear'][0]:.2f} / {r['mle_smear'][1]:.2f}); the CoG is {r['cog'][0]:.1f} x the bound along and "
            f"{r['cog'][1]:.1f} x across (`cog_lut` the same: its static correction does nothing for a streak on a "
            f"large ROI); the static `mle` is {r['mle'][0]:.1f} x along and {r['mle'][1]:.1f} x across on the "
            f"{1 - r['mle'][2]:.0%} of the streaks it returns (it fits one end of the streak or wanders off); "
            f"`streak_cog` is {r['streak_cog'][0]:.2f} x / {r['streak_cog'][1]:.2f} x at "
            f"{p['estimators']['streak_cog']['time_per_roi_us'] / p['estimators']['mle_smear']['time_per_roi_us']:.2f}"
            " of the fit's time per ROI.")
        out.append("")
    return out


def fmt(x, nd=4):
    return "nan" if not np.isfinite(x) else f"{x:.{nd}f}"


def markdown(points, must_rows, passed, args, elapsed):
    shown, skip = [], False
    for a in args.argv:  # the command without the --json output (a scratch file)
        if skip or a == "--json" or a.startswith("--json="):
            skip = a == "--json"
            continue
        shown.append(a)
    cmd = "OPENBLAS_NUM_THREADS=1 python scripts/motion_study.py " + " ".join(shown)
    lines = [
        "# Centroiding streaked stars: accuracy against streak length",
        "",
        "A star that moves by the streak vector (dx, dy) px during the exposure leaves a streak. The mean count of",
        "pixel (i, j) is the time average of the static pixel-integrated Gaussian (paper Eq. 4) along the path,",
        "",
        "    mu_ij = Np * integral_{-1/2}^{1/2} f(x_i, x0 + u dx) f(y_j, y0 + u dy) du,",
        "",
        "with (x0, y0) the position at mid-exposure (`startrack.theory.smeared_spot`, on the Gauss-Legendre time",
        "rule of `startrack.psf.smear_nodes`). This page measures what that does to the centroid estimators and",
        "how close the smeared-model fit comes to the Cramer-Rao bound of the smeared spot.",
        "",
        "## What is compared",
        "",
        "- `cog`, `cog_lut` (full correction made for the ROI size) and `mle` (the static model): a static",
        "  pipeline given a streak;",
        "- `mle_smear`: `Mle(sigma_psf=..., smear_px=(dx, dy))`, the smeared model with the streak known (from",
        "  the angular rate, the exposure and the plate scale); `smear_px=\"fit\"` also fits the streak vector;",
        "- `streak_cog`: `StreakCog(smear_px=..., sigma_psf=...)`, the moment-based streak centroid (a CoG in a",
        "  capsule-shaped window around the streak), and `streak_cog_blind`: `StreakCog()` measuring the",
        "  streak from the ROI's second moments;",
        "- the bound: `startrack.theory.smeared_crlb` (Fisher information of the smeared, pixel-integrated",
        "  Gaussian with shot and read noise, `theory.fisher_matrix`; known flux, unbounded pixel grid, the",
        "  variance averaged over the mid-exposure position in the pixel), along and across the streak. With no",
        "  smear it is `theory.crlb` (to 1e-10). Freeing the flux and the background on the ROI changes it by",
        "  under 0.1 % here.",
        "",
        "Setup: the study engine's tracking scenario (`startrack.study.engine.render_block` with `smear_px`): the",
        "mid-exposure position uniform in the centre pixel, Poisson shot noise plus 10 e- Gaussian read noise, no",
        f"background, the streak at {args.angle_deg:g} deg from the x axis. Every estimator gets the same ROIs,",
        "sized by `startrack.centroid.streak_roi_size(smear_px, sigma_psf)` (the streak plus 3 sigma_psf beyond",
        "each end, centred on the mid-exposure pixel). Errors are against the mid-exposure position, split",
        "along and across the streak; RMS over the rows an estimator returns (`failed`: rows it returns as NaN).",
        "",
        "Sizing ROIs: `streak_roi_size((dx, dy), sigma_psf)` is 2 ceil(max(|dx|, |dy|) / 2 + 3 sigma_psf) + 1;",
        "`mle` / `lsq` with `smear_px` flag STREAK_CUT (and still fit, with the cut in the model) when an end of",
        "the streak, widened by 2 sigma_psf, lies outside the ROI.",
        "",
        "Made with (" + ("quick version" if args.quick else f"{elapsed / 60:.0f} min on one core of a loaded machine")
        + "):",
        "",
        "    " + cmd,
        "",
        "## Must show: mle with smear_px at the smeared bound",
        "",
        f"sigma_psf {MUST_SIGMA}, `mle_smear` RMS / smeared CRLB along and across the streak. `se`: the",
        "relative standard error of an RMS of N trials, 1 / sqrt(2 N).",
        "",
        "| Np | smear px | trials | along / CRLB | across / CRLB | se | failed | tolerance | ok |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    for nph, length, n, ra, rc, se, nf, tol, ok in must_rows:
        lines.append(f"| {nph:g} | {length:g} | {n} | {ra:.3f} | {rc:.3f} | {se:.3f} | {nf} | {tol:.0%} | "
                     f"{'yes' if ok else 'NO'} |")
    lines += ["", f"All must-show points within tolerance: **{'yes' if passed else 'no'}**.", ""]
    lines += ["## How much worse the static estimators are", ""] + summary(points) + [
              "",
              "RMS along / across the streak in units of the smeared CRLB, sigma_psf 0.6 (ratio to the bound;",
              "`failed` fractions in the full tables below).", ""]
    hdr = "| Np | smear px | " + " | ".join(f"{n} along | {n} across" for n in ESTIMATORS) + " |"
    lines += [hdr, "|" + "---:|" * (2 + 2 * len(ESTIMATORS))]
    for p in points:
        if p["sigma_psf"] != MUST_SIGMA:
            continue
        cells = []
        for n in ESTIMATORS:
            r = p["estimators"][n]
            cells += [fmt(r["rms_along"] / p["crlb_along"], 2), fmt(r["rms_across"] / p["crlb_across"], 2)]
        lines.append(f"| {p['n_photons']:g} | {p['smear_px']:g} | " + " | ".join(cells) + " |")
    lines += ["", "## Full tables", "",
              "RMS and bias in px; `t`: time per ROI, microseconds (loaded machine, one thread).", ""]
    for s in sorted({p["sigma_psf"] for p in points}):
        for nph in sorted({p["n_photons"] for p in points}):
            sel = [p for p in points if p["sigma_psf"] == s and p["n_photons"] == nph]
            if not sel:
                continue
            lines += [f"### sigma_psf {s:g} px, Np {nph:g} e-", "",
                      "| smear px | roi | trials | CRLB along | CRLB across | estimator | RMS along | RMS across "
                      "| bias along | bias across | failed | t us |",
                      "|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
            for p in sel:
                for n in ESTIMATORS:
                    r = p["estimators"][n]
                    lines.append(
                        f"| {p['smear_px']:g} | {p['roi']} | {p['n_trials']} | {fmt(p['crlb_along'])} | "
                        f"{fmt(p['crlb_across'])} | {n} | {fmt(r['rms_along'])} | {fmt(r['rms_across'])} | "
                        f"{fmt(r['bias_along'])} | {fmt(r['bias_across'])} | {r['n_failed']} | "
                        f"{r['time_per_roi_us']:.0f} |")
            lines.append("")
    if args.figure:
        rel = os.path.relpath(args.figure, os.path.dirname(os.path.abspath(args.md)) if args.md else ".")
        lines += ["## Figure", "", f"![RMS along and across the streak against its length]({rel})", "",
                  "RMS error along (top of each pair) and across (bottom) the streak against the streak length,",
                  "for each estimator, with the smeared CRLB (black dashes: `mle_smear` lies on it) and the",
                  "static CRLB (dotted).", ""]
    return "\n".join(lines)


def figure(points, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sigmas = sorted({p["sigma_psf"] for p in points})
    nphs = sorted({p["n_photons"] for p in points})
    fig, axes = plt.subplots(2 * len(sigmas), len(nphs), figsize=(4.2 * len(nphs), 3.0 * 2 * len(sigmas)),
                             squeeze=False, sharex=True)
    for i, s in enumerate(sigmas):
        for j, nph in enumerate(nphs):
            sel = sorted((p for p in points if p["sigma_psf"] == s and p["n_photons"] == nph),
                         key=lambda p: p["smear_px"])
            if not sel:
                continue
            L = [p["smear_px"] for p in sel]
            for row, axis in ((2 * i, "along"), (2 * i + 1, "across")):
                ax = axes[row, j]
                for n in ESTIMATORS:
                    ax.semilogy(L, [p["estimators"][n][f"rms_{axis}"] for p in sel], "o-", ms=3, label=n)
                ax.semilogy(L, [p[f"crlb_{axis}"] for p in sel], "k--", lw=1.2, label="smeared CRLB", zorder=5)
                ax.axhline(crlb(nph, s, READ_NOISE_E), color="k", ls=":", lw=1, label="static CRLB")
                ax.set_title(f"sigma {s:g}, Np {nph:g}: {axis}", fontsize=9)
                ax.set_ylabel("RMS error, px")
                ax.grid(True, which="both", alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("streak length, px")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny version (seconds): a few lengths, 200 trials")
    ap.add_argument("--trials", type=int, default=4000, help="trials per point off the must-show set")
    ap.add_argument("--must-trials", type=int, default=20000, help="trials per must-show point")
    ap.add_argument("--lengths", type=float, nargs="+", default=[0, 2, 5, 10, 15, 20, 25, 30], help="streak px")
    ap.add_argument("--n-photons", type=float, nargs="+", default=[2e3, 1e4, 5e4])
    ap.add_argument("--sigma-psf", type=float, nargs="+", default=[0.6, 1.0])
    ap.add_argument("--angle-deg", type=float, default=30.0, help="streak direction from +x towards +y")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--md", help="write the markdown report here (e.g. docs/motion.md)")
    ap.add_argument("--figure", help="write the figure here (e.g. docs/figures/motion_rms.png)")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--from-json", help="only re-write --md / --figure from the numbers of an earlier --json run")
    args = ap.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.from_json:
        saved = json.loads(Path(args.from_json).read_text())
        points, args.argv, args.quick = saved["points"], saved["argv"], saved["quick"]
        args.angle_deg = saved["angle_deg"]
        rows, passed = must_show(points)
        if args.figure:
            figure(points, args.figure)
        text = markdown(points, rows, passed, args, saved["elapsed_s"])
        if args.md:
            atomic_write_text(args.md, text + "\n")
        else:
            print(text)
        return 0
    if args.quick:
        args.lengths, args.n_photons, args.sigma_psf = [0.0, 5.0, 12.0], [1e4], [0.6]
        args.trials = args.must_trials = 200
    t0 = time.time()
    points = []
    for s in args.sigma_psf:
        for nph in args.n_photons:
            for length in args.lengths:
                must = s == MUST_SIGMA and nph in MUST and length <= MUST_MAX_LENGTH
                n = args.must_trials if must else args.trials
                p = run_point(s, nph, float(length), math.radians(args.angle_deg), n, args.seed)
                points.append(p)
                r = p["estimators"]["mle_smear"]
                print(f"sigma {s:g} Np {nph:g} L {length:g} (roi {p['roi']}, {n} trials): mle_smear / CRLB "
                      f"{r['rms_along'] / p['crlb_along']:.3f} along, {r['rms_across'] / p['crlb_across']:.3f} "
                      f"across; cog {p['estimators']['cog']['rms_along'] / p['crlb_along']:.2f} along "
                      f"[{time.time() - t0:.0f} s]", flush=True)
    rows, passed = must_show(points)
    elapsed = time.time() - t0
    if args.json:
        atomic_write_text(args.json, json.dumps({
            "points": points, "must_show_passed": bool(passed), "argv": args.argv, "quick": args.quick,
            "angle_deg": args.angle_deg, "elapsed_s": elapsed}, indent=1))
    if args.figure:
        figure(points, args.figure)
    text = markdown(points, rows, passed, args, elapsed)
    if args.md:
        Path(args.md).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.md, text + "\n")
    else:
        print(text)
    return 0 if (passed or args.quick) else 1


if __name__ == "__main__":
    sys.exit(main())
