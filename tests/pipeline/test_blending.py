"""BLENDED and LOW_SNR in the pipeline: close pairs, crowded fields, noise peaks, isolated stars.

Frames are float, background 100 e- plus Gaussian read and shot noise, stars
rendered exactly (``startrack.rendering.mean_signal``); the references are
the true positions.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from startrack.acquire.quality import blend_reach, low_snr_flags, neighbour_flags, secondary_peak_flags
from startrack.flags import BLEND_SUSPECT, Flag
from startrack.pipeline import process_frame, process_frames
from startrack.pipeline.settings import PipelineSettings
from startrack.psf import PixelGaussian
from startrack.rendering import mean_signal
from startrack.table import Table

BLENDED = int(Flag.BLENDED)
#: a resolved or unresolved neighbour: what the 0.1 px guarantee is about
SUSPECT = int(BLEND_SUSPECT)
LOW_SNR = int(Flag.LOW_SNR)
SIGMA = 0.85
NOISE = np.sqrt(10.0**2 + 100.0)


def _frame(x, y, flux, shape, rng, sigma=SIGMA):
    t = Table({"x": np.asarray(x, float), "y": np.asarray(y, float), "flux_e": np.broadcast_to(flux, len(x)) * 1.0})
    s = mean_signal(t, PixelGaussian(sigma), shape)[0]
    return 100.0 + s + np.sqrt(NOISE**2 + s) * rng.standard_normal(shape)


def _pairs(n, sep, rng, flux=1e4, cell=32):
    """n pairs in every other cell of a grid (the others get isolated stars, see _frame_with_singles)."""
    g = int(np.ceil(np.sqrt(2 * n)))
    c = np.arange(2 * n)
    cx = (c % g) * cell + cell / 2 + rng.uniform(-0.5, 0.5, 2 * n)
    cy = (c // g) * cell + cell / 2 + rng.uniform(-0.5, 0.5, 2 * n)
    ax, ay = cx[0::2], cy[0::2]
    th = rng.uniform(0, 2 * np.pi, n)
    bx, by = ax + sep * np.cos(th), ay + sep * np.sin(th)
    return ax, ay, bx, by, (g * cell, g * cell), np.stack([cx[1::2], cy[1::2]], 1)


def _flags(t):
    return np.asarray(t["flags"], dtype=np.int64)


def test_two_stars_2px_apart_roi3_are_blended():
    """Two equal stars 2 px apart with ROI 3: every detection near them carries BLENDED (it was NONE)."""
    rng = np.random.default_rng(3)
    ax, ay, bx, by, shape, lone = _pairs(100, 2.0, rng)
    f = _frame(np.r_[ax, bx, lone[:, 0]], np.r_[ay, by, lone[:, 1]], 1e4, shape, rng)
    for est in ("cog", "cog_lut", "mle"):
        t = process_frame(f, estimator=est, roi=3, sigma_psf=SIGMA)
        d, _ = cKDTree(np.stack([ax, ay], 1)).query(t.xy())
        at_pair = d < 3.0
        assert at_pair.sum() >= 100
        assert np.all(_flags(t)[at_pair] & SUSPECT), est


def test_two_stars_2px_apart_roi3_blended_without_sigma():
    """Without sigma_psf (no PSF fit), the second maximum hidden by the search's merge still flags the pair."""
    rng = np.random.default_rng(4)
    f = np.full((40, 40), 100.0) + NOISE * rng.standard_normal((40, 40))
    f += mean_signal(Table({"x": [20.0, 22.0], "y": [20.0, 20.0], "flux_e": [2e4, 2e4]}), PixelGaussian(0.6),
                     (40, 40))[0]
    t = process_frame(f, estimator="cog", roi=3)
    assert len(t) == 1 and t["flags"][0] & SUSPECT


def test_four_px_roi7_flagged_or_accurate():
    """4 px apart with ROI 7: each star is flagged, lost in its neighbour's flagged detection, or within 0.1 px."""
    rng = np.random.default_rng(5)
    ax, ay, bx, by, shape, lone = _pairs(100, 4.0, rng)
    truth = np.stack([np.r_[ax, bx, lone[:, 0]], np.r_[ay, by, lone[:, 1]]], 1)
    f = _frame(truth[:, 0], truth[:, 1], 1e4, shape, rng)
    for est in ("cog", "mle"):
        t = process_frame(f, estimator=est, roi=7, sigma_psf=SIGMA)
        clean = (_flags(t) & SUSPECT) == 0
        d, _ = cKDTree(truth).query(t.xy()[clean])
        assert np.all(d <= 0.1), (est, d.max())


