"""mle: maximum likelihood under Poisson + Gaussian pixel noise; reaches the CRLB."""

from __future__ import annotations

import numpy as np
import pytest
from centroid_util import clean_grid, tracking_rois

from startrack import theory
from startrack.centroid import estimate_with_flags, get_centroider
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.psf import PixelGaussian


@pytest.mark.parametrize("sigma", [0.45, 0.6, 1.0])
@pytest.mark.parametrize("k", [3, 7])
@pytest.mark.parametrize("background", ["free", 0.0])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_recovers_noise_free_truth(sigma, k, background, dtype):
    rois, X, Y = clean_grid(sigma, k, n_side=9)
    xy = get_centroider("mle", sigma_psf=sigma, background=background)(rois.astype(dtype))
    np.testing.assert_allclose(xy, np.stack([X, Y], 1), atol=1e-4 if dtype == np.float64 else 2e-4)


def test_recovers_flux_and_background():
    rois = 2e3 * PixelGaussian(0.7).stamp([0.1, -0.4], [0.3, 0.0], 7) + 7.5
    r = get_centroider("mle", sigma_psf=0.7).fit(rois)
    np.testing.assert_allclose(r["flux"], 2e3, rtol=1e-6)
    np.testing.assert_allclose(r["background"], 7.5, atol=1e-5)
    r0 = get_centroider("mle", sigma_psf=0.7, background=7.5).fit(rois)
    np.testing.assert_allclose(r0["xy"], [[0.1, 0.3], [-0.4, 0.0]], atol=1e-6)


# Monte Carlo against the CRLB (tracking case, sigma 0.6, 7x7, read noise 10 e-, no background).
# 20000 trials: relative SE of the RMS ~ 1/sqrt(2N) = 0.5%, far below the 5% / 8% allowed.
@pytest.mark.parametrize("n_photons, rel", [(1e4, 0.05), (2e3, 0.08)])
@pytest.mark.parametrize("background", ["free", 0.0])
def test_reaches_crlb(n_photons, rel, background):
    rois, x0, y0 = tracking_rois(20000, n_photons, 0.6, 7, rng=21)
    xy = get_centroider("mle", sigma_psf=0.6, read_noise_e=10.0, background=background)(rois)
    assert np.isfinite(xy).all()
    bound = theory.crlb(n_photons, 0.6, 10.0, average=True)
    for err in (xy[:, 0] - x0, xy[:, 1] - y0):
        rms = np.sqrt(np.mean(err**2))
        assert rms == pytest.approx(bound, rel=rel)
        assert abs(np.mean(err)) < 4 * rms / np.sqrt(err.size) + 1e-4  # unbiased


def test_fisher_matches_theory_on_a_large_roi():
    # x-y block of our Fisher matrix (flux known, no background) = theory's Winick bound at (x0, y0)
    x0, y0 = np.array([0.0, 0.3, -0.45]), np.array([0.0, -0.2, 0.1])
    est = get_centroider("mle", sigma_psf=0.8, read_noise_e=10.0, background=0.0)
    J = est.fisher_information(np.column_stack([x0, y0]), np.full(3, 5e3), roi=21)
    var_x = np.linalg.inv(J[:, :2, :2])[:, 0, 0]
    ref = theory.crlb(5e3, 0.8, 10.0, average=False, x0=x0, y0=y0)
    np.testing.assert_allclose(np.sqrt(var_x), ref, rtol=1e-6)


def test_fisher_information_is_what_fit_inverts_for_the_crlb():
    # the per-star bound of fit() is sqrt(diag(inv(J))) of fisher_information at the estimate, masked pixels left out;
    # 1200 stars: several blocks of the model's Fisher computation, each star as if alone
    rois, _, _ = tracking_rois(1200, 3e3, 0.6, 7, rng=8)
    mask = np.zeros(rois.shape, dtype=bool)
    mask[::7, 0, :] = True
    est = get_centroider("mle", sigma_psf=0.6, read_noise_e=10.0)
    r = est.fit(rois, mask)
    ok = np.isfinite(r["xy"]).all(axis=1)
    assert ok.mean() > 0.99
    J = est.fisher_information(r["xy"][ok], r["flux"][ok], r["background"][ok], roi=7, mask=mask[ok])
    assert J.shape == (ok.sum(), 4, 4)
    cov = np.linalg.inv(J)
    np.testing.assert_allclose(np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], 1)), r["crlb"][ok], rtol=1e-12)
    alone = est.fisher_information(r["xy"][ok][-3:], r["flux"][ok][-3:], r["background"][ok][-3:], roi=7,
                                   mask=mask[ok][-3:])
    np.testing.assert_allclose(alone, J[-3:], rtol=1e-13)
    # a masked pixel carries no information
    full = est.fisher_information(r["xy"][:1], r["flux"][:1], r["background"][:1], roi=7)
    assert full[0, 0, 0] > J[0, 0, 0]


