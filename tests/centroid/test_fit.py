"""ilsqf (Nelder-Mead, per ROI) and lsq (batched least squares)."""

from __future__ import annotations

import numpy as np
import pytest
from centroid_util import clean_grid, tracking_rois

from startrack.centroid import estimate_with_flags, get_centroider
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.psf import PixelGaussian


@pytest.mark.parametrize("sigma", [0.45, 0.6, 1.2])
@pytest.mark.parametrize("k", [3, 7])
@pytest.mark.parametrize("background", [0.0, "free"])
def test_lsq_recovers_noise_free_truth(sigma, k, background):
    rois, X, Y = clean_grid(sigma, k, n_side=9)
    xy = get_centroider("lsq", sigma_psf=sigma, background=background)(rois)
    np.testing.assert_allclose(xy, np.stack([X, Y], 1), atol=1e-4)
    assert np.abs(xy - np.stack([X, Y], 1)).max() < 1e-8


def test_lsq_fits_background_and_flux():
    rois = 5e3 * PixelGaussian(0.8).stamp([0.2], [-0.3], 7) + 12.0
    r = get_centroider("lsq", sigma_psf=0.8, background="free").fit(rois)
    assert r["flux"][0] == pytest.approx(5e3, rel=1e-8)
    assert r["background"][0] == pytest.approx(12.0, abs=1e-6)


@pytest.mark.parametrize("k", [3, 7])
def test_ilsqf_recovers_noise_free_truth(k):
    rois, X, Y = clean_grid(0.6, k, n_side=3, half=0.45)  # few ROIs: Nelder-Mead is slow
    xy = get_centroider("ilsqf", sigma_psf=0.6)(rois)
    np.testing.assert_allclose(xy, np.stack([X, Y], 1), atol=1e-4)


def test_ilsqf_and_lsq_find_the_same_minimum():
    rois, _, _ = tracking_rois(6, 2e3, 0.6, 7, rng=3)
    a = get_centroider("ilsqf", sigma_psf=0.6, xatol=1e-9)(rois)
    b = get_centroider("lsq", sigma_psf=0.6)(rois)
    np.testing.assert_allclose(a, b, atol=1e-5)
    a = get_centroider("ilsqf", sigma_psf=0.6, background="free")(rois[:2])
    b = get_centroider("lsq", sigma_psf=0.6, background="free")(rois[:2])
    np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("name", ["lsq", "ilsqf"])
def test_fit_leaving_roi_is_nan_and_flagged(name):
    rois = 1e4 * PixelGaussian(0.6).stamp([2.9, 0.1], [0.0, 0.2], 5)  # first spot centred outside the 5x5 ROI
    xy, flags = estimate_with_flags(get_centroider(name, sigma_psf=0.6), rois)
    assert np.isnan(xy[0]).all() and flags[0] & (Flag.LEFT_ROI | Flag.FIT_FAILED)
    np.testing.assert_allclose(xy[1], [0.1, 0.2], atol=1e-4)
    assert flags[1] == 0


@pytest.mark.parametrize("name", ["lsq", "ilsqf"])
def test_not_converged_is_nan_and_flagged(name):
    rois, _, _ = tracking_rois(3, 2e3, 0.6, 5, rng=3)
    xy, flags = estimate_with_flags(get_centroider(name, sigma_psf=0.6, max_iter=1), rois)
    assert np.isnan(xy).all() and all(f & Flag.NOT_CONVERGED for f in flags)


@pytest.mark.parametrize("name", ["lsq", "ilsqf"])
@pytest.mark.parametrize(
    "settings, param",
    [({"sigma_psf": 0.0}, "sigma_psf"), ({"sigma_psf": 0.6, "background": "fit"}, "background"),
     ({"sigma_psf": 0.6, "background": np.nan}, "background"), ({"sigma_psf": 0.6, "max_iter": 0}, "max_iter")],
)
def test_bad_settings(name, settings, param):
    with pytest.raises(ParameterError, match=param):
        get_centroider(name, **settings)