def test_neighbour_shift_of_unflagged_pairs_below_0p1px():
    """A few hundred pairs at 1-8 px, ROI 3/5/7: no unflagged star is shifted > 0.1 px by its neighbour.

    The shift is the estimate with the neighbour minus the estimate without
    it, on the same noise (scripts/blend_study.py measures the full table).
    """
    rng = np.random.default_rng(6)
    worst = 0.0
    for sep in (1.0, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0):
        ax, ay, bx, by, shape, lone = _pairs(36, sep, rng)
        sa = mean_signal(Table({"x": np.r_[ax, lone[:, 0]], "y": np.r_[ay, lone[:, 1]], "flux_e": np.full(72, 1e4)}),
                         PixelGaussian(SIGMA), shape)[0]
        sb = mean_signal(Table({"x": bx, "y": by, "flux_e": np.full(36, 1e4)}), PixelGaussian(SIGMA), shape)[0]
        single = 100.0 + sa + np.sqrt(NOISE**2 + sa) * rng.standard_normal(shape)
        pair = single + sb + np.sqrt(sb) * rng.standard_normal(shape)
        for roi in (3, 5, 7):
            for est in ("cog", "mle"):
                tp = process_frame(pair, estimator=est, roi=roi, sigma_psf=SIGMA)
                ts = process_frame(single, estimator=est, roi=roi, sigma_psf=SIGMA)
                tp, ts = tp[np.all(np.isfinite(tp.xy()), 1)], ts[np.all(np.isfinite(ts.xy()), 1)]
                a = np.stack([ax, ay], 1)
                dp, ip = cKDTree(tp.xy()).query(a)
                ds, is_ = cKDTree(ts.xy()).query(a)
                # the first star's own detection: nearer to it than to its neighbour
                own = (dp < 2.0) & (dp < np.hypot(*(tp.xy()[ip] - np.stack([bx, by], 1)).T)) & (ds < 1.0)
                clean = own & ((_flags(tp)[ip] & SUSPECT) == 0)
                if clean.any():
                    shift = np.hypot(*(tp.xy()[ip[clean]] - ts.xy()[is_[clean]]).T)
                    worst = max(worst, float(shift.max()))
    assert worst <= 0.1


def test_crowded_frame_most_multi_star_detections_flagged():
    """3000 stars on 256 x 256 (sigma 0.85, ROI 3, 1e3-3e4 e-): detections with two or more true stars in the ROI.

    Measured: 63% of them carry BLENDED or PSF_MISMATCH (before: none); the others mostly
    hold a fainter second star about 1 px away (median flux ratio 0.22) at
    an SNR near 19, where one star and two are hard to tell apart. Asserted
    >= 45%.
    """
    rng = np.random.default_rng(7)
    shape = (256, 256)
    x, y = rng.uniform(2, 254, 3000), rng.uniform(2, 254, 3000)
    flux = 10 ** rng.uniform(3, 4.5, 3000)
    f = _frame(x, y, flux, shape, rng)
    t = process_frame(f, estimator="cog_lut", roi=3, sigma_psf=SIGMA)
    cx = np.asarray(t["roi_x"], float)
    cy = np.asarray(t["roi_y"], float)
    # two or more true stars inside the 3 x 3 ROI
    near = cKDTree(np.stack([x, y], 1)).query_ball_point(np.stack([cx, cy], 1), r=1.5, p=np.inf)
    multi = np.array([len(n) >= 2 for n in near])
    frac = float(np.mean((_flags(t)[multi] & SUSPECT) != 0))
    assert multi.sum() > 200
    assert frac >= 0.45, frac


def test_isolated_bright_stars_are_not_flagged():
    """A clean sparse field (300 stars >= 12 px apart, 1e3-1e5 e-): BLENDED on at most 1% (measured 0-0.3%)."""
    rng = np.random.default_rng(8)
    g = np.arange(20) * 25 + 12.0
    xx, yy = np.meshgrid(g, g)
    x = xx.ravel()[:300] + rng.uniform(-0.5, 0.5, 300)
    y = yy.ravel()[:300] + rng.uniform(-0.5, 0.5, 300)
    flux = 10 ** rng.uniform(3, 5, 300)
    f = _frame(x, y, flux, (500, 500), rng)
    for est, roi in (("cog_lut", 3), ("mle", 5), ("cog", 7)):
        t = process_frame(f, estimator=est, roi=roi, sigma_psf=SIGMA)
        d, _ = cKDTree(np.stack([x, y], 1)).query(t.xy())
        real = d < 1.0
        assert real.sum() >= 295
        fl = _flags(t)[real]
        assert np.mean((fl & SUSPECT) != 0) <= 0.01, (est, roi)
        assert not np.any(fl & LOW_SNR)


