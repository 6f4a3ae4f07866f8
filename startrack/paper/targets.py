"""The paper's reproduction targets: Tables 1-2 and Figs. 3-7 (``startrack study reproduce``).

Each target runs one or more resumable studies (:func:`startrack.study.run_study`)
into sub-folders of the output folder and writes CSV files, PNG plots
(:mod:`startrack.paper.figures`) and ``report.md`` with the paper's numbers
(:mod:`startrack.paper.published`) beside ours and pass/fail checks.
"""

from __future__ import annotations

__all__ = ["TARGETS", "reproduce", "table2_configs", "fig7_groups"]

import json
import time
from pathlib import Path

import numpy as np

from startrack.errors import StudyError
from startrack.paper import figures
from startrack.paper.published import (
    COG,
    COG_LIN,
    COG_LUT,
    GR,
    ILSQF,
    IW_BROAD,
    IW_GAUSS,
    IW_PIX,
    LSQ,
    MLE,
    NP_SWEEP,
    PAPER_CRLB,
    PAPER_TABLE1,
    PAPER_TABLE2,
    TABLE2_NAMES,
    TABLE2_TOL,
    THR3,
    THR4,
)
from startrack.study import StudyConfig, find_minima, grid, run_study, simulate_errors
from startrack.study.engine import block_rng, build_estimator, extract_rois, render_block
from startrack.table import Table, atomic_write_text
from startrack.theory import crlb, f_cut, sigma_sys

#: the targets of :func:`reproduce`, in the order ``scripts/reproduce_paper.py`` runs them
TARGETS = ("table2", "table1", "fig3", "fig4", "fig5", "fig6", "fig7")


