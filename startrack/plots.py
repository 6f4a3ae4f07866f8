"""Matplotlib figures of frames and results.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot,
no global state) with the Agg canvas, so they work headless; each function
returns the figure and writes it when given a path.

- :func:`overlay`: a frame with its detections, ROIs and flags.
- :func:`error_vs_flux`: centroid error against true flux per estimator,
  with the Cramer-Rao bound.
- :func:`save_phase_histograms`: sub-pixel phase histograms (blind LUTs).
- :func:`new_figure`, :func:`save_figure`: the figure and the file every
  figure of the package goes through; :func:`check_figure_path` refuses a
  file name matplotlib cannot write before any work is done.
"""

from __future__ import annotations

__all__ = ["overlay", "error_vs_flux", "save_phase_histograms", "new_figure", "save_figure", "check_figure_path",
           "figure_formats"]

import io
from pathlib import Path

import numpy as np

from startrack.acquire import global_background
from startrack.errors import ParameterError
from startrack.flags import EXCLUDE_SCORING, Flag, describe
from startrack.io import to_grey
from startrack.lut import phase_histogram, uniformity_chi2
from startrack.table import atomic_write_bytes


def new_figure(figsize, *, layout="constrained"):
    """A :class:`matplotlib.figure.Figure` of `figsize` (inches) on the Agg canvas (no pyplot state).

    `layout` is matplotlib's layout engine ("constrained", "tight" or None).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig


#: formats written through Pillow carry a note that matplotlib made them (PNG, PDF, SVG and PS carry it anyway),
#: so that a figure is told from a frame by its content
_PIL_MARK = {"tif": {"pil_kwargs": {"description": "Matplotlib figure"}},
             "tiff": {"pil_kwargs": {"description": "Matplotlib figure"}},
             "jpg": {"pil_kwargs": {"comment": "Matplotlib figure"}},
             "jpeg": {"pil_kwargs": {"comment": "Matplotlib figure"}}}


def figure_formats() -> tuple:
    """The file formats (suffixes without the dot) matplotlib can write here, sorted."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return tuple(sorted(FigureCanvasAgg.get_supported_filetypes()))


def check_figure_path(path, name: str = "path") -> Path:
    """`path` as a Path; ParameterError when matplotlib cannot write its format (the suffix; none = PNG).

    Parameters
    ----------
    path : str or Path
        A figure file name (``overlay.png``, ``fig.pdf``).
    name : str
        The parameter or option named in the message.
    """
    if not isinstance(path, (str, Path)) or str(path) == "":
        raise ParameterError(f"`{name}` must be a file name, got {path!r}")
    p = Path(path)
    fmt = p.suffix.lstrip(".").lower() or "png"
    formats = figure_formats()
    if fmt not in formats:
        raise ParameterError(f"`{name}` {str(path)!r} has suffix {p.suffix!r}; a figure can be written as: "
                             + ", ".join("." + f for f in formats))
    return p


def save_figure(fig, path, *, dpi: int = 110) -> Path:
    """Write `fig` to `path` (format from the suffix) through a temporary file and a rename.

    Raises
    ------
    ParameterError
        A suffix matplotlib cannot write (:func:`check_figure_path`).
    """
    path = check_figure_path(path)
    buf = io.BytesIO()
    fmt = path.suffix.lstrip(".").lower() or "png"
    fig.savefig(buf, format=fmt, dpi=dpi, **_PIL_MARK.get(fmt, {}))
    atomic_write_bytes(path, buf.getvalue())
    return path


def _stretch(frame):
    """Display stretch: asinh of (frame - median) / robust sigma, clipped (a float32 copy)."""
    f = np.asarray(frame)
    if f.ndim == 3:
        f = to_grey(f)
    b = global_background(f)
    lvl = b.level if np.isfinite(b.level) else 0.0
    s = b.noise if np.isfinite(b.noise) and b.noise > 0 else 1.0
    z = (f.astype(np.float32) - np.float32(lvl)) / np.float32(s)
    z = np.arcsinh(np.nan_to_num(z, nan=0.0, posinf=1e6, neginf=-1e6) / 3.0)
    return np.clip(z, -1.0, np.arcsinh(1e4 / 3.0))


