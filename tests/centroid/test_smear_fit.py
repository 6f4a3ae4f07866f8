"""Streak-aware centroiding: mle / lsq with smear_px and the moment-based streak_cog."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.centroid import Lsq, Mle, StreakCog, get_centroider, streak_roi_size
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.psf import PixelGaussian
from startrack.theory import smeared_crlb, smeared_spot

SIGMA = 0.6


def streaks(n, n_photons, d, k, rng, rn=10.0):
    """Noisy smeared ROIs from the model (Poisson + read noise) and their mid-exposure truth."""
    x0 = rng.uniform(-0.5, 0.5, n)
    y0 = rng.uniform(-0.5, 0.5, n)
    mu = n_photons * smeared_spot(x0, y0, d, k, SIGMA, deriv=False)
    return rng.poisson(mu) + rn * rng.standard_normal(mu.shape), np.stack([x0, y0], axis=1)


@pytest.mark.parametrize("d", [(8.0, 3.0), (0.0, -6.0), (11.0, -9.0)])
@pytest.mark.parametrize("cls", [Mle, Lsq])
def test_noise_free_streak_recovered(cls, d):
    k = streak_roi_size(d, SIGMA)
    rois = 1e4 * smeared_spot([0.3, -0.45], [-0.2, 0.1], d, k, SIGMA, deriv=False)
    r = cls(sigma_psf=SIGMA, smear_px=d).fit(rois)
    np.testing.assert_allclose(r["xy"], [[0.3, -0.2], [-0.45, 0.1]], atol=1e-5)
    np.testing.assert_allclose(r["smear_px"], [d, d])
    f = cls(sigma_psf=SIGMA, smear_px="fit").fit(rois)
    np.testing.assert_allclose(f["xy"], [[0.3, -0.2], [-0.45, 0.1]], atol=1e-5)
    got = f["smear_px"]
    assert np.all(got[:, 0] >= 0)  # a streak and its reverse give the same image: reported with dx >= 0
    sign = np.where(got @ np.array(d) >= 0, 1.0, -1.0)[:, None]
    np.testing.assert_allclose(got * sign, [d, d], atol=1e-4)
    assert np.all(r["flags"] == 0) and np.all(f["flags"] == 0)


def test_per_roi_smear_matches_single_fits():
    rng = np.random.default_rng(4)
    d = np.array([[6.0, 1.0], [-3.0, 4.0], [0.0, 0.0], [9.0, -2.0]])
    k = int(streak_roi_size(d, SIGMA).max())
    x0, y0 = rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.5, 0.5, 4)
    rois = smeared_spot(x0, y0, d, k, SIGMA, deriv=False) * 1e4 + rng.normal(0, 10, (4, k, k))
    both = Mle(sigma_psf=SIGMA, smear_px=d).fit(rois)
    for i in range(4):
        one = Mle(sigma_psf=SIGMA, smear_px=d[i]).fit(rois[i : i + 1])
        np.testing.assert_allclose(both["xy"][i], one["xy"][0], atol=1e-6)
        np.testing.assert_allclose(both["crlb_streak"][i], one["crlb_streak"][0], rtol=1e-6)
    # the call-time setting overrides the constructor's
    np.testing.assert_allclose(Mle(sigma_psf=SIGMA).fit(rois, smear_px=d)["xy"], both["xy"])


def test_static_path_unchanged_and_zero_smear_is_static():
    rng = np.random.default_rng(2)
    x0, y0 = rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.5, 0.5, 50)
    rois = 1e4 * PixelGaussian(SIGMA).stamp(x0, y0, 7) + rng.normal(0, 10, (50, 7, 7))
    static = Mle(sigma_psf=SIGMA).fit(rois)
    assert "smear_px" not in static and repr(Mle(sigma_psf=SIGMA)).count("smear") == 0
    zero = Mle(sigma_psf=SIGMA, smear_px=(0.0, 0.0)).fit(rois)
    np.testing.assert_allclose(zero["xy"], static["xy"], atol=2e-4)  # both converged to tol 5e-4
    np.testing.assert_allclose(zero["crlb"], static["crlb"], rtol=1e-3)


def test_per_star_bound_is_the_smeared_fisher_bound():
    d = (9.0, 4.0)
    k = streak_roi_size(d, SIGMA)
    rois = 1e4 * smeared_spot([0.2], [-0.3], d, k, SIGMA, deriv=False)
    r = Mle(sigma_psf=SIGMA, smear_px=d, background=0.0).fit(rois)
    ref = smeared_crlb(1e4, SIGMA, 10.0, d, average=False, x0=0.2, y0=-0.3, roi=k, fit_flux=True)
    np.testing.assert_allclose(r["crlb_streak"][0], ref, rtol=1e-4)
    free = Mle(sigma_psf=SIGMA, smear_px=d).fit(rois)
    ref_b = smeared_crlb(1e4, SIGMA, 10.0, d, average=False, x0=0.2, y0=-0.3, roi=k, fit_flux=True,
                         fit_background=True)
    np.testing.assert_allclose(free["crlb_streak"][0], ref_b, rtol=1e-4)


def test_monte_carlo_reaches_the_smeared_bound():
    """400 streaks of 8 px at 30 deg, Np 1e4: RMS along / across within 12% of the smeared CRLB.

    The RMS of 400 trials has a relative standard error of about 1/sqrt(800) = 3.5%, so 12% is
    3.4 standard errors; docs/motion.md has the 2e4-trial numbers (within a few %).
    """
    rng = np.random.default_rng(11)
    d = 8.0 * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
    k = streak_roi_size(d, SIGMA)
    rois, truth = streaks(400, 1e4, d, k, rng)
    r = Mle(sigma_psf=SIGMA, smear_px=d).fit(rois, return_crlb=False)
    e = r["xy"] - truth
    ea, ec = d / 8.0, np.array([-d[1], d[0]]) / 8.0
    rms = np.sqrt([np.mean((e @ ea) ** 2), np.mean((e @ ec) ** 2)])
    bound = smeared_crlb(1e4, SIGMA, 10.0, d)
    assert np.all(np.abs(rms / bound - 1) < 0.12), rms / bound
    # the static model on the same streaks is far off along the streak
    s = Mle(sigma_psf=SIGMA).fit(rois, return_crlb=False)
    es = s["xy"] - truth
    assert np.sqrt(np.nanmean((es @ ea) ** 2)) > 2 * bound[0] or np.isnan(es).mean() > 0.2


def test_fit_smear_monte_carlo():
    rng = np.random.default_rng(12)
    d = np.array([10.0, -4.0])
    k = streak_roi_size(d, SIGMA)
    rois, truth = streaks(200, 1e4, d, k, rng)
    r = Mle(sigma_psf=SIGMA, smear_px="fit").fit(rois)
    ok = np.isfinite(r["xy"][:, 0])
    assert ok.mean() > 0.98
    err = r["smear_px"][ok] - d
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rms < 2.0 * np.nanmedian(r["smear_crlb"][ok], axis=0)), (rms, np.nanmedian(r["smear_crlb"], axis=0))
    assert np.all(np.abs(np.mean(err, axis=0)) < 0.05)


def test_streak_cut_flagged_not_dropped():
    rois = 1e4 * smeared_spot([0.4, 0.0], [0.0, 0.0], (8.0, 0.0), 9, SIGMA, deriv=False)  # right end cut
    r = Mle(sigma_psf=SIGMA, smear_px=(8.0, 0.0), tol=1e-7).fit(rois)
    assert np.all(r["flags"] & Flag.STREAK_CUT)
    big = 1e4 * smeared_spot([0.4], [0.0], (8.0, 0.0), streak_roi_size((8.0, 0.0), SIGMA), SIGMA, deriv=False)
    assert Mle(sigma_psf=SIGMA, smear_px=(8.0, 0.0)).fit(big)["flags"][0] == 0
    np.testing.assert_allclose(r["xy"], [[0.4, 0.0], [0.0, 0.0]], atol=1e-5)  # the cut is in the model


@pytest.mark.parametrize("bad", [(np.nan, 1.0), (1.0, np.inf), [[1.0, 2.0], [np.nan, 0.0]]])
@pytest.mark.parametrize("name", ["mle", "lsq", "streak_cog"])
def test_nan_or_inf_smear_refused(name, bad):
    with pytest.raises(ParameterError, match="smear_px"):
        get_centroider(name, sigma_psf=SIGMA, smear_px=bad)


@pytest.mark.parametrize("name", ["mle", "lsq", "streak_cog"])
def test_wrong_smear_shapes_refused(name):
    with pytest.raises(ShapeError, match="smear_px"):
        get_centroider(name, sigma_psf=SIGMA, smear_px=(1.0, 2.0, 3.0))
    with pytest.raises(ParameterError, match="smear_px"):
        get_centroider(name, sigma_psf=SIGMA, smear_px="auto")
    est = get_centroider(name, sigma_psf=SIGMA, smear_px=np.zeros((3, 2)))
    with pytest.raises(ShapeError, match="smear_px"):
        est(np.ones((2, 7, 7)))


def test_streak_roi_size():
    assert streak_roi_size((0.0, 0.0), 0.6) == 5
    assert streak_roi_size((20.0, 5.0), 0.6) == 25
    assert streak_roi_size((-30.0, 0.0), 1.0) == 37
    np.testing.assert_array_equal(streak_roi_size([[4.0, 0.0], [0.0, 10.0]], 0.6), [9, 15])
    # the size holds the streak: the smeared spot loses under 0.2% of its light at any mid-exposure offset
    for d in [(10.0, 0.0), (7.0, 7.0), (0.0, 25.0)]:
        k = streak_roi_size(d, 0.6)
        assert smeared_spot([0.5], [-0.5], d, k, 0.6, deriv=False).sum() > 0.998
    with pytest.raises(ParameterError):
        streak_roi_size((np.nan, 0.0), 0.6)


def test_streak_cog_noise_free_and_measured_streak():
    for d in [(8.0, 3.0), (0.0, 0.0), (-5.0, 12.0)]:
        k = streak_roi_size(d, SIGMA)
        rois = 1e4 * smeared_spot([0.3, 0.0], [-0.2, 0.0], d, k, SIGMA, deriv=False)
        xy = StreakCog(smear_px=d, sigma_psf=SIGMA)(rois)
        np.testing.assert_allclose(xy, [[0.3, -0.2], [0.0, 0.0]], atol=5e-3)  # windowed-CoG sampling bias (sigma 0.6)
        assert np.all(np.abs(xy[1]) < 1e-12)
    rois = 1e4 * smeared_spot([0.3], [-0.2], (10.0, 4.0), 21, SIGMA, deriv=False)
    r = StreakCog().fit(rois)
    assert abs(np.hypot(*r["smear_px"][0]) / np.hypot(10.0, 4.0) - 1) < 0.25
    assert abs(np.arctan2(r["smear_px"][0, 1], r["smear_px"][0, 0]) - np.arctan2(4.0, 10.0)) < 0.02


def test_streak_cog_monte_carlo_beats_cog():
    rng = np.random.default_rng(5)
    d = (10.0, 0.0)
    k = streak_roi_size(d, SIGMA)
    rois, truth = streaks(1000, 2e3, d, k, rng)
    bound = smeared_crlb(2e3, SIGMA, 10.0, d)
    e = StreakCog(smear_px=d, sigma_psf=SIGMA)(rois) - truth
    ec = get_centroider("cog")(rois) - truth
    rms, rms_cog = np.sqrt(np.mean(e**2, axis=0)), np.sqrt(np.mean(ec**2, axis=0))
    assert np.all(rms < 2.0 * bound), rms / bound
    assert np.all(rms < 0.7 * rms_cog)
    assert np.all(np.abs(e.mean(axis=0)) < 4 * rms / np.sqrt(1000))