def reproduce(target: str, out_dir, *, quick: bool = False, n_trials=None, scheduler: str = "local",
              address=None, n_workers=None, progress: bool = False) -> dict:
    """Run one reproduction target; return ``{"report", "files", "checks", "wall_s"}``.

    Parameters
    ----------
    target : {"table2", "table1", "fig3", "fig4", "fig5", "fig6", "fig7"}
        One of :data:`TARGETS`.
    out_dir : path
        Output folder; each study goes to a sub-folder and resumes there.
    quick : bool
        Coarse grids and few trials (runs in under a minute); the checks are
        then indicative only.
    n_trials : int, optional
        Override the trials per cell of every study of the target.
    scheduler, address, n_workers, progress
        Passed to :func:`startrack.study.run_study`.

    Returns
    -------
    dict
        ``target``, ``quick``, ``report`` (path of report.md), ``files``
        (written, relative to `out_dir`), ``checks`` (name -> ``{"pass",
        "detail"}``), ``wall_s`` and ``study_wall_s`` (per study), s. The same
        goes to ``summary.json``.

    Raises
    ------
    StudyError
        Unknown target, bad `n_trials`, or any error of the studies.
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
        head += ["## Checks", ""]
        head += [f"- {'PASS' if c['pass'] else 'FAIL'} **{k}**: {c['detail']}" for k, c in checks.items()] + [""]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(head + lines) + "\n")
    summary = {"target": target, "quick": quick, "report": str(report), "files": sorted(ctx.files),
               "checks": checks, "wall_s": wall, "study_wall_s": ctx.study_wall}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, default=float) + "\n")
    return summary


class _Ctx:
    """One run of a target: its output folder, trial counts and the files it writes."""

    def __init__(self, out, quick, n_trials, run_kw):
        self.out, self.quick, self.n_trials, self.run_kw = out, quick, n_trials, run_kw
        self.files = []
        self.study_wall = {}

    def trials(self, full, quick):
        """Trials per cell: the override, else `quick` or `full`."""
        return self.n_trials or (quick if self.quick else full)

    def study(self, name, **cfg):
        """Run (or resume) the study `name` in its sub-folder; return its results table."""
        c = StudyConfig(**cfg)
        res = run_study(c, self.out / name, **self.run_kw)
        self.study_wall[name] = res.wall_s
        self.files.append(f"{name}/results.csv")
        return res.table

    def csv(self, name, table):
        table.to_csv(self.out / name)
        self.files.append(name)

    def png(self, name, fig):
        figures.save(fig, self.out / name)
        self.files.append(name)


def _se(v):
    """A standard error with two significant digits."""
    return "nan" if not np.isfinite(v) else f"{v:.2g}"


def _fmt(v, nd=3):
    """`v` with `nd` decimals, "nan" for None or non-finite values."""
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
            for lab in TABLE2_TOL:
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
    fig = figures.table2_curves(tabs[0], tabs[1], [e["label"] for e in (COG, COG_LUT, IW_PIX, THR3)])
    ctx.png("table2_curves.png", fig)
    return lines, checks


def _concat(tables):
    cols = tables[0].colnames
    return Table({c: np.concatenate([t[c] for t in tables]) for c in cols})


# ---------------------------------------------------------------------------
# Table 1

def _table1(ctx):
    n_batch = 500 if ctx.quick else 4000
    n_single = 30 if ctx.quick else 200
    reps = 3 if ctx.quick else 7
    rng = block_rng(7, (0.85, 1000.0, 10.0), 0)
    rois = []
    for s in (0.6, 0.85, 1.0):  # "different values of sigma_g" (paper Sec. 5.2)
        img, u, v, dx, dy = render_block("acquisition", s, 1000.0, 10.0, 7, 3, n_batch // 3 + 1, rng)
        rois.append((s, extract_rois(img, dx, dy, 7)))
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
            est, reason = build_estimator(spec["name"], spec.get("settings", {}), cell)
            if est is None:
                ok = False
                break
            est(r[:2])  # warm up (LUT build, caches)
            nb = min(len(r), 10 if ctx.quick else 60) if spec["label"] == "ilsqf" else len(r)
            tb.append(_median_time(lambda est=est, r=r, nb=nb: est(r[:nb]), reps) / nb)
            ns = min(n_single, 5 if ctx.quick else 20) if spec["label"] == "ilsqf" else n_single
            one = [r[i : i + 1] for i in range(ns)]
            ts.append(_median_time(lambda est=est, one=one: [est(x) for x in one], reps) / ns)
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
    fig = figures.fig4(t)
    ctx.png("fig4.png", fig)
    lines = ["## Fig. 4: 3x3 ROI, tracking, MC against Eqs. 38 (cog), 43 (cog_linear), 40 (cog_lut)", "",
             "| sigma | Np | estimator | MC rms_x +- SE | theory | MC/theory - 1 | CRLB |",
             "|---|---|---|---|---|---|---|"]
    for i in range(len(t)):
        lines.append(f"| {t['sigma_psf'][i]} | {t['n_photons'][i]:.0f} | {t['estimator'][i]} | "
                     f"{t['rms_x'][i]:.5f}+-{t['rms_x_se'][i]:.5f} | {t['theory_error'][i]:.5f} | "
                     f"{100 * (t['rms_x'][i] / t['theory_error'][i] - 1):+.2f}% | {t['crlb'][i]:.5f} |")
    checks = {"fig4 MC vs Eqs. 38/40/43 within 3% at Np >= 1e4":
              _theory_check(t, ["cog", "cog_linear", "cog_lut"], 1e4, 0.03)}
    return lines, checks


def _fig5(ctx):
    ta = _fig4_table(ctx)
    sig = grid(0.45, 1.5, 0.15) if ctx.quick else grid(0.45, 1.5, 0.05)
    tb = ctx.study("fig5b_study", scenario="tracking", sigma_psf=sig, n_photons=[1e4], roi=[3],
                   estimators=[COG, COG_LUT], n_trials=ctx.trials(20000, 4000), block_size=4000, seed=5)
    ctx.csv("fig5b.csv", tb)
    fig = figures.fig5(ta, tb)
    ctx.png("fig5.png", fig)
    lines = ["## Fig. 5: error contributions (3x3), theory lines with MC totals", "",
             "| sigma | Np=1e4 estimator | MC rms_x +- SE | theory | MC/theory - 1 |", "|---|---|---|---|---|"]
    for i in range(len(tb)):
        lines.append(f"| {tb['sigma_psf'][i]:.2f} | {tb['estimator'][i]} | "
                     f"{tb['rms_x'][i]:.5f}+-{tb['rms_x_se'][i]:.5f} | "
                     f"{tb['theory_error'][i]:.5f} | {100 * (tb['rms_x'][i] / tb['theory_error'][i] - 1):+.2f}% |")
    checks = {"fig5b MC totals vs theory within 3% (Np=1e4)": _theory_check(tb, ["cog", "cog_lut"], 1e4, 0.03),
              "fig5a MC totals vs theory within 3% at Np >= 1e4 (sg=0.6)":
                  _theory_check(ta[ta["sigma_psf"] == 0.6], ["cog", "cog_lut"], 1e4, 0.03)}
    return lines, checks


def _fig3(ctx):
    ta = ctx.study("fig3a_study", scenario="tracking", sigma_psf=[0.85], n_photons=NP_SWEEP, roi=[3, 5, 7, 9],
                   estimators=[COG, COG_LUT, COG_LIN], n_trials=ctx.trials(20000, 4000), block_size=4000, seed=3)
    ctx.csv("fig3a.csv", ta)
    n_pdf = ctx.trials(200000, 20000)
    checks = {}
    lines = ["## Fig. 3: sigma_psf = 0.85, tracking", "", "### (a) error against Np", "",
             "| ROI | Np | cog | cog_lut | cog_linear | CRLB |", "|---|---|---|---|---|---|"]
    for roi in (3, 5, 7, 9):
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
    ssys = sigma_sys(0.85, 3)
    pdfs = {}
    for nph in (900.0, 1.2e4):
        e = pdfs[nph] = simulate_errors("tracking", 0.85, nph, 3, [COG, COG_LUT], n_trials=n_pdf, seed=33)
        rms_c = float(np.sqrt(np.nanmean(e["cog"] ** 2)))
        rms_l = float(np.sqrt(np.nanmean(e["cog_lut"] ** 2)))
        lines.append(f"- Np = {nph:.0f}: CoG rms {rms_c:.4f} px, corrected {rms_l:.4f} px, "
                     f"sigma_sys (Eq. 25) {ssys:.4f} px; uniform approximation [F_cut/2, -F_cut/2] = "
                     f"+-{abs(f_cut(0.85, 3)) / 2:.3f} px")
    # the same trials as the Fig. 3c panel (common random numbers: the CoG errors do not depend on the other estimators)
    rc = float(np.sqrt(np.nanmean(pdfs[1.2e4]["cog"] ** 2)))
    checks["fig3c CoG error at Np=1.2e4 dominated by systematic error (rms within 5% of Eq. 25)"] = {
        "pass": bool(abs(rc / ssys - 1) < 0.05), "detail": f"MC {rc:.4f} vs sigma_sys {ssys:.4f} px"}
    ctx.png("fig3.png", figures.fig3(ta, pdfs))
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
    ctx.png("fig6.png", figures.fig6(acq, fit, trk, [e["label"] for e in ests]))

    m = acq["n_photons"] == 1000.0
    sel = m & (acq["estimator"] == "cog")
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
        lines.append(f"| {s[j]:.2f} | {ya[j]:.4f} | {yt[j]:.4f} | {acq['sigma_n'][si][j]:.4f} | "
                     f"{trk['sigma_n'][ti][j]:.4f} | "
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
    n = ctx.trials(20000, 1000)
    tabs = []
    for roi, s, ests in fig7_groups(ctx.quick):
        nt = n if ests[0]["label"] != "ilsqf" else min(n, 500)  # Nelder-Mead: ~50 ms per ROI
        name = f"fig7_{ests[0]['label']}_study"
        t = ctx.study(name, scenario="acquisition", sigma_psf=[s], n_photons=NP_SWEEP, roi=[roi], estimators=ests,
                      n_trials=nt, block_size=min(nt, 5000), seed=7)
        tabs.append(t)
    t = _concat(tabs)
    crn = np.array([crlb(v, 0.6, 10.0) / 0.6 for v in t["n_photons"]])
    t["crlb_n_06"] = crn
    t["ratio"] = t["sigma_n"] / crn
    t["ratio_se"] = t["sigma_n_se"] / crn
    ctx.csv("fig7.csv", t)
    ctx.png("fig7.png", figures.fig7(t))
    labs = list(dict.fromkeys(t["estimator"]))
    lines = ["## Fig. 7: sigma_n / CRLB_n(sigma=0.6) against Np", "",
             "| Np | " + " | ".join(f"{lab} ({t['roi'][t['estimator'] == lab][0]}, "
                                    f"{t['sigma_psf'][t['estimator'] == lab][0]})" for lab in labs) + " |",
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