def test_noise_peak_is_low_snr():
    """A lone 6-sigma pixel on noise is detected and flagged LOW_SNR; a faint real star next to it is not."""
    rng = np.random.default_rng(9)
    f = _frame([40.2], [20.3], 600.0, (64, 64), rng)
    f[30, 10] = 100.0 + 6.0 * NOISE
    t = process_frame(f, estimator="cog", roi=3, sigma_psf=SIGMA)
    i_noise = int(np.argmin(np.hypot(t["roi_x"] - 10, t["roi_y"] - 30)))
    i_star = int(np.argmin(np.hypot(t["roi_x"] - 40, t["roi_y"] - 20)))
    assert t["flags"][i_noise] & LOW_SNR
    assert not t["flags"][i_star] & LOW_SNR
    t0 = process_frame(f, estimator="cog", roi=3, sigma_psf=SIGMA, min_snr=0)
    assert len(t0) == len(t) and not np.any(_flags(t0) & LOW_SNR)
    t9 = process_frames([f], estimator="cog", roi=3, sigma_psf=SIGMA, min_snr=1e9)[0]
    assert np.all(_flags(t9) & LOW_SNR)


def test_min_snr_setting_validated():
    assert PipelineSettings().min_snr == 3.5
    assert PipelineSettings(min_snr=0).min_snr == 0.0
    for bad in (-1, float("nan"), "3"):
        with pytest.raises(ValueError, match="min_snr"):
            PipelineSettings(min_snr=bad)


def test_flag_helpers():
    assert blend_reach(3, 0.85) == 3 and blend_reach(7, 0.85) == 6 and blend_reach(3) >= 2
    assert neighbour_flags([0, 3, 10], [0, 0, 0], 3).tolist() == [BLENDED, BLENDED, 0]
    assert low_snr_flags([1.0, 5.0, np.nan], 3.5).tolist() == [LOW_SNR, 0, LOW_SNR]
    # a second peak 2 px from the centre of a 9 x 9 window; a plateau does not count
    w = np.zeros((2, 9, 9))
    w[0, 4, 4], w[0, 4, 6], w[0, 4, 5] = 1000.0, 900.0, 300.0
    w[1, 3:6, 3:6] = 1000.0
    assert secondary_peak_flags(w, np.ones(w.shape, bool), 50.0, 10.0).tolist() == [BLENDED, 0]


#: the faintest equal stars (e- each) for which the 0.1 px guarantee is stated (3 x 3 SNR about 28)
FAINT_FLUX = 2000.0


def _unflagged_shifts(pair, single, ax, ay, bx, by, runs):
    """Neighbour shifts (px) of the first stars whose own detection in `pair` is not BLENDED, per (est, roi, sigma)."""
    out = []
    a = np.stack([ax, ay], 1)
    for est, roi, sg in runs:
        tp = process_frame(pair, estimator=est, roi=roi, sigma_psf=sg)
        ts = process_frame(single, estimator=est, roi=roi, sigma_psf=sg)
        tp, ts = tp[np.all(np.isfinite(tp.xy()), 1)], ts[np.all(np.isfinite(ts.xy()), 1)]
        dp, ip = cKDTree(tp.xy()).query(a)
        ds, is_ = cKDTree(ts.xy()).query(a)
        own = (dp < 2.0) & (dp <= np.hypot(*(tp.xy()[ip] - np.stack([bx, by], 1)).T)) & (ds < 1.0)
        clean = own & ((_flags(tp)[ip] & SUSPECT) == 0)
        out.append(np.hypot(*(tp.xy()[ip[clean]] - ts.xy()[is_[clean]]).T))
    return out


