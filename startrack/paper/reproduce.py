"""Reproduction of the paper's Tables 1-2 and Figs. 3-7 (private; see ``startrack study reproduce``).

Each target runs one or more resumable studies into sub-folders of the
output folder and writes CSV files, PNG plots and ``report.md`` with the
paper's numbers beside ours and pass/fail checks of the issue's targets.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from startrack.errors import StudyError
from startrack.paper import figures as P
from startrack.study.core import StudyConfig, find_minima, grid, run_study, simulate_errors
from startrack.table import Table, atomic_write_text

# ---------------------------------------------------------------------------
# estimators as the paper configures them

COG = {"name": "cog", "label": "cog"}
COG_LUT = {"name": "cog_lut", "label": "cog_lut"}
COG_LIN = {"name": "cog_linear", "label": "cog_linear"}
THR3 = {"name": "cog_threshold", "settings": {"n_sigma": 3.0}, "label": "thr3"}
THR4 = {"name": "cog_threshold", "settings": {"n_sigma": 4.0}, "label": "thr4"}
IW_PIX = {"name": "iwcog", "settings": {"weight": "pixel"}, "label": "iwcog_pix"}
IW_GAUSS = {"name": "iwcog", "settings": {"weight": "gauss"}, "label": "iwcog_gauss"}
IW_BROAD = {"name": "iwcog", "settings": {"weight": "pixel", "sigma_w": "=sqrt(2)*sigma_psf"}, "label": "iwcog_broad"}
GR = {"name": "gauss_regression", "label": "gauss_regression"}
LSQ = {"name": "lsq", "label": "lsq"}
MLE = {"name": "mle", "settings": {"background": 0.0}, "label": "mle"}
ILSQF = {"name": "ilsqf", "label": "ilsqf"}

NP_SWEEP = [500.0, 1000.0, 2000.0, 5000.0, 10000.0, 20000.0, 50000.0]

#: Table 2 of the paper: (Np, roi) -> label -> (sigma_n, sigma_psf)
PAPER_TABLE2 = {
    (1000, 3): {"cog": (0.074, 0.48), "cog_lut": (0.066, 0.60), "iwcog_pix": (0.081, 0.69), "thr3": (0.072, 0.53)},
    (1000, 5): {"cog": (0.091, 0.97), "cog_lut": (0.092, 1.01), "iwcog_pix": (0.064, 0.75), "thr3": (0.076, 0.53)},
    (1000, 7): {"cog": (0.120, 1.37), "cog_lut": (0.126, 1.37), "iwcog_pix": (0.064, 0.78), "thr3": (0.081, 0.51)},
    (10000, 3): {"cog": (0.028, 0.44), "cog_lut": (0.013, 0.55), "iwcog_pix": (0.049, 0.71), "thr3": (0.026, 0.44)},
    (10000, 5): {"cog": (0.015, 0.71), "cog_lut": (0.014, 0.93), "iwcog_pix": (0.015, 0.88), "thr3": (0.015, 0.58)},
    (10000, 7): {"cog": (0.017, 1.08), "cog_lut": (0.016, 1.40), "iwcog_pix": (0.015, 0.98), "thr3": (0.015, 0.58)},
}
PAPER_CRLB = {1000: (0.055, 0.49), 10000: (0.013, 0.69)}
TABLE2_TOL = {"cog": 0.002, "cog_lut": 0.002, "iwcog_pix": 0.004, "thr3": 0.004}
TABLE2_NAMES = {"cog": "CoG", "cog_lut": "CoG Corr.", "iwcog_pix": "IWCoG", "thr3": "Thr. CoG", "mle": "mle", "lsq": "lsq"}

#: Table 1 of the paper (Matlab, 7x7): label -> relative execution time
PAPER_TABLE1 = [("cog", "CoG", 1.0), ("cog_linear", "linear correction", 1.0), ("cog_lut", "full correction", 3.4),
                ("iwcog_pix", "IWCoG", 13.7), ("thr3", "thresholded CoG", 2.5),
                ("gauss_regression", "2-D Gaussian regression", 16.8), ("ilsqf", "ILSQF", 2595.0)]


def reproduce(target: str, out_dir, *, quick: bool = False, n_trials=None, scheduler: str = "local",
              address=None, n_workers=None, progress: bool = False) -> dict:
    """Run one reproduction target; return ``{"report", "files", "checks", "wall_s"}``.

    Parameters
    ----------
    target : {"table2", "table1", "fig3", "fig4", "fig5", "fig6", "fig7"}
    out_dir : path
        Output folder; each study goes to a sub-folder and resumes there.
    quick : bool
        Coarse grids and few trials (runs in under a minute); the checks are
        then indicative only.
    n_trials : int, optional
        Override the trials per cell of every study of the target.
    """
    funcs = {"table2": _table2, "table1": _table1, "fig3": _fig3, "fig4": _fig4, "fig5": _fig5,
             "fig6": _fig6, "fig7": _fig7}
    if target not in funcs:
        raise StudyError(f"`target` must be one of {sorted(funcs)}, got {target!r}")
    if n_trials is not None and (not isinstance(n_trials, (int, np.integer)) or n_trials <= 0):
        raise StudyError(f"`n_trials` must be an integer > 0, got {n_trials!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ctx = _Ctx(out, quick, n_trials, dict(scheduler=scheduler, address=address, n_workers=n_workers, progress=progress))
    lines, checks = funcs[target](ctx)
    wall = time.perf_counter() - t0
    head = [f"# Reproduction: {target}{' (quick)' if quick else ''}", "",
            f"Wall time {wall:.1f} s (scheduler {scheduler}). Files: " + ", ".join(sorted(ctx.files)), ""]
    if checks:
        head += ["## Checks", ""] + [f"- {'PASS' if c['pass'] else 'FAIL'} **{k}**: {c['detail']}" for k, c in checks.items()] + [""]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(head + lines) + "\n")
    summary = {"target": target, "quick": quick, "report": str(report), "files": sorted(ctx.files),
               "checks": checks, "wall_s": wall, "study_wall_s": ctx.study_wall}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, default=float) + "\n")
    return summary


class _Ctx:
    def __init__(self, out, quick, n_trials, run_kw):
        self.out, self.quick, self.n_trials, self.run_kw = out, quick, n_trials, run_kw
        self.files = []
        self.study_wall = {}

    def trials(self, full, quick):
        return self.n_trials or (quick if self.quick else full)

    def study(self, name, **cfg):
        c = StudyConfig(**cfg)
        res = run_study(c, self.out / name, **self.run_kw)
        self.study_wall[name] = res.wall_s
        if not res.complete:  # pragma: no cover - only with max_tasks
            raise StudyError(f"study {name!r} did not complete")
        self.files.append(f"{name}/results.csv")
        return res.table

    def csv(self, name, table):
        table.to_csv(self.out / name)
        self.files.append(name)

    def png(self, name, fig):
        P.save(fig, self.out / name)
        self.files.append(name)


def _se(v):
    """A standard error with two significant digits."""
    return "nan" if not np.isfinite(v) else f"{v:.2g}"


def _fmt(v, nd=3):
    return "nan" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


# ---------------------------------------------------------------------------
# Table 2

def table2_configs(quick: bool, n_trials=None):
    """The studies of Table 2: (name, config kwargs)."""
    main = dict(scenario="acquisition", n_photons=[1000.0, 10000.0], roi=[3, 5, 7], read_noise_e=[10.0], seed=2026,
                sigma_psf=grid(0.3, 1.5, 0.1) if quick else grid(0.2, 1.5, 0.01),
                estimators=[COG, COG_LUT, IW_PIX, THR3],
                n_trials=n_trials or (2000 if quick else 80000), block_size=1000 if quick else 10000)
    fit = dict(main, estimators=[MLE, LSQ], n_trials=n_trials or (500 if quick else 20000),
               block_size=500 if quick else 10000)
    return [("table2_study", main), ("table2_fit_study", fit)]


def _table2(ctx):
    tabs = [ctx.study(name, **cfg) for name, cfg in table2_configs(ctx.quick, ctx.n_trials)]
    minima = [find_minima(t) for t in tabs]
    mins = _concat(minima)
    ctx.csv("table2_minima.csv", mins)

    def get(lab, nph, roi):
        sel = (mins["estimator"] == lab) & (mins["n_photons"] == nph) & (mins["roi"] == roi)
        if not sel.any():
            return None
        i = np.flatnonzero(sel)[0]
        return {c: mins[c][i] for c in mins.colnames}

    checks = {}
    lines = ["## Table 2: minimum normalised error sigma_n,x (at sigma_psf), acquisition scenario", "",
             "Paper value | ours (raw grid minimum +- Monte Carlo SE, at sigma_psf; refined parabolic vertex in "
             "brackets). mle and lsq: 2e4 trials per cell (a separate study).", ""]
    worst = dict.fromkeys(TABLE2_TOL, 0.0)
    for nph in (1000, 10000):
        cr = get("CRLB", float(nph), 0)
        pc = PAPER_CRLB[nph]
        lines.append(f"**Np = {nph}**, CRLB: paper {pc[0]:.3f} ({pc[1]:.2f}), ours "
                     f"{_fmt(cr['sigma_n_min'] if cr else np.nan)} ({_fmt(cr['sigma_at_min'] if cr else np.nan, 2)})")
        lines.append("")
        hdr = "| ROI | " + " | ".join(f"{TABLE2_NAMES[k]} paper | ours" for k in TABLE2_TOL) + " | mle | lsq |"
        lines += [hdr, "|" + "---|" * (2 + 2 * len(TABLE2_TOL) + 1)]
        for roi in (3, 5, 7):
            cells = [f"{roi}x{roi}"]
            for lab, tol in TABLE2_TOL.items():
                pv, ps = PAPER_TABLE2[(nph, roi)][lab]
                m = get(lab, float(nph), roi)
                if m is None or not np.isfinite(m["sigma_n_min"]):
                    cells += [f"{pv:.3f} ({ps:.2f})", "n/a"]
                    continue
                d = m["sigma_n_min"] - pv
                worst[lab] = max(worst[lab], abs(d))
                cells += [f"{pv:.3f} ({ps:.2f})",
                          f"{m['sigma_n_min']:.4f}+-{_se(m['sigma_n_min_se'])} ({m['sigma_at_min']:.2f}) "
                          f"[{_fmt(m['sigma_at_min_fit'], 2)}]"]
            for lab in ("mle", "lsq"):
                m = get(lab, float(nph), roi)
                cells.append("n/a" if m is None else f"{_fmt(m['sigma_n_min'], 4)} ({_fmt(m['sigma_at_min'], 2)})")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    for lab, tol in TABLE2_TOL.items():
        checks[f"table2 {TABLE2_NAMES[lab]} within {tol}"] = {
            "pass": bool(worst[lab] <= tol), "detail": f"largest |ours - paper| = {worst[lab]:.4f}"}
    # plots: sigma_n vs sigma for each (Np, roi)
    plt = P._plt()
    fig, axes = plt.subplots(2, 3, figsize=(11, 6), sharex=True)
    labs = [e["label"] for e in (COG, COG_LUT, IW_PIX, THR3)]
    for r, nph in enumerate((1000.0, 10000.0)):
        for c, roi in enumerate((3, 5, 7)):
            ax = axes[r, c]
            t = tabs[0]
            mask = (t["n_photons"] == nph) & (t["roi"] == roi)
            P.curves(ax, t, "sigma_psf", "sigma_n", labs, mask=mask, lines=True)
            P.curves(ax, tabs[1], "sigma_psf", "sigma_n", ["mle", "lsq"],
                     mask=(tabs[1]["n_photons"] == nph) & (tabs[1]["roi"] == roi), lines=True)
            sel = mask & (t["estimator"] == "cog")
            o = np.argsort(t["sigma_psf"][sel])
            ax.plot(t["sigma_psf"][sel][o], t["crlb_n"][sel][o], "k:", label="CRLB")
            for lab in labs:
                pv, ps = PAPER_TABLE2[(int(nph), roi)][lab]
                ax.plot([ps], [pv], marker="*", color=P._style(lab)[0], ms=9, ls="none")
            ax.set_ylim(0, 0.25 if nph == 1000 else 0.08)
            ax.set_title(f"Np={int(nph)}, {roi}x{roi} (stars: paper minima)", fontsize=8)
            if r == 1:
                ax.set_xlabel(r"$\sigma_g$ (px)")
            if c == 0:
                ax.set_ylabel(r"$\sigma_{n,x}$")
    axes[0, 0].legend(fontsize=6)
    ctx.png("table2_curves.png", fig)
    return lines, checks


def _concat(tables):
    cols = tables[0].colnames
    return Table({c: np.concatenate([t[c] for t in tables]) for c in cols})


# ---------------------------------------------------------------------------
# Table 1

def _table1(ctx):
    from startrack.study import engine as E

    n_batch = 500 if ctx.quick else 4000
    n_single = 30 if ctx.quick else 200
    reps = 3 if ctx.quick else 7
    rng = E.block_rng(7, (0.85, 1000.0, 10.0), 0)
    rois = []
    for s in (0.6, 0.85, 1.0):  # "different values of sigma_g" (paper Sec. 5.2)
        img, u, v, dx, dy = E.render_block("acquisition", s, 1000.0, 10.0, 7, 3, n_batch // 3 + 1, rng)
        rois.append((s, E.extract_rois(img, dx, dy, 7)))
    specs = [COG, COG_LIN, COG_LUT, IW_PIX, THR3, GR, ILSQF, LSQ, MLE]
    paper = {lab: (name, v) for lab, name, v in PAPER_TABLE1}
    rows = {c: [] for c in ("estimator", "paper_name", "paper_ratio", "batch_us_per_roi", "batch_ratio",
                            "single_us_per_roi", "single_ratio")}
    times = {}
    for spec in specs:
        tb, ts = [], []
        ok = True
        for s, r in rois:
            cell = {"sigma_psf": s, "n_photons": 1000.0, "roi": 7, "read_noise_e": 10.0}
            est, reason = E.build_estimator(spec["name"], spec.get("settings", {}), cell)
            if est is None:
                ok = False
                break
            est(r[:2])  # warm up (LUT build, caches)
            nb = min(len(r), 10 if ctx.quick else 60) if spec["label"] == "ilsqf" else len(r)
            tb.append(_median_time(lambda: est(r[:nb]), reps) / nb)
            ns = min(n_single, 5 if ctx.quick else 20) if spec["label"] == "ilsqf" else n_single
            one = [r[i : i + 1] for i in range(ns)]
            ts.append(_median_time(lambda: [est(x) for x in one], reps) / ns)
        if not ok:
            continue
        times[spec["label"]] = (float(np.mean(tb)), float(np.mean(ts)))
    base = times.get("cog")
    for spec in specs:
        lab = spec["label"]
        if lab not in times:
            continue
        pn, pv = paper.get(lab, ("", float("nan")))
        rows["estimator"].append(lab)
        rows["paper_name"].append(pn or "-")
        rows["paper_ratio"].append(pv)
        rows["batch_us_per_roi"].append(times[lab][0] * 1e6)
        rows["batch_ratio"].append(times[lab][0] / base[0])
        rows["single_us_per_roi"].append(times[lab][1] * 1e6)
        rows["single_ratio"].append(times[lab][1] / base[1])
    t = Table(rows)
    ctx.csv("table1_speed.csv", t)
    lines = ["## Table 1: relative execution time, 7x7 ROIs", "",
             f"Medians of {reps} repeats; batch: {n_batch // 3 + 1} ROIs per call, vectorised; single: one ROI per "
             "call (closer to the paper's per-ROI Matlab loop). Ratios relative to cog.", "",
             "| estimator | paper | ratio (paper) | batch us/ROI | batch ratio | single us/ROI | single ratio |",
             "|---|---|---|---|---|---|---|"]
    for i in range(len(t)):
        lines.append(f"| {t['estimator'][i]} | {t['paper_name'][i]} | {_fmt(t['paper_ratio'][i], 1)} | "
                     f"{t['batch_us_per_roi'][i]:.2f} | {t['batch_ratio'][i]:.1f} | {t['single_us_per_roi'][i]:.1f} | "
                     f"{t['single_ratio'][i]:.1f} |")
    return lines, {}


def _median_time(f, reps):
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


# ---------------------------------------------------------------------------
# Figs. 3-5 (tracking, analytic comparison)

def _fig4_table(ctx):
    return ctx.study("fig4_study", scenario="tracking", sigma_psf=[0.6, 0.85], n_photons=NP_SWEEP, roi=[3],
                     estimators=[COG, COG_LIN, COG_LUT], n_trials=ctx.trials(20000, 4000), block_size=4000, seed=4)


def _theory_check(t, labels, min_np, tol):
    worst, where = 0.0, ""
    for lab in labels:
        sel = (t["estimator"] == lab) & (t["n_photons"] >= min_np)
        r = t["rms_x"][sel] / t["theory_error"][sel] - 1
        if len(r):
            j = int(np.argmax(np.abs(r)))
            if abs(r[j]) > worst:
                worst = abs(r[j])
                where = f"{lab} at Np={t['n_photons'][sel][j]:.0f}, sigma={t['sigma_psf'][sel][j]}"
    return {"pass": bool(worst <= tol), "detail": f"largest |MC/theory - 1| = {100 * worst:.2f}% ({where})"}


def _fig4(ctx):
    t = _fig4_table(ctx)
    ctx.csv("fig4.csv", t)
    plt = P._plt()
    fig, ax = plt.subplots(figsize=(5, 3.8))
    for s, col in ((0.85, "tab:blue"), (0.6, "tab:red")):
        for lab, m in (("cog", "x"), ("cog_linear", "+"), ("cog_lut", "o")):
            sel = (t["estimator"] == lab) & (t["sigma_psf"] == s)
            ax.loglog(t["n_photons"][sel], t["rms_x"][sel], marker=m, ls="none", color=col, mfc="none",
                      label=f"{lab} MC, sg={s}")
            ax.loglog(t["n_photons"][sel], t["theory_error"][sel], "-", color=col, lw=0.8)
        sel = (t["estimator"] == "cog") & (t["sigma_psf"] == s)
        ax.loglog(t["n_photons"][sel], t["crlb"][sel], "k--", lw=0.8)
    ax.set_xlabel(r"$N_p$ (e$^-$)")
    ax.set_ylabel(r"centroid error $\sigma_x$ (px)")
    ax.set_title("Fig. 4: 3x3, MC (markers) vs Eqs. 38/43/40 (lines), CRLB dashed", fontsize=8)
    ax.legend(fontsize=5, ncol=2)
    ctx.png("fig4.png", fig)
    lines = ["## Fig. 4: 3x3 ROI, tracking, MC against Eqs. 38 (cog), 43 (cog_linear), 40 (cog_lut)", "",
             "| sigma | Np | estimator | MC rms_x +- SE | theory | MC/theory - 1 | CRLB |", "|---|---|---|---|---|---|---|"]
    for i in range(len(t)):
        lines.append(f"| {t['sigma_psf'][i]} | {t['n_photons'][i]:.0f} | {t['estimator'][i]} | "
                     f"{t['rms_x'][i]:.5f}+-{t['rms_x_se'][i]:.5f} | {t['theory_error'][i]:.5f} | "
                     f"{100 * (t['rms_x'][i] / t['theory_error'][i] - 1):+.2f}% | {t['crlb'][i]:.5f} |")
    checks = {"fig4 MC vs Eqs. 38/40/43 within 3% at Np >= 1e4": _theory_check(t, ["cog", "cog_linear", "cog_lut"], 1e4, 0.03)}
    return lines, checks


def _fig5(ctx):
    from startrack import theory

    ta = _fig4_table(ctx)
    sig = grid(0.45, 1.5, 0.15) if ctx.quick else grid(0.45, 1.5, 0.05)
    tb = ctx.study("fig5b_study", scenario="tracking", sigma_psf=sig, n_photons=[1e4], roi=[3],
                   estimators=[COG, COG_LUT], n_trials=ctx.trials(20000, 4000), block_size=4000, seed=5)
    ctx.csv("fig5b.csv", tb)
    plt = P._plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    npg = np.geomspace(500, 5e4, 40)
    sgg = np.linspace(0.45, 1.5, 60)
    for ax, xs, kw, t, xname in ((axes[0], npg, "np", ta, "n_photons"), (axes[1], sgg, "sg", tb, "sigma_psf")):
        nph = xs if kw == "np" else np.full_like(xs, 1e4)
        sg = np.full_like(xs, 0.6) if kw == "np" else xs
        spix = np.array([theory.sigma_pix(a, b, 3, 10.0) for a, b in zip(nph, sg)])
        sph = np.array([theory.sigma_phot(a, b, 3) for a, b in zip(nph, sg)])
        ssys = np.array([theory.sigma_sys(b, 3) for b in sg])
        fb = np.sqrt(np.array([theory.f_broad(b, 3) for b in sg]))
        tot = np.sqrt(spix ** 2 + sph ** 2 + ssys ** 2)
        ax.plot(xs, spix, "b-", label="pixel noise")
        ax.plot(xs, sph, "r-", label="photon noise")
        ax.plot(xs, ssys, "g-", label="systematic")
        ax.plot(xs, tot, "k-", label="total CoG")
        ax.plot(xs, fb * spix, "b--", label="pixel, corrected")
        ax.plot(xs, fb * sph, "r--", label="photon, corrected")
        ax.plot(xs, fb * np.sqrt(spix ** 2 + sph ** 2), "k--", label="total corrected")
        cr = np.array([theory.crlb(a, b, 10.0) for a, b in zip(nph, sg)])
        ax.plot(xs, cr, "k:", label="CRLB")
        sel = t["sigma_psf"] == 0.6 if kw == "np" else np.ones(len(t), bool)
        for lab, m in (("cog", "x"), ("cog_lut", "o")):
            s2 = sel & (t["estimator"] == lab)
            ax.plot(t[xname][s2], t["rms_x"][s2], "k" + m, mfc="none", ms=5, label=f"{lab} MC")
        ax.set_yscale("log")
        if kw == "np":
            ax.set_xscale("log")
            ax.set_xlabel(r"$N_p$")
            ax.set_title("Fig. 5a: 3x3, sg=0.6", fontsize=8)
        else:
            ax.set_xlabel(r"$\sigma_g$ (px)")
            ax.set_title("Fig. 5b: 3x3, Np=1e4", fontsize=8)
        ax.set_ylabel(r"$\sigma_x$ (px)")
    axes[0].legend(fontsize=6, ncol=2)
    ctx.png("fig5.png", fig)
    lines = ["## Fig. 5: error contributions (3x3), theory lines with MC totals", "",
             "| sigma | Np=1e4 estimator | MC rms_x +- SE | theory | MC/theory - 1 |", "|---|---|---|---|---|"]
    for i in range(len(tb)):
        lines.append(f"| {tb['sigma_psf'][i]:.2f} | {tb['estimator'][i]} | {tb['rms_x'][i]:.5f}+-{tb['rms_x_se'][i]:.5f} | "
                     f"{tb['theory_error'][i]:.5f} | {100 * (tb['rms_x'][i] / tb['theory_error'][i] - 1):+.2f}% |")
    checks = {"fig5b MC totals vs theory within 3% (Np=1e4)": _theory_check(tb, ["cog", "cog_lut"], 1e4, 0.03),
              "fig5a MC totals vs theory within 3% at Np >= 1e4 (sg=0.6)":
                  _theory_check(ta[ta["sigma_psf"] == 0.6], ["cog", "cog_lut"], 1e4, 0.03)}
    return lines, checks


def _fig3(ctx):
    from startrack import theory

    ta = ctx.study("fig3a_study", scenario="tracking", sigma_psf=[0.85], n_photons=NP_SWEEP, roi=[3, 5, 7, 9],
                   estimators=[COG, COG_LUT, COG_LIN], n_trials=ctx.trials(20000, 4000), block_size=4000, seed=3)
    ctx.csv("fig3a.csv", ta)
    plt = P._plt()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ax = axes[0]
    cols = {3: "tab:blue", 5: "tab:red", 7: "tab:green", 9: "black"}
    for roi, col in cols.items():
        for lab, m in (("cog", "x"), ("cog_lut", "o"), ("cog_linear", "+")):
            sel = (ta["estimator"] == lab) & (ta["roi"] == roi)
            ax.loglog(ta["n_photons"][sel], ta["rms_x"][sel], marker=m, color=col, mfc="none", ls="-", lw=0.5,
                      label=f"{roi}x{roi} {lab}" if lab == "cog" or roi == 3 else None)
    sel = (ta["estimator"] == "cog") & (ta["roi"] == 3)
    ax.loglog(ta["n_photons"][sel], ta["crlb"][sel], "k--", label="CRLB")
    ax.set_xlabel(r"$N_p$")
    ax.set_ylabel(r"$\sigma_x$ (px)")
    ax.set_title("Fig. 3a: sg=0.85, tracking", fontsize=8)
    ax.legend(fontsize=5, ncol=2)
    n_pdf = ctx.trials(200000, 20000)
    checks = {}
    lines = ["## Fig. 3: sigma_psf = 0.85, tracking", "", "### (a) error against Np", "",
             "| ROI | Np | cog | cog_lut | cog_linear | CRLB |", "|---|---|---|---|---|---|"]
    for roi in cols:
        for nph in NP_SWEEP:
            vals = []
            for lab in ("cog", "cog_lut", "cog_linear"):
                sel = (ta["estimator"] == lab) & (ta["roi"] == roi) & (ta["n_photons"] == nph)
                vals.append(ta["rms_x"][sel][0])
            cr = ta["crlb"][(ta["roi"] == roi) & (ta["n_photons"] == nph)][0]
            lines.append(f"| {roi} | {nph:.0f} | " + " | ".join(f"{v:.4f}" for v in vals) + f" | {cr:.4f} |")
    c3 = ta["rms_x"][(ta["estimator"] == "cog") & (ta["roi"] == 3)]
    checks["fig3a 3x3 CoG error near 0.1 px for all Np (Sec. 3.2; taken as 0.1 +- 0.03)"] = {
        "pass": bool(np.all(np.abs(c3 - 0.1) < 0.03)), "detail": f"range {c3.min():.4f} .. {c3.max():.4f} px"}
    lines += ["", "### (b, c) PDF of the x error, 3x3", ""]
    ysys = np.linspace(-0.3, 0.3, 601)
    pdf = theory.systematic_error_pdf(ysys, 0.85, 3)
    for ax, nph, tag in ((axes[1], 900.0, "b"), (axes[2], 1.2e4, "c")):
        e = simulate_errors("tracking", 0.85, nph, 3, [COG, COG_LUT], n_trials=n_pdf, seed=33)
        bins = np.linspace(-0.3, 0.3, 121)
        ax.hist(e["cog"], bins=bins, density=True, histtype="step", color="tab:blue", label="CoG MC")
        ax.hist(e["cog_lut"], bins=bins, density=True, histtype="step", color="tab:red", label="CoG corr. MC")
        ax.plot(ysys, pdf, "k--", label="Eq. 26 (systematic)")
        ax.set_xlabel("x error (px)")
        ax.set_ylabel("PDF")
        ax.set_title(f"Fig. 3{tag}: Np={nph:.0f}, 3x3, sg=0.85", fontsize=8)
        ax.legend(fontsize=6)
        rms_c = float(np.sqrt(np.nanmean(e["cog"] ** 2)))
        lines.append(f"- Np = {nph:.0f}: CoG rms {rms_c:.4f} px, corrected {float(np.sqrt(np.nanmean(e['cog_lut'] ** 2))):.4f} px, "
                     f"sigma_sys (Eq. 25) {theory.sigma_sys(0.85, 3):.4f} px; uniform approximation [F_cut/2, -F_cut/2] = "
                     f"+-{abs(theory.f_cut(0.85, 3)) / 2:.3f} px")
    ssys = theory.sigma_sys(0.85, 3)
    e = simulate_errors("tracking", 0.85, 1.2e4, 3, [COG], n_trials=n_pdf, seed=33)
    rc = float(np.sqrt(np.nanmean(e["cog"] ** 2)))
    checks["fig3c CoG error at Np=1.2e4 dominated by systematic error (rms within 5% of Eq. 25)"] = {
        "pass": bool(abs(rc / ssys - 1) < 0.05), "detail": f"MC {rc:.4f} vs sigma_sys {ssys:.4f} px"}
    ctx.png("fig3.png", fig)
    return lines, checks


# ---------------------------------------------------------------------------
# Fig. 6

def _fig6(ctx):
    sig = grid(0.3, 1.5, 0.1) if ctx.quick else grid(0.2, 1.5, 0.02)
    n = ctx.trials(40000, 1000)
    ests = [COG, COG_LUT, COG_LIN, THR3, THR4, IW_GAUSS, IW_PIX, GR]
    acq = ctx.study("fig6_acq_study", scenario="acquisition", sigma_psf=sig, n_photons=[1000.0, 10000.0], roi=[7],
                    estimators=ests, n_trials=n, block_size=min(n, 10000), seed=6)
    fit = ctx.study("fig6_fit_study", scenario="acquisition", sigma_psf=grid(0.3, 1.5, 0.1 if ctx.quick else 0.05),
                    n_photons=[1000.0, 10000.0], roi=[7], estimators=[LSQ, MLE], n_trials=ctx.trials(10000, 300),
                    block_size=min(ctx.trials(10000, 300), 5000), seed=6)
    trk = ctx.study("fig6_trk_study", scenario="tracking", sigma_psf=sig, n_photons=[1000.0], roi=[7],
                    estimators=[COG, IW_PIX], n_trials=n, block_size=min(n, 10000), seed=6)
    ctx.csv("fig6_acquisition.csv", acq)
    ctx.csv("fig6_fit.csv", fit)
    ctx.csv("fig6_tracking.csv", trk)
    plt = P._plt()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    labs = [e["label"] for e in ests]
    for ax, nph, tag, yl in ((axes[0, 0], 1000.0, "a", (0, 0.3)), (axes[0, 1], 10000.0, "b", (0, 0.08))):
        m = acq["n_photons"] == nph
        P.curves(ax, acq, "sigma_psf", "sigma_n", labs, mask=m)
        P.curves(ax, fit, "sigma_psf", "sigma_n", ["lsq", "mle"], mask=fit["n_photons"] == nph, lines=True)
        sel = m & (acq["estimator"] == "cog")
        ax.plot(acq["sigma_psf"][sel], acq["crlb_n"][sel], "k:", label="CRLB")
        ax.set_ylim(*yl)
        ax.set_xlabel(r"$\sigma_g$ (px)")
        ax.set_ylabel(r"$\sigma_{n,x}$")
        ax.set_title(f"Fig. 6{tag}: Np={nph:.0f}, 7x7, acquisition", fontsize=8)
        ax.legend(fontsize=5, ncol=2)
    ax = axes[1, 0]
    m = acq["n_photons"] == 1000.0
    for lab, col in (("cog", "tab:blue"), ("iwcog_pix", "tab:red")):
        sa = m & (acq["estimator"] == lab)
        st = trk["estimator"] == lab
        ax.plot(acq["sigma_psf"][sa], acq["sigma_n"][sa], "-", color=col, label=f"{lab} acquisition")
        ax.plot(trk["sigma_psf"][st], trk["sigma_n"][st], "--", color=col, label=f"{lab} tracking")
    sel = m & (acq["estimator"] == "cog")
    ax.plot(acq["sigma_psf"][sel], acq["crlb_n"][sel], "k:", label="CRLB")
    ax.set_ylim(0, 0.3)
    ax.set_xlabel(r"$\sigma_g$ (px)")
    ax.set_ylabel(r"$\sigma_{n,x}$")
    ax.set_title("Fig. 6c: Np=1e3, 7x7, with (solid) and without (dashed) maximum search", fontsize=8)
    ax.legend(fontsize=6)
    ax = axes[1, 1]
    sel = m & (acq["estimator"] == "cog")
    for c, col, lab in (("frac_offset_1", "tab:blue", "1 px"), ("frac_offset_2", "tab:red", "2 px"),
                        ("frac_offset_gt2", "black", "> 2 px")):
        ax.plot(acq["sigma_psf"][sel], 100 * acq[c][sel], color=col, label=lab)
    ax.set_xlabel(r"$\sigma_g$ (px)")
    ax.set_ylabel("ROI offsets (%)")
    ax.set_title("Fig. 6d: Np=1e3", fontsize=8)
    ax.legend(fontsize=7)
    ctx.png("fig6.png", fig)

    # checks
    s = acq["sigma_psf"][sel]
    f2 = acq["frac_offset_2"][sel]
    first2 = float(s[np.argmax(f2 > 1e-3)]) if np.any(f2 > 1e-3) else float("nan")
    checks = {"fig6d 2-px ROI offsets (> 0.1%) first appear near sigma 1.4":
              {"pass": bool(1.3 <= first2 <= 1.5), "detail": f"first sigma with > 0.1% 2-px offsets: {first2}"}}
    sa = m & (acq["estimator"] == "cog")
    st = trk["estimator"] == "cog"
    ya, ea = acq["sigma_n"][sa], acq["sigma_n_se"][sa]
    yt, et = trk["sigma_n"][st], trk["sigma_n_se"][st]
    sep = (ya - yt) > np.maximum(3 * np.hypot(ea, et), 0.02 * yt)
    # first sigma from which the curves stay separated
    idx = np.flatnonzero(~sep)
    start = idx[-1] + 1 if len(idx) else 0
    sep_at = float(trk["sigma_psf"][st][start]) if start < len(yt) else float("nan")
    checks["fig6c acquisition and tracking CoG separate above ~1.3"] = {
        "pass": bool(1.2 <= sep_at <= 1.5),
        "detail": f"separated (> 3 SE and > 2%) from sigma = {sep_at} on"}
    lines = ["## Fig. 6: 7x7 ROI", "", "| sigma | cog acq. sigma_n | cog track. | iwcog acq. | iwcog track. | "
             "offsets 1 px | 2 px | > 2 px |", "|---|---|---|---|---|---|---|---|"]
    si = m & (acq["estimator"] == "iwcog_pix")
    ti = trk["estimator"] == "iwcog_pix"
    for j in range(len(ya)):
        if not ctx.quick and j % 5:
            continue
        lines.append(f"| {s[j]:.2f} | {ya[j]:.4f} | {yt[j]:.4f} | {acq['sigma_n'][si][j]:.4f} | {trk['sigma_n'][ti][j]:.4f} | "
                     f"{100 * acq['frac_offset_1'][sel][j]:.2f}% | {100 * f2[j]:.3f}% | "
                     f"{100 * acq['frac_offset_gt2'][sel][j]:.3f}% |")
    return lines, checks


# ---------------------------------------------------------------------------
# Fig. 7

def fig7_groups(quick):
    """(roi, sigma_psf, estimators) per optimum configuration of the paper's Sec. 5.3."""
    g = [(5, 0.85, [COG, dict(COG_LIN, label="cog_linear_hi")]), (3, 0.6, [COG_LUT, COG_LIN]),
         (7, 0.85, [IW_PIX, IW_BROAD]), (5, 0.55, [THR3, THR4]), (7, 0.73, [GR]), (7, 0.6, [MLE, LSQ])]
    if not quick:
        g.append((7, 0.6, [ILSQF]))
    return g


