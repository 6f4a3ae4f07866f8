"""The BLENDED and LOW_SNR helpers of startrack.acquire.quality, against hand-built ROIs and exact stamps."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import chdtri

from startrack.acquire.quality import (
    blend_reach,
    frame_psf_sigma,
    low_snr_flags,
    neighbour_flags,
    psf_fit,
    psf_residual_flags,
    secondary_peak_flags,
    shape_chi2,
)
from startrack.flags import Flag
from startrack.psf import PixelGaussian, pixel_integrated_gaussian

BLENDED = int(Flag.BLENDED)
PSF_MISMATCH = int(Flag.PSF_MISMATCH)


def test_blend_reach_follows_the_wing_of_the_psf():
    """The reach is roi // 2 + r, r the first offset where (roi // 2) f(r) <= 0.05 F (F: 1-D light in the ROI)."""
    for roi in (3, 5, 7):
        for s in (0.5, 0.85, 1.5):
            h = roi // 2
            inside = sum(float(pixel_integrated_gaussian(np.array([i * 1.0]), np.zeros(1), s)[0])
                         for i in range(-h, h + 1))
            r = 1
            while h * float(pixel_integrated_gaussian(np.array([r * 1.0]), np.zeros(1), s)[0]) > 0.05 * inside:
                r += 1
            assert blend_reach(roi, s) == h + r
    assert blend_reach(3, (0.5, 0.85)) == blend_reach(3, 0.85)
    assert blend_reach(3, None) == blend_reach(3, 1.0)


def test_neighbour_flags_chebyshev():
    x = np.array([10, 13, 30, 50, 52])
    y = np.array([10, 12, 30, 52, 56])
    assert neighbour_flags(x, y, 3).tolist() == [BLENDED, BLENDED, 0, 0, 0]
    assert neighbour_flags(x, y, 4).tolist() == [BLENDED, BLENDED, 0, BLENDED, BLENDED]
    assert neighbour_flags([1], [1], 3).tolist() == [0]


def test_secondary_peaks_need_prominence():
    """A second peak counts when it rises above the valley to the centre; a shoulder, a plateau or wing noise do not."""
    n, m = 4, 11
    w = np.zeros((n, m, m))
    c = m // 2
    w[:, c, c] = 1000.0
    w[0, c, c + 2], w[0, c, c + 1] = 800.0, 200.0  # a clear second star 2 px away
    w[1, c, c + 2], w[1, c, c + 1] = 800.0, 790.0  # a shoulder: no valley
    w[2, c - 1 : c + 2, c - 1 : c + 2] = 1000.0  # a saturated plateau
    w[3, c + 5, c + 5] = 900.0  # outside the window's interior: not tested
    usable = np.ones(w.shape, bool)
    assert secondary_peak_flags(w, usable, 50.0, 10.0).tolist() == [BLENDED, 0, 0, 0]
    # below the detection level: not a source
    assert secondary_peak_flags(w[:1], usable[:1], 900.0, 10.0).tolist() == [0]
    # masked pixels can not be a source
    u = usable[:1].copy()
    u[0, c, c + 2] = False
    assert secondary_peak_flags(w[:1], u, 50.0, 10.0).tolist() == [0]


def test_psf_fit_recovers_flux_and_position():
    psf = PixelGaussian(0.85)
    x0 = np.array([0.3, -0.45, 0.0])
    y0 = np.array([-0.2, 0.1, 0.49])
    rois = 5e4 * psf.stamp(x0, y0, 5)
    model, ok, params = psf_fit(rois, np.ones(rois.shape, bool), 0.85, 10.0)
    assert ok.all()
    np.testing.assert_allclose(params[:, 1], x0, atol=1e-6)
    np.testing.assert_allclose(params[:, 2], y0, atol=1e-6)
    np.testing.assert_allclose(params[:, 0], 5e4, rtol=1e-6)
    np.testing.assert_allclose(model, rois, atol=1e-3)


