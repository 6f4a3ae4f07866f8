"""cog_lut (full correction, Eq. 28) and cog_linear (Eq. 42)."""

from __future__ import annotations

import numpy as np
import pytest
from centroid_util import clean_grid, tracking_rois

from startrack import theory
from startrack.centroid import estimate_with_flags, get_centroider
from startrack.errors import CalibrationError, ParameterError
from startrack.flags import Flag
from startrack.lut import Lut, model_lut
from startrack.psf import PixelGaussian


@pytest.mark.parametrize("sigma", [0.45, 0.5, 0.6, 0.85, 1.2, 1.5])
@pytest.mark.parametrize("k", [3, 5, 7])
def test_cog_lut_recovers_noise_free_truth(sigma, k):
    # grid off the LUT nodes (41 x 7 centres over the central pixel)
    g = np.linspace(-0.5, 0.5, 41)
    X, Y = np.meshgrid(g, g[::6])
    X, Y = X.ravel(), Y.ravel()
    rois = 1e4 * PixelGaussian(sigma).stamp(X, Y, k)
    xy = get_centroider("cog_lut", sigma_psf=sigma, roi=k)(rois)
    np.testing.assert_allclose(xy[:, 0], X, atol=1e-6, rtol=0)
    np.testing.assert_allclose(xy[:, 1], Y, atol=1e-6, rtol=0)


def test_cog_lut_without_roi_builds_per_size():
    est = get_centroider("cog_lut", sigma_psf=0.7)
    for k in (3, 5):
        rois, X, Y = clean_grid(0.7, k, n_side=5)
        np.testing.assert_allclose(est(rois)[:, 0], X, atol=1e-6)


def test_cog_linear_matches_formula():
    rois, X, Y = clean_grid(0.85, 3, n_side=5)
    xc = get_centroider("cog")(rois)
    xl = get_centroider("cog_linear", sigma_psf=0.85, roi=3)(rois)
    fcut = theory.f_cut(0.85, 3, second_order=True)
    assert fcut == pytest.approx(-0.359, abs=5e-4)  # docs/paper_notes.md, "Conventions" (Linear correction)
    np.testing.assert_allclose(xl, xc / (1 + fcut), rtol=1e-12)


# Monte Carlo, tracking case (docs/paper_notes.md, "Conventions"): RMS of the x error against
# theory.centroid_error. 40000 trials: the relative standard error of an RMS is ~1/sqrt(2N) = 0.35%,
# so the 3% tolerance is ~8 standard errors; the paper's analytic expressions agree with Monte Carlo
# to ~1% at Np 1e4 (docs/paper_notes.md, "Checks the paper itself gives").
N_MC = 40000


@pytest.mark.parametrize("sigma", [0.6, 0.85])
@pytest.mark.parametrize(
    "name, correction", [("cog", "none"), ("cog_lut", "full"), ("cog_linear", "linear")]
)
def test_monte_carlo_rms_matches_theory(sigma, name, correction):
    rois, x0, _ = tracking_rois(N_MC, 1e4, sigma, 3, rng=11)
    settings = {} if name == "cog" else {"sigma_psf": sigma, "roi": 3}
    xy = get_centroider(name, **settings)(rois)
    rms = np.sqrt(np.mean((xy[:, 0] - x0) ** 2))
    expected = theory.centroid_error(1e4, sigma, 3, 10.0, correction)
    assert rms == pytest.approx(expected, rel=0.03)


def test_cog_lut_refuses_non_invertible_sigma():
    with pytest.raises(ParameterError, match="sigma_psf"):
        get_centroider("cog_lut", sigma_psf=0.4, roi=3)
    with pytest.raises(ParameterError, match="sigma_psf"):
        get_centroider("cog_lut", sigma_psf=0.4)(np.ones((1, 3, 3)))


@pytest.mark.parametrize("name", ["cog_lut", "cog_linear"])
@pytest.mark.parametrize("sigma", [0.0, -1.0, np.nan])
def test_bad_sigma(name, sigma):
    with pytest.raises(ParameterError, match="sigma_psf"):
        get_centroider(name, sigma_psf=sigma, roi=3)


def test_cog_lut_requires_sigma_or_lut():
    with pytest.raises(ParameterError, match="sigma_psf"):
        get_centroider("cog_lut", roi=3)


@pytest.mark.parametrize("name", ["cog_lut", "cog_linear"])
def test_roi_setting_must_match_batch(name):
    est = get_centroider(name, sigma_psf=0.6, roi=3)
    with pytest.raises(CalibrationError, match="roi"):
        est(np.ones((2, 5, 5)))


@pytest.mark.parametrize("name", ["cog_lut", "cog_linear"])
def test_even_roi_setting_rejected(name):
    with pytest.raises(ParameterError, match="roi"):
        get_centroider(name, sigma_psf=0.6, roi=4)


