"""The model LUT (startrack.lut.model_lut): the estimator on noise-free ROIs, Eqs. 24 and 27."""

from __future__ import annotations

import numpy as np
import pytest
from lut_util import PSF06

from startrack import theory
from startrack.centroid import cog, get_centroider
from startrack.errors import CalibrationError, ParameterError
from startrack.lut import model_lut
from startrack.psf import PixelGaussian


@pytest.mark.parametrize("sigma", [0.45, 0.6, 0.85, 1.5])
@pytest.mark.parametrize("k", [3, 5, 7])
def test_model_lut_is_eq24(sigma, k):
    lut = model_lut("cog", PixelGaussian(sigma), k)
    ref = lut.true + theory.systematic_error(lut.true, sigma, k)  # f_lu = x0 + delta_tot (Eq. 27)
    np.testing.assert_allclose(lut.measured, ref, atol=1e-12)
    assert lut.method == "model" and lut.psf == {"type": "PixelGaussian", "sigma": sigma}
    assert lut.true_range == (-k / 2, k / 2)


def test_model_lut_roundtrip_off_nodes(model06):
    # noise-free CoG of spots at random (off-node) phases, corrected: 1e-6 px (linear interpolation of 2001 nodes)
    x0 = np.random.default_rng(3).uniform(-0.5, 0.5, (500, 2))
    z = cog(PSF06.stamp(x0[:, 0], x0[:, 1], 3))
    np.testing.assert_allclose(model06.apply(z), x0, atol=1e-6)


def test_model_lut_iwcog_has_its_own_scurve():
    lut = model_lut("iwcog", PSF06, 5, sigma_psf=0.6)
    cog_lut = model_lut("cog", PSF06, 5)
    x0 = np.random.default_rng(4).uniform(-0.5, 0.5, 300)
    est = get_centroider("iwcog", sigma_psf=0.6)
    z = est(PSF06.stamp(x0, np.zeros_like(x0), 5))[:, 0]
    np.testing.assert_allclose(lut.invert(z), x0, atol=2e-5)  # the estimator's own convergence tolerance
    assert np.max(np.abs(lut.forward(x0) - cog_lut.forward(x0))) > 1e-3  # not the CoG's S-curve
    assert lut.settings["sigma_psf"] == 0.6


def test_model_lut_threshold_needs_flux_and_y_phases():
    kw = dict(threshold=30.0, n_y_phases=9)
    lo = model_lut("cog_threshold", PSF06, 3, flux_e=1e3, half_range=0.5, **kw)
    hi = model_lut("cog_threshold", PSF06, 3, flux_e=1e5, half_range=0.5, **kw)
    x = np.linspace(-0.45, 0.45, 19)
    assert np.max(np.abs(lo.forward(x) - hi.forward(x))) > 1e-3  # the S-curve depends on the flux
    # brute force: mean over the same 9 y0 phases of the estimator at one x0
    est = get_centroider("cog_threshold", threshold=30.0)
    y0 = (np.arange(9) + 0.5) / 9 - 0.5
    x0 = 0.3
    ref = est(1e3 * PSF06.stamp(np.full(9, x0), y0, 3))[:, 0].mean()
    assert abs(lo.forward(x0) - ref) < 1e-5  # node spacing 0.0005 px
    assert lo.settings["flux_e"] == 1e3 and lo.settings["n_y_phases"] == 9
    # separable CoG: averaging over y0 changes nothing
    np.testing.assert_allclose(model_lut("cog", PSF06, 3, n_y_phases=5).measured, model_lut("cog", PSF06, 3).measured,
                               atol=1e-13)


def test_model_lut_not_invertible_says_where():
    # a faint star under a thresholded CoG: far from the centre only one pixel passes, the S-curve is flat
    with pytest.raises(CalibrationError, match=r"not invertible.*between true offsets -1\.5 and -1\.49"):
        model_lut("cog_threshold", PSF06, 3, flux_e=1e3, threshold=30.0)
    # the CoG's own S-curve stays strictly increasing even at sigma 0.25 (slope ~1e-3): no error
    assert np.all(np.diff(model_lut("cog", PixelGaussian(0.25), 3).measured) > 0)


def test_model_lut_bad_input():
    with pytest.raises(CalibrationError, match="`psf`"):
        model_lut("cog", None, 3)
    with pytest.raises(ParameterError, match="`roi`"):
        model_lut("cog", PSF06, 4)
    with pytest.raises(ParameterError, match="unknown estimator"):
        model_lut("nope", PSF06, 3)


def test_model_lut_takes_an_estimator_callable():
    # a callable gives the same table as its registered name; the LUT records its `name` or __name__
    by_name = model_lut("cog", PSF06, 3)
    by_callable = model_lut(cog, PSF06, 3)
    np.testing.assert_array_equal(by_callable.measured, by_name.measured)
    assert by_callable.estimator == "cog"

    class Halved:
        name = "half_cog"

        def __call__(self, rois, mask=None):
            return cog(rois) / 2.0

    half = model_lut(Halved(), PSF06, 3)
    assert half.estimator == "half_cog"
    np.testing.assert_allclose(half.measured, by_name.measured / 2.0, rtol=1e-12)
    iw = get_centroider("iwcog", sigma_psf=0.6)  # a ready estimator object: its class's `name`
    np.testing.assert_allclose(model_lut(iw, PSF06, 5).measured, model_lut("iwcog", PSF06, 5, sigma_psf=0.6).measured,
                               atol=1e-12)
    with pytest.raises(ParameterError, match="cannot be given with a callable"):
        model_lut(cog, PSF06, 3, threshold=3.0)