def test_residual_and_shape_statistics_under_the_null():
    """Single stars with Gaussian noise: chi2 and the shape statistic follow their distributions (mean dof, 3)."""
    rng = np.random.default_rng(0)
    n, k, s, noise = 4000, 5, 0.85, 14.0
    x0, y0 = rng.uniform(-0.5, 0.5, (2, n))
    mu = 1e4 * PixelGaussian(s).stamp(x0, y0, k)
    rois = mu + np.sqrt(noise**2 + mu) * rng.standard_normal(mu.shape)
    kept = np.ones(rois.shape, bool)
    m, ok, params = psf_fit(rois, kept, s, noise)
    var = noise**2 + np.maximum(m, 0)
    chi2 = ((rois - m) ** 2 / var).sum(axis=(1, 2))
    assert ok.all() and abs(chi2.mean() - (k * k - 3)) < 0.5
    coef, fisher = shape_chi2(rois, kept, s, params, 1.0 / var)
    sh = np.einsum("np,npq,nq->n", coef, fisher, coef)
    assert abs(np.nanmean(sh) - 3.0) < 0.25
    assert np.mean(sh > chdtri(3, 0.01)) < 0.02
    flags, eps = psf_residual_flags(rois, kept, s, noise, min_calibrators=10**9)
    assert eps == pytest.approx(0.02)
    assert np.mean(flags != 0) < 0.03


def test_residual_flags_catch_a_star_inside_the_roi():
    """A second equal star 1 px away inside a 5 x 5 window: flagged; the same flux in one star: not."""
    rng = np.random.default_rng(1)
    psf = PixelGaussian(0.85)
    n = 200
    th = rng.uniform(0, 2 * np.pi, n)
    a = 1e4 * psf.stamp(np.zeros(n), np.zeros(n), 5)
    b = 1e4 * psf.stamp(np.cos(th), np.sin(th), 5)
    noise = 14.0
    pair = a + b + np.sqrt(noise**2 + a + b) * rng.standard_normal(a.shape)
    one = 2 * a + np.sqrt(noise**2 + 2 * a) * rng.standard_normal(a.shape)
    kept = np.ones(a.shape, bool)
    fp, _ = psf_residual_flags(pair, kept, 0.85, noise, min_calibrators=10**9)
    fo, _ = psf_residual_flags(one, kept, 0.85, noise, min_calibrators=10**9)
    assert np.mean(fp == PSF_MISMATCH) > 0.95
    assert np.mean(fo == PSF_MISMATCH) < 0.03
    # nothing without a PSF radius
    assert not psf_residual_flags(pair, kept, None, noise)[0].any()


def test_low_snr_flags():
    assert low_snr_flags([0.5, 3.49, 3.5, 100.0, np.nan], 3.5).tolist() == [int(Flag.LOW_SNR)] * 2 + [0, 0] + [
        int(Flag.LOW_SNR)]
    assert not low_snr_flags([0.1, 2.0], 0.0).any()


def test_frame_psf_sigma_recovers_the_radius():
    """Bright isolated stars give the PSF radius within 2%; half of them 1 px pairs move it by < 3%; too few: None."""
    rng = np.random.default_rng(2)
    n, noise = 80, 14.0
    kept = np.ones((n, 5, 5), bool)
    for s in (0.6, 0.85, 1.5):
        x0, y0 = rng.uniform(-0.5, 0.5, (2, n))
        flux = 10 ** rng.uniform(3.5, 4.7, n)
        mu = flux[:, None, None] * PixelGaussian(s).stamp(x0, y0, 5)
        # every other ROI a second equal star 1 px away (merged pairs, the widest ROIs)
        th = rng.uniform(0, 2 * np.pi, n)
        mu2 = mu + np.where(np.arange(n)[:, None, None] % 2 == 1,
                            flux[:, None, None] * PixelGaussian(s).stamp(x0 + np.cos(th), y0 + np.sin(th), 5), 0.0)
        for m, tol in ((mu, 0.02), (mu2, 0.03)):
            rois = m + np.sqrt(noise**2 + m) * rng.standard_normal(m.shape)
            if m is mu:
                assert frame_psf_sigma(rois, kept, noise, quantile=0.5) == pytest.approx(s, rel=tol)
            assert frame_psf_sigma(rois, kept, noise) == pytest.approx(s, rel=tol)
    assert frame_psf_sigma(rois[:4], kept[:4], noise) is None
    assert frame_psf_sigma(rois, kept, noise, calibrate=np.zeros(n, bool)) is None