def overlay(frame, stars, *, roi=None, truth=None, path=None, title=None, max_labels: int = 40,
            zoom="auto", zoom_size: int = 40, figsize=None, dpi: int = 110):
    """Picture of a frame with detections, their ROIs and flags.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        The frame (shown with an asinh stretch around the background).
    stars : Table
        Output of :func:`startrack.pipeline.process_frame` (``x``, ``y``,
        ``roi_x``, ``roi_y``, ``flags``).
    roi : int, optional
        ROI side drawn around each ROI centre (default ``stars.meta["roi"]``
        or 3).
    truth : Table, optional
        True positions, drawn as small crosses.
    path : str or Path, optional
        Write the figure there (PNG, PDF, SVG by suffix).
    title : str, optional
    max_labels : int
        Label at most this many flagged stars with their flag names.
    zoom : "auto", None or (x, y)
        Add a second panel magnifying `zoom_size` px around (x, y) pixels;
        "auto": around the brightest star, for frames larger than 200 px
        (where ROIs are too small to see in the full view).
    zoom_size : int
        Side of the magnified region, px.

    Returns
    -------
    matplotlib.figure.Figure

    Notes
    -----
    Green squares: ROIs of clean stars; orange: flagged stars (label lists
    the flags); red circles: rows whose estimate failed (NaN). Yellow plus:
    centroids; cyan crosses: truth. Pixel (0, 0)'s centre is at (0, 0).
    """
    img = _stretch(frame)
    h, w = img.shape
    if roi is None:
        roi = int(stars.meta.get("roi", 3)) if hasattr(stars, "meta") else 3
    if isinstance(zoom, str):
        zoom = (float(stars["x"][0]), float(stars["y"][0])) if (zoom == "auto" and len(stars) and max(h, w) > 200
                                                                and np.isfinite(stars["x"][0])) else None
    if figsize is None:
        figsize = (13.0, 7.0) if zoom is not None else (8.0, 8.0)
    fig = new_figure(figsize)
    if zoom is not None:
        ax, axz = fig.subplots(1, 2, width_ratios=[1.6, 1.0])
    else:
        ax, axz = fig.add_subplot(), None
    for a in (ax, axz):
        if a is None:
            continue
        a.imshow(img, cmap="gray", origin="upper", interpolation="nearest", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
        _draw_stars(a, stars, roi, truth, max_labels if a is ax else 0, legend=a is ax)
        a.set_xlabel("x (column), px")
        a.set_ylabel("y (row), px")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_title(title or f"{len(stars)} detections", fontsize=10)
    if axz is not None:
        from matplotlib.patches import Rectangle

        zx, zy = zoom
        half = zoom_size / 2.0
        axz.set_xlim(zx - half, zx + half)
        axz.set_ylim(zy + half, zy - half)
        axz.set_title(f"zoom: {zoom_size} px around ({zx:.1f}, {zy:.1f})", fontsize=10)
        ax.add_patch(Rectangle((zx - half, zy - half), zoom_size, zoom_size, fill=False, ec="magenta", lw=1.0))
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    return fig


def _draw_stars(ax, stars, roi, truth, max_labels, legend):
    from matplotlib.collections import LineCollection

    n = len(stars)
    if n:
        x = np.asarray(stars["x"], float)
        y = np.asarray(stars["y"], float)
        rx = np.asarray(stars["roi_x"], float)
        ry = np.asarray(stars["roi_y"], float)
        fl = np.asarray(stars["flags"]).astype(np.int64)
        benign = int(Flag.UNMATCHED)
        flagged = (fl & ~benign) != 0
        half = roi / 2.0
        x0, x1, y0, y1 = rx - half, rx + half, ry - half, ry + half
        segs = np.stack(
            [np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x1, y1], 1), np.stack([x0, y1], 1),
             np.stack([x0, y0], 1)], axis=1
        )
        colours = np.where(flagged[:, None], np.array([[1.0, 0.55, 0.0, 1.0]]), np.array([[0.2, 1.0, 0.2, 1.0]]))
        ax.add_collection(LineCollection(segs, colors=colours, linewidths=0.8))
        ok = np.isfinite(x) & np.isfinite(y)
        ax.plot(x[ok], y[ok], "+", color="yellow", ms=4, mew=0.7, label="centroid")
        failed = ~ok
        if failed.any():
            ax.plot(rx[failed], ry[failed], "o", mfc="none", mec="red", ms=8, label="failed")
        for i in np.flatnonzero(flagged)[:max_labels]:
            ax.annotate(describe(fl[i] & ~benign), (rx[i] + half, ry[i] - half), color="orange", fontsize=6,
                        xytext=(2, 2), textcoords="offset points")
        ax.plot([], [], "s", mfc="none", mec=(0.2, 1.0, 0.2), label=f"ROI {roi}x{roi}")
        ax.plot([], [], "s", mfc="none", mec=(1.0, 0.55, 0.0), label="flagged")
    if truth is not None and len(truth):
        ax.plot(np.asarray(truth["x"], float), np.asarray(truth["y"], float), "x", color="cyan", ms=3, mew=0.6,
                label="truth")
    if legend:
        ax.legend(loc="upper right", fontsize=7, framealpha=0.6)


