"""The Lut type: validation, compatibility, its one inverse, applying it with flags."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from startrack.centroid import get_centroider
from startrack.errors import CalibrationError, ParameterError
from startrack.flags import Flag
from startrack.lut import Lut, model_lut
from startrack.lut.table import PiecewiseLinear
from startrack.psf import PixelGaussian


def test_lut_validation():
    with pytest.raises(CalibrationError, match="non-finite"):
        Lut([0.0, 1.0], [0.0, np.nan], "cog", 3)
    with pytest.raises(CalibrationError, match="`measured` is not strictly increasing"):
        Lut([0.0, 0.5, 1.0], [0.0, 0.6, 0.6], "cog", 3)
    with pytest.raises(CalibrationError, match="equal length"):
        Lut([0.0, 1.0], [0.0, 0.5, 1.0], "cog", 3)
    with pytest.raises(ParameterError, match="`roi`"):
        Lut([0.0, 1.0], [0.0, 1.0], "cog", 4)
    with pytest.raises(CalibrationError, match="`estimator`"):
        Lut([0.0, 1.0], [0.0, 1.0], "", 3)


def test_lut_applied_to_other_roi_or_estimator(model06):
    with pytest.raises(CalibrationError, match="ROI 3 cannot be applied to estimator 'cog', ROI 5"):
        model06.check_compatible("cog", 5)
    with pytest.raises(CalibrationError, match="estimator 'cog'.*estimator 'iwcog'"):
        model06.check_compatible("iwcog", 3)
    with pytest.raises(CalibrationError):
        get_centroider("cog_lut", lut=model06, roi=5)
    est = get_centroider("cog_lut", lut=model06)
    with pytest.raises(CalibrationError):
        est(np.ones((1, 5, 5)))


def test_apply_vectorised_dtype_and_flags(model06):
    z = np.array([[0.1, -0.2], [0.95, 0.0], [np.nan, 0.3]], dtype=np.float32)
    out, flags = model06.apply_with_flags(z)
    assert out.dtype == np.float32 and out.shape == (3, 2) and np.isnan(out[2, 0])
    np.testing.assert_allclose(out[0], model06.invert(z[0].astype(float)), rtol=1e-6)
    assert flags.tolist() == [0, int(Flag.LUT_EXTRAPOLATED), 0]


def test_inverse_segment_search_paths_agree():
    # the bucket index and the binary-search fallback (tables too uneven for buckets) give the same numbers
    lut = model_lut("cog", PixelGaussian(0.45), 5)
    z = np.concatenate([np.random.default_rng(2).uniform(-4.0, 4.0, 5000), lut.measured, [np.nan, np.inf, -np.inf]])
    fast = PiecewiseLinear(lut.measured, lut.true)
    slow = PiecewiseLinear(lut.measured, lut.true, max_buckets=0)
    assert fast.buckets is not None and slow.buckets is None
    a, b = fast(z), slow(z)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(a[:-3], b[:-3], atol=1e-13, rtol=0)
    assert a[-2] == b[-2] == np.inf and a[-1] == b[-1] == -np.inf
    np.testing.assert_array_equal(fast(lut.measured), lut.true)
    np.testing.assert_array_equal(slow(lut.measured), lut.true)


def test_inverse_of_an_uneven_table():
    # nodes 1e-7 px apart beside nodes 1 px apart: more buckets than allowed, binary search; still exact
    true = np.array([-1.0, 0.0, 1e-7, 1.0, 2.0])
    meas = np.array([-2.0, 0.0, 1e-7, 0.5, 3.0])
    lut = Lut(true, meas, "cog", 3)
    z = np.array([-3.0, -1.0, 5e-8, 0.25, 0.5, 1.75, 4.0])
    expected = [-1.5, -0.5, 5e-8, 0.5 + 0.5e-7 * (1 - 0.5), 1.0, 1.5, 2.4]
    np.testing.assert_allclose(lut.invert(z), expected, atol=1e-7, rtol=0)
    np.testing.assert_allclose(lut.forward(lut.invert(z)), z, atol=1e-12, rtol=0)
    assert lut.extrapolated(z).tolist() == [True, False, False, False, False, False, True]


def test_invert_shapes_scalars_and_pickling(model06):
    assert isinstance(model06.invert(0.1), float) and model06.invert(0.1) == model06.invert([0.1])[0]
    z = np.random.default_rng(3).uniform(-0.6, 0.6, (4, 5, 2))
    np.testing.assert_array_equal(model06.invert(z), model06.invert(z.ravel()).reshape(z.shape))
    assert model06.extrapolated(z).shape == (4,)
    lut = Lut(model06.true, model06.measured, "cog", 3, model06.meta)
    size = len(pickle.dumps(lut))
    lut.invert(z)
    lut.forward(z)
    assert len(pickle.dumps(lut)) == size  # the inverse built on first use is not pickled...
    back = pickle.loads(pickle.dumps(lut))
    np.testing.assert_array_equal(back.invert(z), model06.invert(z))  # ...and is rebuilt after loading
    np.testing.assert_array_equal(back.forward(z), model06.forward(z))
