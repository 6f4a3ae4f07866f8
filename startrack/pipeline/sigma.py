"""The PSF width of a frame: bright isolated stars fitted (:func:`estimate_sigma`), and ``sigma_psf="auto"`` resolved.

:func:`resolve_sigma` is the one place where ``sigma_psf="auto"`` becomes a
number (or a pair): :func:`startrack.pipeline.process_frame` and
:func:`startrack.pipeline.solve_frame` both call it.
"""

from __future__ import annotations

__all__ = ["estimate_sigma", "resolve_sigma"]

import logging

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_odd_roi, check_positive, check_sigma_psf
from startrack.acquire import default_saturation
from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.flags import EXCLUDE_CALIBRATION
from startrack.pipeline.settings import PipelineSettings
from startrack.pipeline.stages import detect_stars
from startrack.psf import fit_star

log = logging.getLogger(__name__)

#: what ``meta["sigma_psf_fit"]`` keeps of :func:`estimate_sigma`'s info
FIT_SUMMARY = ("n_fit", "n_candidates", "spread_x", "spread_y", "elongation")


def resolve_sigma(sigma_psf, frame, *, saturation=None, elliptical: bool = False):
    """sigma_psf as a float, a pair (sigma_x, sigma_y) or None; fitted on `frame` for ``"auto"``.

    Parameters
    ----------
    sigma_psf : float, (float, float), "auto" or None
        PSF radius sigma_g, px.
    frame : ndarray (H, W)
        The frame (ADU), used only for ``"auto"``.
    saturation : float, optional
        Saturation level for the fit, ADU (default: the dtype maximum of an
        integer frame, see :func:`estimate_sigma`).
    elliptical : bool
        With ``"auto"``: the fitted pair (sigma_x, sigma_y) instead of its
        geometric mean sqrt(sigma_x sigma_y).

    Returns
    -------
    sigma : float, (float, float) or None
        The checked value (a number as float, a pair as a tuple of floats).
    info : dict or None
        With ``"auto"``: ``sigma_x``, ``sigma_y`` and the fit's ``n_fit``,
        ``n_candidates``, ``spread_x``, ``spread_y``, ``elongation``
        (a star table's ``meta["sigma_psf_fit"]``); None otherwise.

    Raises
    ------
    ParameterError
        A string other than "auto", a value that is not a number > 0 or such
        a pair, or a fit that gave no usable width.
    FrameError
        ``"auto"`` on a frame with fewer than 3 usable stars.
    """
    if isinstance(sigma_psf, str):
        if sigma_psf != "auto":
            raise ParameterError(f"`sigma_psf` must be a number > 0 or 'auto', got {sigma_psf!r}")
        sx, sy, info = estimate_sigma(frame, saturation=saturation)
        s = float(np.sqrt(sx * sy))
        if not np.isfinite(s) or s <= 0:
            raise ParameterError(f"`sigma_psf`='auto' could not estimate the PSF width from this frame (got {s!r})")
        keep = {k: info[k] for k in FIT_SUMMARY if k in info}
        if elliptical:
            s = check_sigma_psf("sigma_psf", (sx, sy))
        return s, {"sigma_x": float(sx), "sigma_y": float(sy), **keep}
    if sigma_psf is not None:
        return check_sigma_psf("sigma_psf", sigma_psf), None
    return None, None


