"""PSF width from a frame: fit bright, unsaturated, isolated stars.

:func:`estimate_sigma` finds the stars with :func:`startrack.pipeline.process_frame`
(plain CoG, local background), keeps the bright ones that are unsaturated,
away from the edge, not blended, without hot pixels and isolated from every
other detection, and fits each with an axis-aligned pixel-integrated
Gaussian (paper Eq. 4, separately in x and y) plus a constant background:

    m_ij = A f(x_i; x0, sigma_x) f(y_j; y0, sigma_y) + b

by least squares (:func:`scipy.optimize.least_squares`, one small fit per
star: 6 parameters on a 9 x 9 stamp). The estimate is the median over the
stars, per axis; the spread and the elongation are reported. This is what
``--sigma-psf auto`` uses to choose the estimator settings and the LUT
(with sigma = sqrt(sigma_x sigma_y)).

The tetra3 frames give sigma of about 0.55-0.6 px, slightly elongated.
"""

from __future__ import annotations

__all__ = ["estimate_sigma", "fit_star"]

import logging

import numpy as np

from .errors import FrameError, ParameterError, ShapeError, check_odd_roi, check_positive
from .psf import pixel_integrated_gaussian

log = logging.getLogger(__name__)


def _model(p, k):
    amp, x0, y0, sx, sy, b = p
    c = np.arange(k) - k // 2
    return amp * np.outer(pixel_integrated_gaussian(c, y0, sy), pixel_integrated_gaussian(c, x0, sx)) + b


def fit_star(stamp, *, sigma0: float = 0.7):
    """Fit one stamp with A f(x; x0, sx) f(y; y0, sy) + b.

    Parameters
    ----------
    stamp : ndarray (k, k)
        Pixels around a star (any units), centred on its brightest pixel.
    sigma0 : float
        Starting width, px.

    Returns
    -------
    ndarray of shape (6,)
        (A, x0, y0, sigma_x, sigma_y, b): amplitude (total flux), centre
        offsets from the stamp centre (px), widths (px), background. NaN when
        the fit fails or leaves the stamp.
    """
    from scipy.optimize import least_squares

    s = np.asarray(stamp, dtype=float)
    if s.ndim != 2 or s.shape[0] != s.shape[1] or s.shape[0] % 2 == 0:
        raise ShapeError(f"`stamp` must be a square (k, k) array with k odd, got shape {s.shape}")
    k = s.shape[0]
    b0 = float(np.median(np.concatenate([s[0], s[-1], s[:, 0], s[:, -1]])))
    amp0 = float(max((s - b0).sum(), 1e-9))
    p0 = np.array([amp0, 0.0, 0.0, sigma0, sigma0, b0])
    lo = [0.0, -1.5, -1.5, 0.15, 0.15, -np.inf]
    hi = [np.inf, 1.5, 1.5, k / 2.0, k / 2.0, np.inf]
    try:
        sol = least_squares(lambda p: (_model(p, k) - s).ravel(), p0, bounds=(lo, hi), x_scale="jac")
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - degenerate stamps
        return np.full(6, np.nan)
    if not sol.success:
        return np.full(6, np.nan)
    p = sol.x
    # a width on its bound is no measurement
    if np.any(np.isclose(p[3:5], [lo[3], lo[4]])) or np.any(np.isclose(p[3:5], [hi[3], hi[4]])):
        return np.full(6, np.nan)
    return p


def estimate_sigma(frame, *, stars=None, n_stars: int = 30, stamp: int = 9, min_snr: float = 15.0,
                   isolation_px: float = 10.0, saturation=None, peak_fraction: float = 0.8,
                   background: str = "local"):
    """Gaussian PSF width (sigma_x, sigma_y) from the bright, unsaturated, isolated stars of a frame.

    Parameters
    ----------
    frame : ndarray (H, W)
        The frame (ADU; any real dtype).
    stars : Table, optional
        A star table of this frame (``process_frame`` output: x, y, flux_e,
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
    from .detect import default_saturation
    from .flags import BAD, Flag
    from .pipeline import process_frame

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
        stars = process_frame(a, estimator="cog", roi=5, background=background, saturation=saturation)
    n_all = len(stars)
    info = {"n_candidates": 0, "n_fit": 0}
    if n_all == 0:
        raise FrameError("no stars detected: cannot estimate the PSF width (`sigma_psf`='auto')")
    h, w = a.shape
    x, y = np.asarray(stars["x"], float), np.asarray(stars["y"], float)
    cx, cy = np.asarray(stars["roi_x"], np.int64), np.asarray(stars["roi_y"], np.int64)
    flags = np.asarray(stars["flags"], np.int64)
    snr = np.asarray(stars["snr"], float)
    bad = int(BAD | Flag.SATURATED | Flag.EDGE | Flag.BLENDED | Flag.HOT_PIXEL | Flag.MASKED)
    ok = ((flags & bad) == 0) & np.isfinite(x) & np.isfinite(y) & (snr >= min_snr)
    r = k // 2
    ok &= (cx >= r) & (cx < w - r) & (cy >= r) & (cy < h - r)
    # isolation from every detection
    from scipy.spatial import cKDTree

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
