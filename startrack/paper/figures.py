"""The figures of the reproduction, in the paper's axes (Table 2 curves, Figs. 3-7).

Each function takes the results tables of its target (:mod:`startrack.paper.targets`)
and returns a :class:`matplotlib.figure.Figure` (Agg canvas, no pyplot state);
:func:`save` writes it.
"""

from __future__ import annotations

__all__ = ["save", "table2_curves", "fig3", "fig4", "fig5", "fig6", "fig7"]

import numpy as np

from startrack.paper.published import PAPER_TABLE2
from startrack.plots import new_figure, save_figure
from startrack.theory import crlb, f_broad, sigma_phot, sigma_pix, sigma_sys, systematic_error_pdf

#: (colour, marker, linestyle) per estimator label, after the paper's legends
_STYLE = {
    "cog": ("tab:blue", "x", "-"),
    "cog_lut": ("tab:blue", "o", "--"),
    "cog_linear": ("tab:blue", "+", ":"),
    "cog_linear_hi": ("tab:blue", "+", "-."),
    "thr3": ("tab:red", "x", "-"),
    "thr4": ("tab:red", "o", "--"),
    "iwcog_gauss": ("tab:green", "x", "-"),
    "iwcog_pix": ("tab:green", "o", "-"),
    "iwcog_broad": ("tab:green", "o", "--"),
    "ilsqf": ("black", "", "-"),
    "lsq": ("0.4", "s", "-"),
    "gauss_regression": ("black", "", "--"),
    "mle": ("tab:purple", "d", "-"),
}


def _style(label):
    """(colour, marker, linestyle) of an estimator label (grey dots for other labels)."""
    return _STYLE.get(label, ("0.5", ".", "-"))


def _figure(figsize):
    return new_figure(figsize, layout=None)


def save(fig, path):
    """Lay out `fig` tightly and write it (PNG, 80 dpi)."""
    fig.tight_layout()
    save_figure(fig, path, dpi=80)


def _curves(ax, table, x, y, labels, *, mask=None, lines=False):
    """Plot `y` against `x` for each estimator label of `table` (rows selected by `mask`)."""
    for lab in labels:
        sel = table["estimator"] == lab
        if mask is not None:
            sel &= mask
        if not sel.any():
            continue
        xv = table[x][sel].astype(float)
        order = np.argsort(xv)
        yv = table[y][sel].astype(float)[order]
        c, m, ls = _style(lab)
        if lines or not m:
            ax.plot(xv[order], yv, color=c, ls=ls, label=lab)
        else:
            ax.plot(xv[order], yv, color=c, marker=m, ls="none", ms=4, label=lab)


def table2_curves(t, fit, labels):
    """sigma_n against sigma_psf per (Np, ROI) of Table 2, with the CRLB and the paper's minima as stars.

    `t` holds the study of `labels` (CoG family), `fit` that of mle and lsq.
    """
    fig = _figure((11, 6))
    axes = fig.subplots(2, 3, sharex=True)
    for r, nph in enumerate((1000.0, 10000.0)):
        for c, roi in enumerate((3, 5, 7)):
            ax = axes[r, c]
            mask = (t["n_photons"] == nph) & (t["roi"] == roi)
            _curves(ax, t, "sigma_psf", "sigma_n", labels, mask=mask, lines=True)
            _curves(ax, fit, "sigma_psf", "sigma_n", ["mle", "lsq"],
                   mask=(fit["n_photons"] == nph) & (fit["roi"] == roi), lines=True)
            sel = mask & (t["estimator"] == "cog")
            o = np.argsort(t["sigma_psf"][sel])
            ax.plot(t["sigma_psf"][sel][o], t["crlb_n"][sel][o], "k:", label="CRLB")
            for lab in labels:
                pv, ps = PAPER_TABLE2[(int(nph), roi)][lab]
                ax.plot([ps], [pv], marker="*", color=_style(lab)[0], ms=9, ls="none")
            ax.set_ylim(0, 0.25 if nph == 1000 else 0.08)
            ax.set_title(f"Np={int(nph)}, {roi}x{roi} (stars: paper minima)", fontsize=8)
            if r == 1:
                ax.set_xlabel(r"$\sigma_g$ (px)")
            if c == 0:
                ax.set_ylabel(r"$\sigma_{n,x}$")
    axes[0, 0].legend(fontsize=6)
    return fig


def fig3(ta, pdfs):
    """Fig. 3: (a) error against Np per ROI at sigma 0.85; (b, c) PDFs of the x error, 3x3.

    `ta` is the tracking study; `pdfs` maps Np to the raw errors of
    :func:`startrack.study.simulate_errors` (labels cog and cog_lut).
    """
    fig = _figure((13, 3.8))
    axes = fig.subplots(1, 3)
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
    ysys = np.linspace(-0.3, 0.3, 601)
    pdf = systematic_error_pdf(ysys, 0.85, 3)
    for ax, (nph, e), tag in zip(axes[1:], pdfs.items(), "bc"):
        bins = np.linspace(-0.3, 0.3, 121)
        ax.hist(e["cog"], bins=bins, density=True, histtype="step", color="tab:blue", label="CoG MC")
        ax.hist(e["cog_lut"], bins=bins, density=True, histtype="step", color="tab:red", label="CoG corr. MC")
        ax.plot(ysys, pdf, "k--", label="Eq. 26 (systematic)")
        ax.set_xlabel("x error (px)")
        ax.set_ylabel("PDF")
        ax.set_title(f"Fig. 3{tag}: Np={nph:.0f}, 3x3, sg=0.85", fontsize=8)
        ax.legend(fontsize=6)
    return fig


