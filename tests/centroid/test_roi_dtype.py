"""The ROI batch check shared by every estimator refuses non-real ROIs (complex, object, text) by dtype."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from startrack.centroid import CENTROIDERS, estimate_with_flags, get_centroider
from startrack.errors import ParameterError
from startrack.psf import PixelGaussian

SETTINGS = {
    "cog_lut": {"sigma_psf": 0.8},
    "cog_linear": {"sigma_psf": 0.8},
    "cog_threshold": {"threshold": 5.0},
    "iwcog": {"sigma_psf": 0.8},
    "ilsqf": {"sigma_psf": 0.8},
    "lsq": {"sigma_psf": 0.8},
    "mle": {"sigma_psf": 0.8, "read_noise_e": 10.0},
}
ROIS = 5e3 * PixelGaussian(0.8).stamp([0.1, -0.2], [0.05, 0.3], 5) + 20.0


def _est(name):
    return get_centroider(name, **SETTINGS.get(name, {}))


@pytest.mark.parametrize("name", sorted(CENTROIDERS))
@pytest.mark.parametrize("dtype", [np.complex128, np.complex64, object, "U8"])
def test_non_real_rois_are_refused_by_every_estimator(name, dtype):
    bad = ROIS.astype(dtype)
    est = _est(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way to the error
        for call in (lambda: est(bad), lambda: estimate_with_flags(est, bad)):
            with pytest.raises(ParameterError, match=r"`rois` must hold real numbers.*dtype"):
                call()


@pytest.mark.parametrize("name", sorted(CENTROIDERS))
@pytest.mark.parametrize("dtype", [np.uint16, np.int32, np.float32, np.float64])
def test_real_dtypes_give_the_float64_result(name, dtype):
    est = _est(name)
    ref = est(np.round(ROIS).astype(np.float64))
    got = est(np.round(ROIS).astype(dtype))
    np.testing.assert_allclose(got, ref, atol=1e-5 if dtype == np.float32 else 1e-12)