def _fig7(ctx):
    from startrack import theory

    n = ctx.trials(20000, 1000)
    tabs = []
    for roi, s, ests in fig7_groups(ctx.quick):
        nt = n if ests[0]["label"] != "ilsqf" else min(n, 500)  # Nelder-Mead: ~50 ms per ROI
        name = f"fig7_{ests[0]['label']}_study"
        t = ctx.study(name, scenario="acquisition", sigma_psf=[s], n_photons=NP_SWEEP, roi=[roi], estimators=ests,
                      n_trials=nt, block_size=min(nt, 5000), seed=7)
        tabs.append(t)
    t = _concat(tabs)
    crn = np.array([theory.crlb(v, 0.6, 10.0) / 0.6 for v in t["n_photons"]])
    t["crlb_n_06"] = crn
    t["ratio"] = t["sigma_n"] / crn
    t["ratio_se"] = t["sigma_n_se"] / crn
    ctx.csv("fig7.csv", t)
    plt = P._plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for lab in dict.fromkeys(t["estimator"]):
        sel = t["estimator"] == lab
        c, m, ls = P._style(lab)
        ax.semilogx(t["n_photons"][sel], t["ratio"][sel], color=c, ls=ls, marker=m or None, ms=3,
                    label=f"{lab} ({t['roi'][sel][0]}, {t['sigma_psf'][sel][0]})")
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_xlabel(r"$N_p$")
    ax.set_ylabel(r"$\sigma_{n,x}$ / CRLB$_n$($\sigma_g$=0.6)")
    ax.set_title("Fig. 7: acquisition, estimators at their (ROI, sigma) optimum", fontsize=8)
    ax.legend(fontsize=6, ncol=2)
    ctx.png("fig7.png", fig)
    labs = list(dict.fromkeys(t["estimator"]))
    lines = ["## Fig. 7: sigma_n / CRLB_n(sigma=0.6) against Np", "",
             "| Np | " + " | ".join(f"{lab} ({t['roi'][t['estimator'] == lab][0]}, {t['sigma_psf'][t['estimator'] == lab][0]})" for lab in labs) + " |",
             "|---|" + "---|" * len(labs)]
    for nph in NP_SWEEP:
        cells = []
        for lab in labs:
            sel = (t["estimator"] == lab) & (t["n_photons"] == nph)
            cells.append(f"{t['ratio'][sel][0]:.3f}+-{t['ratio_se'][sel][0]:.3f}")
        lines.append(f"| {nph:.0f} | " + " | ".join(cells) + " |")
    sel = (t["estimator"] == "mle") & (t["n_photons"] >= 2000)
    worst = float(np.max(t["ratio"][sel])) if sel.any() else float("nan")
    checks = {"fig7 mle within 5% of the CRLB for Np >= 2000": {
        "pass": bool(worst <= 1.05), "detail": f"largest mle/CRLB at Np >= 2000: {worst:.3f}"}}
    return lines, checks