def test_fisher_information_bad_input():
    est = get_centroider("mle", sigma_psf=0.6)
    with pytest.raises(ParameterError, match="background"):
        est.fisher_information([[0.0, 0.0]], [1e3], roi=7)  # the background is a fitted parameter: give it
    with pytest.raises(ShapeError, match="xy"):
        est.fisher_information([0.0, 0.0], [1e3], 0.0, roi=7)
    with pytest.raises(ShapeError, match="mask"):
        est.fisher_information([[0.0, 0.0]], [1e3], 0.0, roi=7, mask=np.zeros((1, 5, 5), dtype=bool))
    with pytest.raises(ParameterError, match="roi"):
        est.fisher_information([[0.0, 0.0]], [1e3], 0.0, roi=4)
    fixed = get_centroider("mle", sigma_psf=0.6, background=2.0)
    np.testing.assert_array_equal(fixed.fisher_information([[0.1, 0.2]], [1e3], roi=5),
                                  fixed.fisher_information([[0.1, 0.2]], [1e3], 2.0, roi=5))
    assert fixed.fisher_information([[0.1, 0.2]], [1e3], roi=5).shape == (1, 3, 3)


def test_per_star_crlb_predicts_the_scatter():
    # a fixed star observed many times: the reported CRLB equals the empirical scatter
    rng = np.random.default_rng(4)
    mean = 3e3 * PixelGaussian(0.6).stamp([0.27], [-0.1], 7)
    rois = rng.poisson(np.broadcast_to(mean, (20000, 7, 7))) + rng.normal(0, 10.0, (20000, 7, 7))
    r = get_centroider("mle", sigma_psf=0.6).fit(rois)
    assert np.std(r["xy"][:, 0]) == pytest.approx(np.median(r["crlb"][:, 0]), rel=0.03)
    assert np.std(r["xy"][:, 1]) == pytest.approx(np.median(r["crlb"][:, 1]), rel=0.03)
    np.testing.assert_allclose(get_centroider("mle", sigma_psf=0.6).crlb(rois[:5]), r["crlb"][:5])


def test_bad_rows_do_not_affect_the_rest():
    rois, _, _ = tracking_rois(5, 3e3, 0.6, 7, rng=6)
    good = get_centroider("mle", sigma_psf=0.6)(rois)
    bad = rois.copy()
    bad[1] = 0.0  # all zero
    bad[2] = -5.0  # non-positive sum
    bad[3] = 1e4 * PixelGaussian(0.6).stamp([3.6], [0.0], 7)[0]  # star outside the ROI
    xy, flags = estimate_with_flags(get_centroider("mle", sigma_psf=0.6, background=0.0), bad)
    assert flags[1] & Flag.ALL_MASKED and flags[2] & Flag.NONPOSITIVE_SUM
    assert flags[3] & (Flag.LEFT_ROI | Flag.FIT_FAILED)
    assert np.isnan(xy[1:4]).all()
    ok = get_centroider("mle", sigma_psf=0.6, background=0.0)(rois)
    np.testing.assert_allclose(xy[[0, 4]], ok[[0, 4]], atol=1e-12)
    assert np.isfinite(good).all()


def test_negative_pixels_are_fine():
    # faint star, strongly negative noise pixels: no clipping, no failure
    rois, x0, _ = tracking_rois(2000, 300, 0.6, 7, read_noise_e=10.0, rng=9)
    assert (rois < -20).any()
    xy = get_centroider("mle", sigma_psf=0.6, background=0.0)(rois)
    assert np.isfinite(xy).mean() > 0.99


def test_not_converged_is_nan_and_flagged():
    rois, _, _ = tracking_rois(4, 2e3, 0.6, 7, rng=3)
    xy, flags = estimate_with_flags(get_centroider("mle", sigma_psf=0.6, max_iter=1, tol=1e-12), rois)
    assert np.isnan(xy).all() and all(f & Flag.NOT_CONVERGED for f in flags)


@pytest.mark.parametrize(
    "settings, param",
    [({"sigma_psf": 0.0}, "sigma_psf"), ({"sigma_psf": -0.6}, "sigma_psf"),
     ({"sigma_psf": 0.6, "read_noise_e": -1.0}, "read_noise_e"),
     ({"sigma_psf": 0.6, "background": "fit"}, "background"),
     ({"sigma_psf": 0.6, "tol": 0.0}, "tol"), ({"sigma_psf": 0.6, "max_iter": 0.5}, "max_iter")],
)
def test_bad_settings(settings, param):
    with pytest.raises(ParameterError, match=param):
        get_centroider("mle", **settings)


def test_sigma_required():
    with pytest.raises(ParameterError, match="sigma_psf"):
        get_centroider("mle")


@pytest.mark.parametrize("sigma, k, n_photons", [(2.5, 3, 1e3), (1.5, 3, 50.0), (0.3, 7, 50.0)])
def test_hopeless_rois_fail_quietly(sigma, k, n_photons):
    # flat or invisible spots: rows may fail (NaN + flag) but never raise or warn (warnings are errors here)
    rois, _, _ = tracking_rois(500, n_photons, sigma, k, rng=5)
    for bg in ("free", 0.0):
        xy, flags = estimate_with_flags(get_centroider("mle", sigma_psf=sigma, background=bg), rois)
        bad = np.isnan(xy).any(axis=1)
        assert np.all(flags[bad] != 0)
