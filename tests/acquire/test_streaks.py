"""Streak detection (startrack.acquire.streaks): kernels against brute force, filtered SNR, completeness, false rate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ndtr
from streaks_util import add_streaks, streak_frame

from startrack.acquire import find_maxima
from startrack.acquire.rois import streak_cut_flags, streak_roi_size
from startrack.acquire.streaks import (
    bank_threshold,
    check_smear,
    find_streaks,
    matched_kernel,
    roi_matched_snr,
    streak_bank,
    streak_stamp,
)
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.psf import PixelGaussian

SIGMA = 0.6


def _grid(size, spacing, rng):
    c = np.arange(spacing, size - spacing + 1, spacing, dtype=float)
    gx, gy = np.meshgrid(c, c)
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return xy + rng.uniform(-0.5, 0.5, xy.shape)


def _found(det_x, det_y, xy, smear, tol=1.5):
    length = math.hypot(*smear)
    e = np.asarray(smear) / length
    d = np.stack([det_x, det_y], axis=1)[:, None, :] - xy[None, :, :]
    along = np.abs(d[..., 0] * e[0] + d[..., 1] * e[1])
    across = np.abs(d[..., 0] * e[1] - d[..., 1] * e[0])
    return ((along <= length / 2 + tol) & (across <= tol)).any(axis=0)


# -- kernels ----------------------------------------------------------------------------------
@pytest.mark.parametrize("smear", [(0.0, 0.0), (10.0, 0.0), (7.0, -5.0), (0.5, 19.0)])
def test_stamp_is_the_time_average_of_static_stamps(smear):
    """Reference: 4000 static stamps at evenly spaced times (midpoint rule), far finer than the quadrature."""
    t = streak_stamp(smear, SIGMA, size=31)
    n = 4000
    u = (np.arange(n) + 0.5) / n - 0.5
    ref = PixelGaussian(SIGMA).stamp(u * smear[0], u * smear[1], 31).mean(axis=0)
    assert np.max(np.abs(t - ref)) < 1e-6 * ref.max()
    assert t.sum() == pytest.approx(1.0, abs=1e-6)


def test_matched_kernel_has_unit_norm_and_centre_on_mid_exposure():
    k = matched_kernel((10.0, 4.0), SIGMA)
    assert k.dtype == np.float32 and k.shape[0] % 2 == 1
    assert float(np.sum(k.astype(float) ** 2)) == pytest.approx(1.0, rel=1e-5)
    # symmetric about its centre pixel (the path is centred on mid-exposure)
    assert np.allclose(k, k[::-1, ::-1], atol=1e-7)
    assert not k.flags.writeable


def test_elliptical_kernel_is_the_product_of_its_axis_profiles():
    """Reference: erf differences per pixel (paper Eq. 4) per axis, from scipy directly."""
    from scipy.special import erf

    t = streak_stamp((0.0, 0.0), (0.6, 1.2), size=15)
    c = np.arange(15) - 7.0

    def prof(s):
        return 0.5 * (erf((c + 0.5) / (math.sqrt(2) * s)) - erf((c - 0.5) / (math.sqrt(2) * s)))

    assert np.allclose(t, np.outer(prof(1.2), prof(0.6)), atol=1e-12)


def test_bank_threshold_keeps_the_union_bound():
    assert bank_threshold(5.0, 1) == 5.0
    for m in (2, 10, 38):
        t = bank_threshold(5.0, m)
        assert m * ndtr(-t) == pytest.approx(ndtr(-5.0), rel=1e-9)
    assert bank_threshold(5.0, 2) < bank_threshold(5.0, 10) < bank_threshold(5.0, 100)


def test_bank_directions_follow_the_length():
    b = streak_bank(SIGMA, (3.0, 12.0))
    assert tuple(b[0]) == (0.0, 0.0)
    lengths = np.hypot(b[1:, 0], b[1:, 1])
    n3, n12 = np.count_nonzero(np.isclose(lengths, 3.0)), np.count_nonzero(np.isclose(lengths, 12.0))
    assert n12 > 3 * n3 >= 3
    angles = np.arctan2(b[1:, 1], b[1:, 0])
    assert np.all((angles >= 0) & (angles < np.pi))


# -- the filtered SNR and completeness -----------------------------------------------------------
def test_filtered_snr_of_a_streak_is_the_matched_snr():
    """On white noise of sigma 1, the SNR at a streak is Np ||T||_2 (mean over 100 streaks within 3 %)."""
    rng = np.random.default_rng(3)
    smear = (10.0, 3.0)
    xy = np.round(_grid(600, 60, rng))  # 81 streaks, mid-exposure on pixel centres
    t = streak_stamp(smear, SIGMA)
    flux = 60.0 / math.sqrt(float(np.sum(t * t)))  # expected SNR 60
    img = add_streaks(np.zeros((600, 600)), xy, flux, smear, SIGMA) + rng.normal(0, 1, (600, 600))
    s = find_streaks(img, 0.0, 5.0, smear_px=smear, sigma_psf=SIGMA)
    ok = _found(s.x, s.y, xy, smear, tol=0.5)
    assert ok.all() and len(s) == len(xy)  # one detection per streak, on its mid-exposure pixel
    assert np.mean(s.snr) == pytest.approx(60.0, rel=0.03)
    assert np.std(s.snr) == pytest.approx(1.0, rel=0.3)  # the noise of the filtered frame (plus its maximum)


def test_matched_filter_finds_faint_streaks_the_static_search_misses():
    """10 px streaks at 2.5 x F5 (sigma_psf 0.6, filtered SNR 7.0): >= 90 % found (expected about 97 %)."""
    rng = np.random.default_rng(11)
    size, smear = 512, (8.0, 6.0)
    noise = math.sqrt(100.0 + 25.0)
    f5 = 5 * noise / float(PixelGaussian(SIGMA).stamp(0, 0, 1)[0, 0, 0])
    xy = _grid(size, 40, rng)  # 144 streaks
    frame = streak_frame((size, size), xy, 2.5 * f5, smear, SIGMA, rng=rng)
    s = find_streaks(frame, 100.0, 5.0, smear_px=smear, sigma_psf=SIGMA)
    found = _found(s.x, s.y, xy, smear)
    assert found.mean() >= 0.90
    static = find_maxima(frame, 100.0 + 5.0 * noise)
    assert _found(static.x.astype(float), static.y.astype(float), xy, smear).mean() < 0.2
    bank = find_streaks(frame, 100.0, 5.0, smear_px="auto", sigma_psf=SIGMA)
    assert _found(bank.x, bank.y, xy, smear).mean() >= 0.7


def test_false_detections_are_no_more_than_the_static_search():
    """Noise-only frames at threshold 3 (many noise peaks, so the counts are meaningful).

    Static: local maxima of the raw frame above 3 sigma; the matched filter
    (one kernel) and the bank (threshold raised for its trials) must give no
    more; each count is hundreds, so a 10 % excess would be well outside
    the noise of the counts.
    """
    rng = np.random.default_rng(5)
    n_static = n_mf = n_bank = 0
    for _ in range(3):
        frame = rng.poisson(100.0, (384, 384)) + rng.normal(0, 5.0, (384, 384))
        sigma = math.sqrt(125.0)
        n_static += len(find_maxima(frame, 100 + 3.0 * sigma))
        n_mf += len(find_streaks(frame, 100.0, 3.0, smear_px=(10.0, 0.0), sigma_psf=SIGMA))
        n_bank += len(find_streaks(frame, 100.0, 3.0, smear_px="auto", sigma_psf=SIGMA, lengths=(6.0, 12.0)))
    assert n_static > 300
    assert n_mf <= n_static and n_bank <= n_static


def test_bank_finds_the_direction_and_length():
    rng = np.random.default_rng(8)
    smear = (12.0 * math.cos(1.0), 12.0 * math.sin(1.0))
    xy = _grid(300, 60, rng)
    img = add_streaks(np.zeros((300, 300)), xy, 2000.0, smear, SIGMA) + rng.normal(0, 1, (300, 300))
    s = find_streaks(img, 0.0, 5.0, smear_px="auto", sigma_psf=SIGMA, lengths=(6.0, 12.0, 24.0))
    assert len(s) == len(xy) and _found(s.x, s.y, xy, smear).all()
    ang = np.mod(np.arctan2(s.smear[:, 1], s.smear[:, 0]), np.pi)
    assert np.all(np.abs(ang - 1.0) < 0.15)
    assert np.allclose(np.hypot(s.smear[:, 0], s.smear[:, 1]), 12.0)
    assert s.threshold == pytest.approx(bank_threshold(5.0, s.n_filters))


def test_roi_matched_snr_agrees_with_the_search():
    rng = np.random.default_rng(2)
    smear = (10.0, 0.0)
    xy = np.array([[40.0, 40.0], [100.0, 60.0]])
    img = add_streaks(np.zeros((140, 140)), xy, 800.0, smear, SIGMA) + rng.normal(0, 2.0, (140, 140))
    s = find_streaks(img, 0.0, 5.0, smear_px=smear, sigma_psf=SIGMA)
    from startrack.acquire import extract_rois

    rois = extract_rois(img, s.x, s.y, 21)[0]
    snr = roi_matched_snr(rois, np.ones_like(rois, bool), smear, SIGMA, 2.0)
    assert np.allclose(snr, s.snr, rtol=0.05)  # the search divides by the measured noise, here by the true one


# -- ROIs and flags ----------------------------------------------------------------------------
def test_streak_roi_size():
    assert streak_roi_size(3, (10.0, 4.0)) == 13
    assert streak_roi_size(5, (-9.2, 1.0)) == 15
    assert streak_roi_size(3, np.array([[0.0, 0.0], [3.0, -20.0]])) == 23
    assert streak_roi_size(3, (0.0, 0.0)) == 3
    # with the PSF: the ends widened by 2 sigma fit with 1 px of slack per side
    assert streak_roi_size(3, (10.0, 4.0), 0.6) == 15  # ceil(10 + 2.4 + 2) = 15
    assert streak_roi_size(3, (10.0, 4.0), (0.6, 1.0)) == 17  # ceil(10 + 4 + 2) = 16 -> 17
    assert streak_roi_size(21, (10.0, 4.0), 0.6) == 31


def test_streak_cut_flag_for_a_streak_crossing_the_edge():
    shape = (100, 200)
    x = np.array([100.0, 4.0, 196.0, 100.0, 100.0])
    y = np.array([50.0, 50.0, 50.0, 2.0, 50.0])
    f = streak_cut_flags(x, y, (10.0, 6.0), shape, 13)
    cut = int(Flag.STREAK_CUT)
    assert f.tolist() == [0, cut, cut, cut, 0]
    # an ROI too small for the streak cuts it
    assert streak_cut_flags([100.0], [50.0], (10.0, 0.0), shape, 7).tolist() == [cut]
    # the PSF wings: an end 0.8 px inside the frame is cut with a margin of 1.2 px, not without
    assert streak_cut_flags([4.7], [50.0], (10.0, 0.0), shape, 15).tolist() == [0]
    assert streak_cut_flags([4.7], [50.0], (10.0, 0.0), shape, 15, margin_px=1.2).tolist() == [cut]


# -- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [(np.nan, 1.0), (1.0, np.inf), (-np.inf, 0.0)])
def test_nonfinite_smear_is_refused(bad):
    with pytest.raises(ParameterError, match="smear_px.*finite"):
        check_smear(bad)
    with pytest.raises(ParameterError, match="smear_px"):
        find_streaks(np.zeros((50, 50)), 0.0, smear_px=bad)
    with pytest.raises(ParameterError, match="smear_px"):
        streak_roi_size(3, bad)


@pytest.mark.parametrize("bad", ["fast", (1.0,), (1.0, 2.0, 3.0), None, {"dx": 1}])
def test_malformed_smear_is_refused(bad):
    with pytest.raises(ParameterError, match="smear_px"):
        find_streaks(np.zeros((50, 50)), 0.0, smear_px=bad)


@pytest.mark.parametrize("smear", [(60.0, 0.0), (0.0, -40.0), (100.0, 100.0)])
def test_streak_longer_than_the_frame_is_refused(smear):
    with pytest.raises(ParameterError, match=r"longer than the frame.*\(40, 60\)"):
        find_streaks(np.zeros((40, 60)), 0.0, smear_px=smear)


def test_find_streaks_on_a_constant_frame_is_empty():
    s = find_streaks(np.full((64, 64), 7.0), 7.0, smear_px=(5.0, 0.0))
    assert len(s) == 0 and s.smear.shape == (0, 2)
