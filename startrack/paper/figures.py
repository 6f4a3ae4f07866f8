"""Figures of Monte Carlo studies in the paper's axes (private; matplotlib Agg)."""

from __future__ import annotations

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


#: (colour, marker, linestyle) per estimator label, after the paper's legends
STYLE = {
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
    return STYLE.get(label, ("0.5", ".", "-"))


def save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    _plt().close(fig)


def curves(ax, table, x, y, labels, *, err=None, mask=None, lines=False):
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
        if err is not None:
            ax.fill_between(xv[order], yv - table[err][sel][order], yv + table[err][sel][order], color=c, alpha=0.15)


def fig_sigma_n_vs_sigma(table, labels, *, n_photons, roi, title, crlb=True, ylim=None):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    mask = (table["n_photons"] == n_photons) & (table["roi"] == roi)
    curves(ax, table, "sigma_psf", "sigma_n", labels, mask=mask)
    if crlb:
        sel = mask & (table["estimator"] == labels[0])
        o = np.argsort(table["sigma_psf"][sel])
        ax.plot(table["sigma_psf"][sel][o], table["crlb_n"][sel][o], "k:", label="CRLB")
    ax.set_xlabel(r"PSF radius $\sigma_g$ (px)")
    ax.set_ylabel(r"normalised error $\sigma_{n,x}$")
    ax.set_title(title, fontsize=9)
    if ylim:
        ax.set_ylim(*ylim)
    ax.legend(fontsize=6, ncol=2)
    return fig