def fig4(t):
    """Fig. 4: 3x3 tracking error against Np, Monte Carlo (markers) and Eqs. 38/43/40 (lines), CRLB dashed."""
    fig = _figure((5, 3.8))
    ax = fig.subplots()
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
    return fig


def fig5(ta, tb):
    """Fig. 5: the error contributions of a 3x3 CoG (Eqs. 25, 34, 35, 41) against Np (a) and sigma_psf (b).

    Theory lines with the Monte Carlo totals of `ta` (against Np, sigma 0.6)
    and `tb` (against sigma, Np 1e4) as markers.
    """
    fig = _figure((10, 3.8))
    axes = fig.subplots(1, 2)
    npg = np.geomspace(500, 5e4, 40)
    sgg = np.linspace(0.45, 1.5, 60)
    for ax, xs, kw, t, xname in ((axes[0], npg, "np", ta, "n_photons"), (axes[1], sgg, "sg", tb, "sigma_psf")):
        nph = xs if kw == "np" else np.full_like(xs, 1e4)
        sg = np.full_like(xs, 0.6) if kw == "np" else xs
        spix = np.array([sigma_pix(a, b, 3, 10.0) for a, b in zip(nph, sg)])
        sph = np.array([sigma_phot(a, b, 3) for a, b in zip(nph, sg)])
        ssys = np.array([sigma_sys(b, 3) for b in sg])
        fb = np.sqrt(np.array([f_broad(b, 3) for b in sg]))
        tot = np.sqrt(spix ** 2 + sph ** 2 + ssys ** 2)
        ax.plot(xs, spix, "b-", label="pixel noise")
        ax.plot(xs, sph, "r-", label="photon noise")
        ax.plot(xs, ssys, "g-", label="systematic")
        ax.plot(xs, tot, "k-", label="total CoG")
        ax.plot(xs, fb * spix, "b--", label="pixel, corrected")
        ax.plot(xs, fb * sph, "r--", label="photon, corrected")
        ax.plot(xs, fb * np.sqrt(spix ** 2 + sph ** 2), "k--", label="total corrected")
        cr = np.array([crlb(a, b, 10.0) for a, b in zip(nph, sg)])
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
    return fig


def fig6(acq, fit, trk, labels):
    """Fig. 6: 7x7 acquisition sigma_n against sigma_psf (a, b), with and without maximum search (c), offsets (d)."""
    fig = _figure((10, 7.5))
    axes = fig.subplots(2, 2)
    for ax, nph, tag, yl in ((axes[0, 0], 1000.0, "a", (0, 0.3)), (axes[0, 1], 10000.0, "b", (0, 0.08))):
        m = acq["n_photons"] == nph
        _curves(ax, acq, "sigma_psf", "sigma_n", labels, mask=m)
        _curves(ax, fit, "sigma_psf", "sigma_n", ["lsq", "mle"], mask=fit["n_photons"] == nph, lines=True)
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
    for c, col, lab in (("frac_offset_1", "tab:blue", "1 px"), ("frac_offset_2", "tab:red", "2 px"),
                        ("frac_offset_gt2", "black", "> 2 px")):
        ax.plot(acq["sigma_psf"][sel], 100 * acq[c][sel], color=col, label=lab)
    ax.set_xlabel(r"$\sigma_g$ (px)")
    ax.set_ylabel("ROI offsets (%)")
    ax.set_title("Fig. 6d: Np=1e3", fontsize=8)
    ax.legend(fontsize=7)
    return fig


def fig7(t):
    """Fig. 7: sigma_n / CRLB_n(sigma 0.6) against Np, each estimator at its (ROI, sigma) optimum (column ``ratio``)."""
    fig = _figure((6, 4))
    ax = fig.subplots()
    for lab in dict.fromkeys(t["estimator"]):
        sel = t["estimator"] == lab
        c, m, ls = _style(lab)
        ax.semilogx(t["n_photons"][sel], t["ratio"][sel], color=c, ls=ls, marker=m or None, ms=3,
                    label=f"{lab} ({t['roi'][sel][0]}, {t['sigma_psf'][sel][0]})")
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_xlabel(r"$N_p$")
    ax.set_ylabel(r"$\sigma_{n,x}$ / CRLB$_n$($\sigma_g$=0.6)")
    ax.set_title("Fig. 7: acquisition, estimators at their (ROI, sigma) optimum", fontsize=8)
    ax.legend(fontsize=6, ncol=2)
    return fig