def estimate_sigma(frame, *, stars=None, n_stars: int = 30, stamp: int = 9, min_snr: float = 15.0,
                   isolation_px: float = 10.0, saturation=None, peak_fraction: float = 0.8,
                   background: str = "local"):
    """Gaussian PSF width (sigma_x, sigma_y) from the bright, unsaturated, isolated stars of a frame.

    Parameters
    ----------
    frame : ndarray (H, W)
        The frame (ADU; any real dtype).
    stars : Table, optional
        A star table of this frame (:func:`~startrack.pipeline.process_frame` output: x, y, flux_e,
        snr, peak, flags, roi_x, roi_y); default: made here with plain CoG, 5x5.
    n_stars : int
        Fit at most this many of the brightest eligible stars (default 30).
    stamp : int
        Side of the fitted stamp, odd (default 9).
    min_snr : float
        Smallest SNR (pipeline Eq. 29, 5x5 ROI) of a fitted star (default 15).
    isolation_px : float
        No other detection closer than this, px (default 10).
    saturation : float, optional
        Saturation level, ADU; default the dtype maximum of integer frames.
    peak_fraction : float
        Skip stars whose brightest pixel exceeds this fraction of the
        saturation level (non-linear near full well); default 0.8.
    background : {'local', 'global'}
        Background for the detection (the fit has its own constant term).

    Returns
    -------
    sigma_x, sigma_y : float
        Median widths over the fitted stars, px.
    info : dict
        ``n_fit``, ``n_candidates``, per-star ``sigma_x``/``sigma_y`` lists,
        ``spread_x``/``spread_y`` (robust sigma of the per-star widths, px),
        ``elongation`` (sigma_y / sigma_x), ``x``, ``y`` of the fitted stars.

    Raises
    ------
    FrameError
        Fewer than 3 stars could be fitted (frame without usable stars).
    ParameterError
        Bad settings.

    Notes
    -----
    Detection and ROIs use the stored frame; the stamps are cut from it too
    (the constant ``b`` absorbs the local background). One least-squares fit
    per star: an inherently per-item loop over at most `n_stars` stars.
    """
    k = check_odd_roi("stamp", stamp, minimum=5)
    check_positive("n_stars", n_stars)
    check_positive("isolation_px", isolation_px)
    if not 0 < peak_fraction <= 1:
        raise ParameterError(f"`peak_fraction` must be in (0, 1], got {peak_fraction!r}")
    a = np.asarray(frame)
    if a.ndim != 2:
        raise ShapeError(f"`frame` must be a 2-D (H, W) array, got shape {a.shape}")
    if saturation is None:
        saturation = default_saturation(a.dtype)
    if stars is None:
        stars = detect_stars(a, PipelineSettings(estimator="cog", roi=5, background=background, saturation=saturation))
    n_all = len(stars)
    info = {"n_candidates": 0, "n_fit": 0}
    if n_all == 0:
        raise FrameError("no stars detected: cannot estimate the PSF width (`sigma_psf`='auto')")
    h, w = a.shape
    x, y = np.asarray(stars["x"], float), np.asarray(stars["y"], float)
    cx, cy = np.asarray(stars["roi_x"], np.int64), np.asarray(stars["roi_y"], np.int64)
    flags = np.asarray(stars["flags"], np.int64)
    snr = np.asarray(stars["snr"], float)
    bad = int(EXCLUDE_CALIBRATION)
    ok = ((flags & bad) == 0) & np.isfinite(x) & np.isfinite(y) & (snr >= min_snr)
    r = k // 2
    ok &= (cx >= r) & (cx < w - r) & (cy >= r) & (cy < h - r)
    # isolation from every detection
    xy_all = np.column_stack([cx, cy]).astype(float)
    tree = cKDTree(xy_all)
    nn, _ = tree.query(xy_all, k=2)
    ok &= nn[:, 1] >= isolation_px
    idx = np.flatnonzero(ok)
    # brightest first (the table is sorted by flux already; keep that order)
    if "flux_e" in stars:
        f = np.asarray(stars["flux_e"], float)[idx]
        idx = idx[np.argsort(-np.where(np.isfinite(f), f, -np.inf), kind="stable")]
    off = np.arange(-r, r + 1)
    stamps = a[cy[idx, None, None] + off[None, :, None], cx[idx, None, None] + off[None, None, :]].astype(float)
    if saturation is not None and len(idx):
        b0 = np.median(stamps[:, [0, -1], :].reshape(len(idx), -1), axis=1)
        keep = stamps.max(axis=(1, 2)) < b0 + peak_fraction * (float(saturation) - b0)
        idx, stamps = idx[keep], stamps[keep]
    idx, stamps = idx[: int(n_stars)], stamps[: int(n_stars)]
    info["n_candidates"] = int(len(idx))
    fits = np.array([fit_star(s) for s in stamps]).reshape(-1, 6)
    good = np.all(np.isfinite(fits), axis=1)
    fits, idx = fits[good], idx[good]
    info["n_fit"] = int(len(fits))
    if len(fits) < 3:
        raise FrameError(
            f"only {len(fits)} bright, unsaturated, isolated stars could be fitted (of {n_all} detected): "
            "cannot estimate the PSF width (`sigma_psf`='auto'); give `sigma_psf` explicitly"
        )
    sx, sy = fits[:, 3], fits[:, 4]
    mx, my = float(np.median(sx)), float(np.median(sy))
    info.update(
        {
            "sigma_x_each": sx.tolist(),
            "sigma_y_each": sy.tolist(),
            "spread_x": float(1.4826 * np.median(np.abs(sx - mx))),
            "spread_y": float(1.4826 * np.median(np.abs(sy - my))),
            "elongation": my / mx,
            "x": (cx[idx] + fits[:, 1]).tolist(),
            "y": (cy[idx] + fits[:, 2]).tolist(),
        }
    )
    log.info("PSF from %d stars: sigma_x %.3f, sigma_y %.3f px", len(fits), mx, my)
    return mx, my, info
