"""gauss_regression: 2-D Gaussian regression (Nobach & Honkanen 2005)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from centroid_util import tracking_rois

from startrack.centroid import GaussRegression, estimate_with_flags, get_centroider
from startrack.errors import ParameterError
from startrack.flags import Flag


def sampled_gaussian(x0, y0, k, sigma_x, sigma_y=None, rho=0.0):
    """A Gaussian sampled (not integrated) at pixel centres: its log is an exact quadratic."""
    sigma_y = sigma_x if sigma_y is None else sigma_y
    c = np.arange(k) - k // 2
    X, Y = np.meshgrid(c, c)
    dx, dy = (X[None] - np.asarray(x0)[:, None, None]) / sigma_x, (Y[None] - np.asarray(y0)[:, None, None]) / sigma_y
    q = (dx * dx - 2 * rho * dx * dy + dy * dy) / (1 - rho * rho)
    return 1e4 * np.exp(-0.5 * q)


@pytest.mark.parametrize("k", [3, 5, 7])
def test_exact_for_sampled_gaussian_without_filter(k):
    rng = np.random.default_rng(0)
    x0, y0 = rng.uniform(-0.45, 0.45, 20), rng.uniform(-0.45, 0.45, 20)
    rois = sampled_gaussian(x0, y0, k, 0.9, 0.7, rho=0.3)  # elliptical and tilted: needs the xy term
    xy = get_centroider("gauss_regression", filter_sigma=0)(rois)
    np.testing.assert_allclose(xy, np.stack([x0, y0], 1), atol=1e-10)


def test_matches_least_squares_reference_on_noisy_data():
    rois, _, _ = tracking_rois(10, 3e3, 0.8, 5, rng=1)
    xy = get_centroider("gauss_regression", filter_sigma=0)(rois)
    u, v = np.meshgrid([-1, 0, 1], [-1, 0, 1])
    A = np.stack([np.ones(9), u.ravel(), v.ravel(), u.ravel() ** 2, (u * v).ravel(), v.ravel() ** 2], 1)
    for roi, got in zip(rois, xy):
        r, c = np.unravel_index(np.argmax(roi), roi.shape)
        r, c = min(max(r, 1), 3), min(max(c, 1), 3)
        a = np.linalg.lstsq(A, np.log(roi[r - 1 : r + 2, c - 1 : c + 2].ravel()), rcond=None)[0]
        H = np.array([[2 * a[3], a[4]], [a[4], 2 * a[5]]])
        d = np.linalg.solve(H, -a[1:3])
        np.testing.assert_allclose(got, [c - 2 + d[0], r - 2 + d[1]], atol=1e-10)


@pytest.mark.parametrize("border, cv_border", [("zero", cv2.BORDER_CONSTANT), ("reflect", cv2.BORDER_REFLECT)])
def test_prefilter_matches_opencv(border, cv_border):
    rng = np.random.default_rng(2)
    img = rng.uniform(0, 1, (7, 7))
    est = GaussRegression(filter_sigma=1.0, border=border)
    K = est._kernel(7)
    ours = K @ img @ K.T
    ref = cv2.GaussianBlur(img, (11, 11), sigmaX=1.0, sigmaY=1.0, borderType=cv_border)
    np.testing.assert_allclose(ours, ref, atol=1e-7)  # OpenCV rounds its kernel


def test_filter_improves_large_roi():
    rois, x0, _ = tracking_rois(4000, 1e4, 0.85, 7, rng=3)
    e0 = get_centroider("gauss_regression", filter_sigma=0)(rois)[:, 0] - x0
    e1 = get_centroider("gauss_regression", filter_sigma=1.0)(rois)[:, 0] - x0
    assert np.sqrt(np.mean(e1**2)) < 0.8 * np.sqrt(np.mean(e0**2))


def test_no_maximum_is_nan_and_flagged():
    rois = np.ones((2, 3, 3))
    rois[0, 1, 1] = 0.5  # a minimum in the centre: the quadratic has no maximum
    rois[1, 1, 1] = 3.0
    xy, flags = estimate_with_flags(get_centroider("gauss_regression", filter_sigma=0), rois)
    assert np.isnan(xy[0]).all() and flags[0] & Flag.FIT_FAILED
    np.testing.assert_allclose(xy[1], [0, 0], atol=1e-12)


@pytest.mark.parametrize(
    "settings, param",
    [({"filter_sigma": -1}, "filter_sigma"), ({"border": "wrap"}, "border"), ({"filter_radius": -2}, "filter_radius")],
)
def test_bad_settings(settings, param):
    with pytest.raises(ParameterError, match=param):
        get_centroider("gauss_regression", **settings)
