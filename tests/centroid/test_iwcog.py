"""iwcog: iteratively weighted CoG."""

from __future__ import annotations

import numpy as np
import pytest
from centroid_util import tracking_rois
from scipy.special import erf

from startrack.centroid import estimate_with_flags, get_centroider
from startrack.errors import ParameterError
from startrack.flags import Flag


def _reference(roi, sigma_w, weight, tol, max_iter):
    """Per-ROI loop, weights written out pixel by pixel (independent of the vectorised code)."""
    k = roi.shape[0]
    c = np.arange(k) - k // 2
    s = roi.sum()
    x = (roi.sum(axis=0) * c).sum() / s
    y = (roi.sum(axis=1) * c).sum() / s
    for _ in range(max_iter):
        w = np.empty((k, k))
        for j in range(k):
            for i in range(k):
                if weight == "gauss":
                    w[j, i] = np.exp(-((c[i] - x) ** 2 + (c[j] - y) ** 2) / (2 * sigma_w**2))
                else:
                    r2 = np.sqrt(2) * sigma_w
                    fx = 0.5 * (erf((c[i] - x + 0.5) / r2) - erf((c[i] - x - 0.5) / r2))
                    fy = 0.5 * (erf((c[j] - y + 0.5) / r2) - erf((c[j] - y - 0.5) / r2))
                    w[j, i] = fx * fy
        iw = roi * w
        xn = (iw.sum(axis=0) * c).sum() / iw.sum()
        yn = (iw.sum(axis=1) * c).sum() / iw.sum()
        done = max(abs(xn - x), abs(yn - y)) < tol
        x, y = xn, yn
        if done:
            return x, y
    return np.nan, np.nan


@pytest.mark.parametrize("weight", ["pixel", "gauss"])
@pytest.mark.parametrize("sigma_w", [0.8, 0.8 * np.sqrt(2)])
@pytest.mark.parametrize("accelerate", [False, True])
def test_iwcog_matches_per_roi_reference(weight, sigma_w, accelerate):
    rois, _, _ = tracking_rois(12, 3e3, 0.8, 7, rng=4)
    est = get_centroider("iwcog", sigma_w=sigma_w, weight=weight, tol=1e-10, accelerate=accelerate)
    xy = est(rois)
    ref = np.array([_reference(r, sigma_w, weight, 1e-10, 200) for r in rois])
    # plain: the same iterates; accelerated: the same fixed point (within ~tol)
    np.testing.assert_allclose(xy, ref, atol=1e-12 if not accelerate else 1e-9)


def test_acceleration_needs_fewer_evaluations():
    rois, _, _ = tracking_rois(200, 3e3, 0.8, 7, rng=4)
    assert np.isfinite(get_centroider("iwcog", sigma_psf=0.8, max_iter=10, tol=1e-5)(rois)).all()
    assert np.isnan(get_centroider("iwcog", sigma_psf=0.8, max_iter=10, tol=1e-5, accelerate=False)(rois)).mean() > 0.5


def test_rows_are_independent_of_the_batch():
    rois, _, _ = tracking_rois(50, 1e3, 0.8, 7, rng=8)
    est = get_centroider("iwcog", sigma_psf=0.8)
    batch = est(rois)
    single = np.array([est(rois[i : i + 1])[0] for i in range(0, 50, 7)])
    np.testing.assert_allclose(batch[::7], single, atol=1e-13, rtol=0)  # to rounding


def test_iwcog_beats_cog_on_a_large_roi():
    # paper Sec. 5: IWCoG suppresses the noisy outer pixels of a 7x7 ROI
    rois, x0, _ = tracking_rois(4000, 1e3, 0.85, 7, rng=2)
    e_iw = get_centroider("iwcog", sigma_psf=0.85)(rois)[:, 0] - x0
    e_cog = get_centroider("cog")(rois)[:, 0] - x0
    assert np.sqrt(np.nanmean(e_iw**2)) < 0.7 * np.sqrt(np.mean(e_cog**2))


def test_not_converged_is_nan_and_flagged():
    rois, _, _ = tracking_rois(5, 1e3, 0.8, 7, rng=1)
    est = get_centroider("iwcog", sigma_psf=0.8, max_iter=1, tol=1e-12)
    xy, flags = estimate_with_flags(est, rois)
    assert np.isnan(xy).all()
    assert all(f & Flag.NOT_CONVERGED for f in flags)


@pytest.mark.parametrize(
    "settings, param",
    [({}, "sigma_psf"), ({"sigma_psf": 0.0}, "sigma_psf"), ({"sigma_psf": 0.8, "sigma_w": -1}, "sigma_w"),
     ({"sigma_psf": 0.8, "weight": "box"}, "weight"), ({"sigma_psf": 0.8, "tol": 0}, "tol"),
     ({"sigma_psf": 0.8, "max_iter": 0}, "max_iter"), ({"sigma_psf": 0.8, "accelerate": "yes"}, "accelerate")],
)
def test_bad_settings(settings, param):
    with pytest.raises(ParameterError, match=param):
        get_centroider("iwcog", **settings)