def test_lut_for_other_roi_or_estimator_rejected():
    lut5 = model_lut("cog", PixelGaussian(0.6), 5)
    with pytest.raises(CalibrationError):
        get_centroider("cog_lut", lut=lut5, roi=3)
    est = get_centroider("cog_lut", lut=lut5)  # ROI taken from the LUT
    with pytest.raises(CalibrationError, match="roi"):
        est(np.ones((1, 3, 3)))
    other = Lut(lut5.true, lut5.measured, "iwcog", 5)
    with pytest.raises(CalibrationError, match="iwcog"):
        get_centroider("cog_lut", lut=other)


def test_any_lut_object_is_accepted():
    class Halve:
        def apply(self, offsets):
            return np.asarray(offsets) / 2.0

    rois, X, Y = clean_grid(0.6, 3, n_side=3)
    est = get_centroider("cog_lut", lut=Halve())
    np.testing.assert_allclose(est(rois), get_centroider("cog")(rois) / 2.0)
    with pytest.raises(ParameterError, match="lut"):
        get_centroider("cog_lut", lut=object())


def test_extrapolation_flagged_not_clipped():
    # a spot centred beyond the table's measured range: extrapolated linearly, flagged
    lut = model_lut("cog", PixelGaussian(0.6), 3)
    est = get_centroider("cog_lut", lut=lut)
    rois = np.zeros((2, 3, 3))
    rois[0, 1, 2] = 1.0  # CoG = +1, the largest measured value the 3x3 table holds is < 1
    rois[1] = 1e4 * PixelGaussian(0.6).stamp([0.1], [0.0], 3)[0]
    xy, flags = estimate_with_flags(est, rois)
    lo, hi = lut.valid_range
    assert hi < 1.0
    slope = (lut.true[-1] - lut.true[-2]) / (lut.measured[-1] - lut.measured[-2])
    assert xy[0, 0] == pytest.approx(lut.true[-1] + (1.0 - hi) * slope)
    assert flags[0] & Flag.LUT_EXTRAPOLATED and not flags[1] & Flag.LUT_EXTRAPOLATED


def _interp_extrapolate(z, xp, fp):
    """Reference inverse: np.interp, continued linearly along the end segments (no clipping)."""
    out = np.interp(z, xp, fp)
    lo, hi = z < xp[0], z > xp[-1]
    out[lo] = fp[0] + (z[lo] - xp[0]) * (fp[1] - fp[0]) / (xp[1] - xp[0])
    out[hi] = fp[-1] + (z[hi] - xp[-1]) * (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return out


@pytest.mark.parametrize("sigma, k", [(0.45, 3), (0.6, 7), (1.5, 5)])
def test_cog_lut_inverse_is_interpolation_with_linear_extrapolation(sigma, k):
    # the one LUT inverse (Lut.invert, which cog_lut uses): linear between nodes, linear beyond them
    lut = model_lut("cog", PixelGaussian(sigma), k)
    rng = np.random.default_rng(1)
    z = np.concatenate([rng.uniform(-k / 2 - 1, k / 2 + 1, 20000), lut.measured])
    np.testing.assert_allclose(lut.invert(z), _interp_extrapolate(z, lut.measured, lut.true), atol=1e-13, rtol=0)
    np.testing.assert_array_equal(lut.invert(lut.measured), lut.true)  # nodes map exactly
    special = lut.invert(np.array([np.nan, np.inf, -np.inf]))
    assert np.isnan(special[0]) and special[1] == np.inf and special[2] == -np.inf
    # cog_lut gives the same numbers: ROIs whose x CoG is zz (two pixels of the centre row, weights 1 - f and f)
    h = k // 2
    zz = z[np.abs(z) < h][:2000]
    left = np.floor(zz).astype(int)
    i = np.arange(zz.size)
    rois = np.zeros((zz.size, k, k))
    rois[i, h, h + left] = 1.0 - (zz - left)
    rois[i, h, h + left + 1] = zz - left
    xy, flags = estimate_with_flags(get_centroider("cog_lut", lut=lut), rois)
    np.testing.assert_allclose(xy[:, 0], lut.invert(zz), atol=1e-12, rtol=0)
    lo, hi = lut.valid_range
    assert np.array_equal(flags & Flag.LUT_EXTRAPOLATED != 0, (zz < lo) | (zz > hi))


def test_cog_lut_equals_lut_apply():
    rois, _, _ = tracking_rois(2000, 1e3, 0.6, 3, rng=2)
    est = get_centroider("cog_lut", sigma_psf=0.6, roi=3)
    ref = est.lut_for(3).apply(get_centroider("cog")(rois))
    np.testing.assert_allclose(est(rois), ref, atol=1e-13)
