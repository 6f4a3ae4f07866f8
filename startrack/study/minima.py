"""The minimum of the normalised error over the PSF radius (paper Sec. 5.3)."""

from __future__ import annotations

__all__ = ["find_minima"]

import numpy as np

from startrack.table import Table


def find_minima(table: Table, *, column: str = "sigma_n", window: float = 0.1) -> Table:
    """Minimum of the normalised error over sigma_psf per (scenario, estimator, roi, Np, s_eta).

    As in the paper's Sec. 5.3 the raw grid minimum is reported
    (``sigma_n_min`` at ``sigma_at_min``, with that cell's standard error).
    Beside it, a refined minimum: a parabola fitted (least squares, weighted by
    1/se) to the grid points within +-`window` px of sigma_psf around the raw
    minimum (at least 3); its vertex is ``sigma_at_min_fit`` /
    ``sigma_n_min_fit`` when it lies inside those points (NaN otherwise). The refinement smooths Monte Carlo
    noise, which moves the raw argmin by several grid steps where the curve is
    flat. A row ``estimator="CRLB"`` gives the minimum of crlb_n.
    """
    keys = ["scenario", "estimator", "roi", "n_photons", "read_noise_e"]
    rows = {c: [] for c in keys + ["sigma_n_min", "sigma_n_min_se", "sigma_at_min", "sigma_n_min_fit",
                                     "sigma_at_min_fit", "n_sigma"]}
    if len(table) == 0:
        return Table(rows)
    groups = {}
    for i in range(len(table)):
        g = tuple(table[c][i] for c in keys)
        groups.setdefault(g, []).append(i)
    crlb_done = set()
    for g, idx in groups.items():
        idx = np.asarray(idx)
        s = table["sigma_psf"][idx].astype(float)
        order = np.argsort(s)
        idx, s = idx[order], s[order]
        y = table[column][idx].astype(float)
        se = table[column + "_se"][idx].astype(float) if column + "_se" in table else np.full(len(y), np.nan)
        _min_row(rows, g, keys, s, y, se, window)
        ck = (g[0], g[3], g[4])
        if "crlb_n" in table and ck not in crlb_done:
            crlb_done.add(ck)
            cy = table["crlb_n"][idx].astype(float)
            gc = (g[0], "CRLB", 0, g[3], g[4])
            _min_row(rows, gc, keys, s, cy, np.zeros_like(cy), window)
    return Table(rows)


def _min_row(rows, g, keys, s, y, se, window):
    for c, v in zip(keys, g):
        rows[c].append(v)
    ok = np.isfinite(y)
    rows["n_sigma"].append(int(ok.sum()))
    if not ok.any():
        for c in ("sigma_n_min", "sigma_n_min_se", "sigma_at_min", "sigma_n_min_fit", "sigma_at_min_fit"):
            rows[c].append(float("nan"))
        return
    i = int(np.nanargmin(np.where(ok, y, np.inf)))
    rows["sigma_n_min"].append(float(y[i]))
    rows["sigma_n_min_se"].append(float(se[i]))
    rows["sigma_at_min"].append(float(s[i]))
    near = np.abs(s - s[i]) <= window + 1e-9
    ss, yy, ee = s[near], y[near], se[near]
    good = np.isfinite(yy)
    xv, fv = np.nan, np.nan
    if good.sum() >= 3:
        w = 1.0 / np.where(np.isfinite(ee[good]) & (ee[good] > 0), ee[good], np.nanmedian(ee[good]) or 1.0)
        if not np.all(np.isfinite(w)):
            w = np.ones(good.sum())
        c2, c1, c0 = np.polyfit(ss[good] - s[i], yy[good], 2, w=w)
        if c2 > 0:
            xv = -c1 / (2 * c2)
            if ss[good].min() - s[i] <= xv <= ss[good].max() - s[i]:
                fv = c0 - c1 * c1 / (4 * c2)
                xv = xv + s[i]
            else:
                xv = np.nan
    rows["sigma_n_min_fit"].append(float(fv))
    rows["sigma_at_min_fit"].append(float(xv))
