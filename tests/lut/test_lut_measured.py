"""The measured LUT (truth known) and its isotonic regression, at ROI level."""

from __future__ import annotations

import numpy as np
import pytest
from lut_util import PSF06, rms

from startrack.errors import CalibrationError, ParameterError
from startrack.lut import isotonic_increasing, measured_lut


def test_isotonic_matches_scipy():
    so = pytest.importorskip("scipy.optimize")
    if not hasattr(so, "isotonic_regression"):
        pytest.skip("scipy < 1.12 has no isotonic_regression")
    g = np.random.default_rng(5)
    y = np.cumsum(g.normal(0.05, 1.0, 200))
    w = g.uniform(0.5, 2.0, 200)
    fit, blocks = isotonic_increasing(y, w)
    ref = so.isotonic_regression(y, weights=w)
    np.testing.assert_allclose(fit, ref.x, atol=1e-12)
    np.testing.assert_array_equal(blocks, ref.blocks)


def test_measured_lut_reproduces_model_roi_level(model06, acq06):
    meas, true = acq06
    lut = measured_lut(meas, true, estimator="cog", roi=3, psf=PSF06)
    e = lut.error_against(model06)  # over the centre pixel [-1/2, 1/2]
    assert rms(e) < 0.001
    assert lut.method == "measured" and lut.n_samples > 7000 and lut.meta["n_dropped_range"] > 0  # wrong-ROI stars


def test_measured_lut_drops_and_counts_nan(acq06):
    meas, true = acq06
    m = meas.copy()
    m[:37, 0] = np.nan
    lut = measured_lut(m, true)
    assert lut.meta["n_dropped_nan"] == 37
    assert not np.isnan(meas).any()  # input not modified


def test_measured_lut_too_few_samples_says_how_many(acq06):
    meas, true = acq06
    with pytest.raises(CalibrationError, match=r"at least 2000 samples.*1000 stars"):
        measured_lut(meas[:300], true[:300], bins=100, min_per_bin=20)


def test_measured_lut_refuses_non_monotonic_with_where():
    # an S-curve z = x0 + 0.3 sin(2 pi x0) falls for |x0| > 0.35 (slope 1 + 0.6 pi cos(2 pi x0) < 0)
    g = np.random.default_rng(8)
    x0 = g.uniform(-0.5, 0.5, 20000)
    z = x0 + 0.3 * np.sin(2 * np.pi * x0) + g.normal(0, 0.005, x0.size)
    with pytest.raises(CalibrationError, match=r"not monotonic.*from -?0\.\d+ px at x0 = -?0\.(3[5-9]|4\d)"):
        measured_lut(z, x0, bins=50)
    # a slightly noisy but monotonic curve passes: small reversals are pooled, not refused
    zz = x0 + 0.05 * np.sin(2 * np.pi * x0) + g.normal(0, 0.05, x0.size)
    lut = measured_lut(zz, x0, bins=100, smoothing="none")
    assert np.all(np.diff(lut.measured) > 0)


def test_measured_lut_smoothing_options(model06, acq06):
    meas, true = acq06
    raw = measured_lut(meas, true, smoothing="none")
    assert raw.true.size <= 50 and rms(raw.error_against(model06)) < 0.002
    with pytest.raises(ParameterError, match="`smoothing`"):
        measured_lut(meas, true, smoothing="cubic")
    with pytest.raises(ParameterError, match="same shape"):
        measured_lut(meas, true[:10])
