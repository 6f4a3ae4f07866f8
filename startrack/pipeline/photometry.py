"""Photometry of the ROI batch: total flux, peak pixel and SNR of each star (columns ``flux_e``, ``peak``, ``snr``)."""

from __future__ import annotations

__all__ = ["photometry"]

import numpy as np

from startrack.flags import Flag
from startrack.pipeline.estimators import round_sigma
from startrack.psf import PixelGaussian


def photometry(rois_e, kept, offsets, flags, noise_e: float, sigma_psf, roi: int) -> dict:
    """Flux, peak and SNR of each ROI above background.

    Parameters
    ----------
    rois_e : ndarray of shape (n, k, k)
        ROIs in electrons above background.
    kept : ndarray of bool of shape (n, k, k)
        The pixels that count (inside the frame, not masked, finite).
    offsets : ndarray of shape (n, 2)
        Estimated (x, y) of each star relative to its ROI centre, px (NaN
        where the estimator failed).
    flags : ndarray of int64 of shape (n,)
        Flag bits so far; LEFT_ROI keeps the plain ROI sum as the flux.
    noise_e : float
        Background noise per pixel, e- RMS.
    sigma_psf : float, (float, float) or None
        PSF radius, px (a pair: its geometric mean, flux to about 0.2%).
    roi : int
        ROI side k.

    Returns
    -------
    dict
        ``flux_e``: total electrons, the ROI sum divided by the fraction of a
        ``PixelGaussian(sigma_psf)`` at the estimated position that falls on
        the kept pixels (paper Eq. 31), floored at half the fraction of a
        centred star so that a wild estimate of a faint detection cannot
        inflate its flux; the plain ROI sum without `sigma_psf` or when the
        estimate failed or left the ROI. ``peak``: brightest kept pixel, e-.
        ``snr``: paper Eq. 29, N'_p / sqrt(n_pix sigma^2 + N'_p) with N'_p
        the ROI sum and sigma = `noise_e`. ``roi_sum_e``: the ROI sum, e-.
        ``core_snr``: the same SNR over the kept pixels of the 3 x 3 around
        the ROI centre (equal to ``snr`` for a 3 x 3 ROI; independent of the
        ROI size, it is what LOW_SNR tests). Rows without kept pixels get NaN
        peak and SNR.
    """
    n = len(rois_e)
    data = np.where(kept, rois_e, 0.0)
    n_kept = kept.reshape(n, -1).sum(axis=1)
    roi_sum = data.reshape(n, -1).sum(axis=1)
    with np.errstate(invalid="ignore"):
        peak = np.where(n_kept > 0, np.where(kept, rois_e, -np.inf).reshape(n, -1).max(axis=1), np.nan)
        snr = roi_sum / np.sqrt(n_kept * noise_e**2 + np.maximum(roi_sum, 0.0))
    snr = np.where(n_kept > 0, snr, np.nan)
    core_snr = snr
    if rois_e.shape[-1] > 3:
        h = rois_e.shape[-1] // 2
        ck = kept[:, h - 1 : h + 2, h - 1 : h + 2].reshape(n, -1)
        c_kept = ck.sum(axis=1)
        c_sum = data[:, h - 1 : h + 2, h - 1 : h + 2].reshape(n, -1).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            core_snr = c_sum / np.sqrt(c_kept * noise_e**2 + np.maximum(c_sum, 0.0))
        core_snr = np.where(c_kept > 0, core_snr, np.nan)
    flux = roi_sum.copy()
    if sigma_psf is not None:
        ok = np.all(np.isfinite(offsets), axis=1) & (n_kept > 0) & ((flags & int(Flag.LEFT_ROI)) == 0)
        if ok.any():
            psf = PixelGaussian(round_sigma(sigma_psf))
            frac = (psf.stamp(offsets[ok, 0], offsets[ok, 1], roi) * kept[ok]).sum(axis=(1, 2))
            floor = 0.5 * float(psf.box_fraction(roi)[0])
            flux[ok] = roi_sum[ok] / np.maximum(frac, floor)
    return {"flux_e": flux, "peak": peak, "snr": snr, "roi_sum_e": roi_sum, "core_snr": core_snr}
