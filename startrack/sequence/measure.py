"""Measurements of the tracking loop: smeared-model fits of streaked stars, window peaks, isolated predictions.

Coordinates are (x, y) = (column, row), 0-based, integer values at pixel centres.
"""

from __future__ import annotations

__all__ = ["measure_streaks", "window_peaks", "isolated", "rows_of", "MAX_STREAK_ROI", "MIN_STREAK_SNR", "SCREEN_SNR"]

import numpy as np

from startrack.acquire import default_saturation, extract_rois, global_background
from startrack.acquire.streaks import roi_matched_snr
from startrack.centroid import Mle, streak_roi_size
from startrack.flags import EXCLUDE_ATTITUDE, Flag

#: largest ROI side of the smeared fits, px
MAX_STREAK_ROI = 41
#: predicted streaks whose matched-filter SNR is below this are not fitted (no star there to measure)
SCREEN_SNR = 4.0
#: smeared fits with a lower flux SNR (over about a quarter of the ROI's pixels) are left out
MIN_STREAK_SNR = 5.0


def measure_streaks(frame, pred, streaks, sigma_psf, *, saturation=None, sigma_floor_px=0.0):
    """Smeared-model fits of streaked stars at given positions, with each star's covariance along and across.

    Parameters
    ----------
    frame : ndarray (H, W)
        The frame, ADU (taken as electrons: gain 1).
    pred : ndarray (n, 2)
        Expected mid-exposure positions (x, y), px; each ROI is centred on the pixel holding one.
    streaks : ndarray (n, 2)
        Expected streak vectors (dx, dy), px (image motion during the exposure).
    sigma_psf : float
        PSF radius, px.
    saturation : float, optional
        Saturation level, ADU (default the dtype's maximum); a star touching it is not usable.
    sigma_floor_px : float
        Added in quadrature to both axes, px.

    Returns
    -------
    xy : ndarray (n, 2)
        Mid-exposure positions, px (NaN where the fit failed).
    cov : ndarray (n, 2, 2)
        Covariance of each position, px^2: the Cramer-Rao bounds along and
        across the streak (``Mle.fit(...)["crlb_streak"]``) on the streak's axes.
    usable : ndarray of bool (n,)
        Fitted, inside the frame and the ROI (no EDGE, STREAK_CUT), not
        saturated, bound along the streak under 1 px and flux SNR >= MIN_STREAK_SNR.

    Notes
    -----
    One ROI side for the batch: :func:`startrack.centroid.streak_roi_size`
    of the longest streak (at most MAX_STREAK_ROI); background from the
    frame's global median (:func:`startrack.acquire.global_background`, a
    sparse sample).
    """
    k = int(min(np.max(streak_roi_size(streaks, sigma_psf)), MAX_STREAK_ROI))
    bg = global_background(frame, step=8)
    cx = np.floor(pred[:, 0] + 0.5).astype(np.int64)
    cy = np.floor(pred[:, 1] + 0.5).astype(np.int64)
    rois, outside, _, flags = extract_rois(frame, cx, cy, k)
    sat = default_saturation(frame.dtype) if saturation is None else saturation
    bad = np.zeros(len(cx), dtype=bool) if sat is None else np.any(np.where(outside, False, rois >= sat),
                                                                   axis=(1, 2))
    rois_e = rois.astype(np.float64) - float(bg.level)
    noise = float(bg.noise)
    n = len(cx)
    # only streaks the matched filter sees (the median streak: a cheap screen) are fitted
    screen = roi_matched_snr(rois_e, ~outside, tuple(np.median(streaks, axis=0)), sigma_psf, noise)
    fitted = np.flatnonzero(np.nan_to_num(screen, nan=np.inf) >= SCREEN_SNR)
    off = np.full((n, 2), np.nan)
    along, across, flux = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    fflags = np.zeros(n, dtype=np.int64)
    if len(fitted):
        est = Mle(sigma_psf=sigma_psf, read_noise_e=noise, smear_px=streaks[fitted])
        fit = est.fit(rois_e[fitted], mask=outside[fitted])
        off[fitted] = fit["xy"]
        along[fitted], across[fitted] = fit["crlb_streak"][:, 0], fit["crlb_streak"][:, 1]
        flux[fitted] = fit["flux"]
        fflags[fitted] = fit["flags"]
    xy = np.column_stack([cx, cy]) + off
    e = streaks / np.maximum(np.hypot(*streaks.T), 1e-12)[:, None]
    ee = e[:, :, None] * e[:, None, :]
    cov = along[:, None, None] ** 2 * ee + across[:, None, None] ** 2 * (np.eye(2) - ee)
    cov = cov + sigma_floor_px ** 2 * np.eye(2)
    snr = flux / np.sqrt(np.maximum(flux, 0) + (k * k) * noise ** 2 / 4.0)
    usable = ((flags | fflags) & int(EXCLUDE_ATTITUDE | Flag.STREAK_CUT)) == 0
    usable &= ~bad & np.all(np.isfinite(xy), axis=1) & np.isfinite(along) & np.isfinite(across)
    usable &= (along < 1.0) & (snr >= MIN_STREAK_SNR)
    return xy, cov, usable


def rows_of(ids, wanted):
    """Rows of `ids` (unique) holding each of `wanted`."""
    order = np.argsort(ids)
    pos = np.searchsorted(ids, wanted, sorter=order)
    return order[np.clip(pos, 0, len(ids) - 1)]


def isolated(rows, pred, min_sep):
    """Predictions without another within `min_sep` px (close pairs share ROIs: both are left out)."""
    if len(rows) < 2:
        return rows, pred
    d = np.hypot(pred[:, None, 0] - pred[None, :, 0], pred[:, None, 1] - pred[None, :, 1])
    np.fill_diagonal(d, np.inf)
    ok = d.min(axis=1) >= min_sep
    return rows[ok], pred[ok]


def window_peaks(frame, pred, half):
    """The brightest pixel of the (2 half + 1)^2 window around each predicted position (x, y float pixels)."""
    cx = np.floor(pred[:, 0] + 0.5).astype(np.int64)
    cy = np.floor(pred[:, 1] + 0.5).astype(np.int64)
    win, outside, origin, _ = extract_rois(frame, cx, cy, 2 * half + 1)
    win = np.where(outside, -np.inf, win.astype(np.float64))
    k = np.argmax(win.reshape(len(win), -1), axis=1)
    j, i = np.divmod(k, 2 * half + 1)
    px, py = origin[:, 0] + i, origin[:, 1] + j
    # re-centred on the pixel that holds the 3 x 3 centre of gravity around the peak (above the window's median)
    r3, out3, _, _ = extract_rois(frame, px, py, 3)
    base = np.median(np.where(outside, np.nan, win), axis=(1, 2)) if not outside.any() else \
        np.nanmedian(np.where(outside, np.nan, win), axis=(1, 2))
    v = np.where(out3, 0.0, np.clip(r3.astype(np.float64) - base[:, None, None], 0.0, None))
    tot = v.sum(axis=(1, 2))
    off = np.arange(-1, 2, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        dx = np.where(tot > 0, (v.sum(axis=1) * off).sum(axis=1) / tot, 0.0)
        dy = np.where(tot > 0, (v.sum(axis=2) * off).sum(axis=1) / tot, 0.0)
    return np.column_stack([px + dx, py + dy])