def error_vs_flux(results: dict, *, crlb=None, path=None, n_bins: int = 8, title=None, figsize=(7.0, 4.8),
                  dpi: int = 110, exclude_flags=None):
    """Centroid x-error against true flux, one colour per estimator.

    Parameters
    ----------
    results : dict of str -> Table
        Estimator label -> star table made with truth (``truth_flux_e``,
        ``err_x``, ``flags``).
    crlb : (ndarray, ndarray), optional
        (flux_e, sigma_x px) of the Cramer-Rao bound, drawn as a dashed line.
    path : str or Path, optional
        Write the figure there.
    n_bins : int
        Logarithmic flux bins for the RMS lines.
    exclude_flags : int, optional
        Stars with these bits are left out (default: failed, saturated, edge).

    Returns
    -------
    matplotlib.figure.Figure
        Points: |err_x| per star; lines: RMS of err_x per flux bin.
    """
    if exclude_flags is None:
        exclude_flags = int(EXCLUDE_SCORING)
    fig = new_figure(figsize)
    ax = fig.add_subplot()
    all_f = np.concatenate([np.asarray(t["truth_flux_e"], float) for t in results.values()] or [np.zeros(0)])
    all_f = all_f[np.isfinite(all_f) & (all_f > 0)]
    edges = None
    if all_f.size:
        edges = np.geomspace(all_f.min(), all_f.max() * 1.0001, n_bins + 1)
    colours = [f"C{i}" for i in range(10)]
    for i, (name, t) in enumerate(results.items()):
        f = np.asarray(t["truth_flux_e"], float)
        e = np.asarray(t["err_x"], float)
        fl = np.asarray(t["flags"]).astype(np.int64)
        m = np.isfinite(f) & np.isfinite(e) & ((fl & int(exclude_flags)) == 0) & (np.asarray(t["truth_id"]) >= 0)
        c = colours[i % 10]
        ax.plot(f[m], np.abs(e[m]), ".", color=c, ms=2.5, alpha=0.35)
        if edges is not None and m.any():
            idx = np.digitize(f[m], edges) - 1
            cnt = np.bincount(idx, minlength=n_bins)[:n_bins]
            ss = np.bincount(idx, weights=e[m] ** 2, minlength=n_bins)[:n_bins]
            ok = cnt >= 3
            centres = np.sqrt(edges[:-1] * edges[1:])
            ax.plot(centres[ok], np.sqrt(ss[ok] / cnt[ok]), "-o", color=c, ms=3, label=f"{name} (RMS)")
    if crlb is not None:
        cf, cs = crlb
        ax.plot(cf, cs, "k--", lw=1.2, label="CRLB")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("true flux Np, e-")
    ax.set_ylabel("x error, px")
    ax.set_title(title or "centroid error against flux")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    if path is not None:
        save_figure(fig, path, dpi=dpi)
    return fig
def save_phase_histograms(path, panels: dict, *, bins: int = 20, title: str | None = None) -> Path:
    """Write a small PNG of phase histograms, one panel per entry of `panels` (label -> (n, 2) offsets).

    Each panel shows the pooled x and y sub-pixel offsets in [-1/2, 1/2]
    with the uniform expectation and the chi-square flatness statistic.
    """
    n = len(panels)
    fig = new_figure((3.0 * n, 2.6), layout="tight")
    axes = fig.subplots(1, n, sharey=True, squeeze=False)
    for ax, (label, off) in zip(axes[0], panels.items()):
        counts, edges = phase_histogram(off, bins)
        st = uniformity_chi2(off, bins)
        ax.stairs(counts, edges, fill=True, alpha=0.6)
        ax.axhline(st["n"] / bins, color="k", lw=1, ls="--")
        ax.set_title(f"{label}\nchi2/dof = {st['chi2_per_dof']:.2f}", fontsize=8)
        ax.set_xlabel("sub-pixel offset (px)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("stars x 2 axes", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=8)
    return save_figure(fig, path, dpi=80)
