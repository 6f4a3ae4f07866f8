"""cog (Eq. 32) and cog_threshold."""

from __future__ import annotations

import numpy as np
import pytest
from centroid_util import clean_grid

from startrack import theory
from startrack.centroid import estimate_with_flags, get_centroider
from startrack.errors import ParameterError
from startrack.flags import Flag


@pytest.mark.parametrize("sigma", [0.3, 0.45, 0.6, 0.85, 1.5])
@pytest.mark.parametrize("k", [3, 5, 7])
def test_cog_bias_is_exactly_the_systematic_error(sigma, k):
    rois, X, Y = clean_grid(sigma, k, n_side=11)
    xy = get_centroider("cog")(rois)
    np.testing.assert_allclose(xy[:, 0] - X, theory.systematic_error(X, sigma, k), atol=1e-12)
    np.testing.assert_allclose(xy[:, 1] - Y, theory.systematic_error(Y, sigma, k), atol=1e-12)


def _threshold_reference(roi, thr, subtract):
    """Brute force, pixel by pixel."""
    k = roi.shape[0]
    sx = sy = s = 0.0
    for j in range(k):
        for i in range(k):
            v = roi[j, i]
            if v > thr:
                w = v - thr if subtract else v
                sx += (i - k // 2) * w
                sy += (j - k // 2) * w
                s += w
    return (sx / s, sy / s) if s > 0 else (np.nan, np.nan)


@pytest.mark.parametrize("subtract", [False, True])
def test_cog_threshold_matches_brute_force(subtract):
    rng = np.random.default_rng(5)
    rois = rng.normal(20.0, 30.0, (20, 5, 5))
    est = get_centroider("cog_threshold", threshold=25.0, subtract=subtract)
    xy = est(rois)
    ref = np.array([_threshold_reference(r, 25.0, subtract) for r in rois])
    np.testing.assert_allclose(xy, ref, atol=1e-12)


def test_cog_threshold_default_is_three_read_noise():
    assert get_centroider("cog_threshold").threshold == 30.0
    assert get_centroider("cog_threshold", read_noise_e=4.0).threshold == 12.0
    assert get_centroider("cog_threshold", read_noise_e=4.0, n_sigma=4).threshold == 16.0
    assert get_centroider("cog_threshold", threshold=7.5).threshold == 7.5


def test_cog_threshold_nothing_above_threshold_is_nan_and_flagged():
    rois = np.full((2, 3, 3), 5.0)
    rois[1, 1, 1] = 100.0
    est = get_centroider("cog_threshold", threshold=10.0)
    xy, flags = estimate_with_flags(est, rois)
    assert np.isnan(xy[0]).all() and flags[0] & Flag.NONPOSITIVE_SUM
    np.testing.assert_array_equal(xy[1], [0.0, 0.0])
    assert flags[1] == 0


def test_cog_nonpositive_sum_flagged():
    rois = np.ones((2, 3, 3))
    rois[0] = -1.0
    xy, flags = estimate_with_flags(get_centroider("cog"), rois)
    assert np.isnan(xy[0]).all() and flags[0] & Flag.NONPOSITIVE_SUM
    np.testing.assert_array_equal(xy[1], [0.0, 0.0])


@pytest.mark.parametrize(
    "settings, param",
    [({"threshold": -1.0}, "threshold"), ({"read_noise_e": -1.0}, "read_noise_e"), ({"subtract": "yes"}, "subtract"),
     ({"n_sigma": 0}, "n_sigma")],
)
def test_cog_threshold_bad_settings(settings, param):
    with pytest.raises(ParameterError, match=param):
        get_centroider("cog_threshold", **settings)