@pytest.mark.parametrize("sigma_known", [True, False])
def test_faint_close_pairs_unflagged_within_0p1px(sigma_known):
    """At 2000 e- per star, pairs 1-2 px apart: no unflagged star shifted > 0.1 px, with sigma_psf given and without.

    Below this flux the shape test loses the 1 px pairs (docs/blending.md:
    2% of them unflagged at 1500 e-, a third at 1000 e-).
    """
    rng = np.random.default_rng(9)
    runs = ([("cog_lut", 3, SIGMA), ("mle", 5, SIGMA), ("cog", 7, SIGMA)] if sigma_known
            else [("cog", 3, None), ("cog", 5, None), ("cog", 7, None)])
    for sep in (1.0, 1.5, 2.0):
        ax, ay, bx, by, shape, lone = _pairs(300, sep, rng)
        psf = PixelGaussian(SIGMA)
        sa = mean_signal(Table({"x": np.r_[ax, lone[:, 0]], "y": np.r_[ay, lone[:, 1]],
                                "flux_e": np.full(600, FAINT_FLUX)}), psf, shape)[0]
        sb = mean_signal(Table({"x": bx, "y": by, "flux_e": np.full(300, FAINT_FLUX)}), psf, shape)[0]
        single = 100.0 + sa + np.sqrt(NOISE**2 + sa) * rng.standard_normal(shape)
        pair = single + sb + np.sqrt(sb) * rng.standard_normal(shape)
        for (est, roi, _), shift in zip(runs, _unflagged_shifts(pair, single, ax, ay, bx, by, runs)):
            assert len(shift) == 0 or shift.max() <= 0.1, (sep, est, roi, shift.max())


@pytest.mark.parametrize("sigma_psf", [SIGMA, None])
def test_faint_isolated_stars_rarely_flagged(sigma_psf):
    """600 isolated stars of 2000 e- (sigma 0.85): BLENDED on at most 2% (measured 0.7% with the study's frames)."""
    rng = np.random.default_rng(10)
    g = np.arange(25) * 20 + 10.0
    xx, yy = np.meshgrid(g, g)
    x = xx.ravel()[:600] + rng.uniform(-0.5, 0.5, 600)
    y = yy.ravel()[:600] + rng.uniform(-0.5, 0.5, 600)
    f = _frame(x, y, FAINT_FLUX, (500, 500), rng)
    for est, roi in (("cog", 3), ("cog", 7)):
        t = process_frame(f, estimator=est, roi=roi, sigma_psf=sigma_psf)
        d, _ = cKDTree(np.stack([x, y], 1)).query(t.xy())
        real = d < 1.0
        assert real.sum() >= 590
        assert np.mean((_flags(t)[real] & SUSPECT) != 0) <= 0.02, (est, roi)


def test_isolated_bright_stars_without_sigma_are_not_flagged():
    """The sparse field of test_isolated_bright_stars_are_not_flagged with no sigma_psf: BLENDED on at most 1%."""
    rng = np.random.default_rng(8)
    g = np.arange(20) * 25 + 12.0
    xx, yy = np.meshgrid(g, g)
    x = xx.ravel()[:300] + rng.uniform(-0.5, 0.5, 300)
    y = yy.ravel()[:300] + rng.uniform(-0.5, 0.5, 300)
    f = _frame(x, y, 10 ** rng.uniform(3, 5, 300), (500, 500), rng)
    for roi in (3, 5, 7):
        t = process_frame(f, estimator="cog", roi=roi)
        d, _ = cKDTree(np.stack([x, y], 1)).query(t.xy())
        real = d < 1.0
        assert real.sum() >= 295
        assert np.mean((_flags(t)[real] & SUSPECT) != 0) <= 0.01, roi


def test_psf_check_off_skips_only_the_single_psf_test():
    """psf_check=False: no PSF_MISMATCH, the resolved-source tests (BLENDED) still run; a bad value is refused."""
    from startrack.detector import Detector
    from startrack.errors import ParameterError
    from startrack.psf import PixelGaussian
    from startrack.rendering import render
    from startrack.table import Table

    det = Detector((64, 96), read_noise_e=10.0, offset_adu=100.0)
    stars = Table({"x": [20.0, 21.0, 60.0, 63.0], "y": [30.0, 30.3, 30.0, 30.0], "flux_e": [2e4, 2e4, 2e4, 2e4]})
    frame, _ = render(stars, PixelGaussian(0.85), det, rng=3)
    on = process_frame(frame, estimator="cog", roi=3, sigma_psf=0.85)
    off = process_frame(frame, estimator="cog", roi=3, sigma_psf=0.85, psf_check=False)
    f_on, f_off = _flags(on), _flags(off)
    assert np.any(f_on & int(Flag.PSF_MISMATCH))          # the unresolved 1 px pair
    assert not np.any(f_off & int(Flag.PSF_MISMATCH))
    assert np.any(f_off & int(Flag.BLENDED))              # the 3 px pair is resolved: BLENDED either way
    np.testing.assert_array_equal(np.asarray(on["x"]), np.asarray(off["x"]))
    with pytest.raises(ParameterError, match="`psf_check`"):
        process_frame(frame, psf_check="yes")
