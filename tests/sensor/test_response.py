"""Pixel response: crosstalk conservation, intra-pixel sensitivity and diffusion against brute-force integration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import convolve

from startrack.errors import ParameterError
from startrack.psf import PixelGaussian
from startrack.sensor import PixelResponse, ResponseGaussian, crosstalk_kernel, intrapixel_profile


def test_kernel_from_alpha_and_conservation():
    k = crosstalk_kernel(0.05)
    assert k.sum() == pytest.approx(1.0) and k[1, 1] == pytest.approx(0.8) and k[0, 1] == k[1, 0] == 0.05
    k2 = crosstalk_kernel((0.04, 0.02))
    assert k2[1, 0] == 0.04 and k2[0, 1] == 0.02
    r = PixelResponse(crosstalk=0.07)
    img = np.zeros((20, 20))
    img[10, 10] = 100.0
    img[5, 7] = 3.0
    out = r.apply_crosstalk(img)
    assert out.sum() == pytest.approx(103.0)
    assert out[10, 11] == pytest.approx(7.0) and out[10, 10] == pytest.approx(72.0)
    edge = np.zeros((5, 5))
    edge[0, 2] = 1.0
    assert r.apply_crosstalk(edge).sum() == pytest.approx(0.93)  # charge beyond the edge is lost


@pytest.mark.parametrize("bad", [[[0, 0.1, 0], [0.1, 0.7, 0.1], [0, 0.1, 0]], [[0, 0, 0], [0, 0.9, 0], [0, 0, 0]]])
def test_non_conserving_kernel_is_refused(bad):
    with pytest.raises(ParameterError, match="crosstalk_kernel.*sum to 1"):
        PixelResponse(crosstalk_kernel=bad)


def test_charge_loss_needs_the_option():
    k = [[0, 0.05, 0], [0.05, 0.75, 0.05], [0, 0.05, 0]]
    r = PixelResponse(crosstalk_kernel=k, allow_charge_loss=True)
    assert r.kernel.sum() == pytest.approx(0.95)
    with pytest.raises(ParameterError, match="allow_charge_loss"):
        PixelResponse(crosstalk_kernel=k)
    with pytest.raises(ParameterError):
        PixelResponse(crosstalk_kernel=[[0, 0.5, 0], [0.5, 0.8, 0.5], [0, 0.5, 0]], allow_charge_loss=True)


@pytest.mark.parametrize("kw", [{"crosstalk": -0.01}, {"crosstalk": 0.3}, {"crosstalk_kernel": np.ones((2, 2))},
                                {"crosstalk_kernel": [[0, -0.1, 0], [0, 1.1, 0], [0, 0, 0]]},
                                {"intrapixel": -0.1}, {"intrapixel": 1.0}, {"diffusion_px": -1},
                                {"intrapixel_map": np.zeros((3, 3))}, {"intrapixel_map": np.ones((2, 3))},
                                {"crosstalk": 0.05, "crosstalk_kernel": np.eye(3) / 3}])
def test_bad_response_input(kw):
    with pytest.raises(ParameterError):
        PixelResponse(**kw)


def _brute(x0, y0, size, sigma, sub, n_fine=240):
    """Midpoint-rule integral of Gaussian x sensitivity over each pixel (n_fine points per pixel per axis)."""
    r = size // 2
    u = (np.arange(size * n_fine) + 0.5) / n_fine - size / 2
    gx = np.exp(-0.5 * ((u - x0) / sigma) ** 2) / (np.sqrt(2 * np.pi) * sigma) / n_fine
    gy = np.exp(-0.5 * ((u - y0) / sigma) ** 2) / (np.sqrt(2 * np.pi) * sigma) / n_fine
    nsub = sub.shape[0]
    # sensitivity of each fine point: the sub-pixel it falls in
    frac = (u + 0.5) - np.floor(u + 0.5)
    idx = np.minimum((frac * nsub).astype(int), nsub - 1)
    w2 = gy[:, None] * gx[None, :] * sub[idx[:, None], idx[None, :]]
    del r
    return w2.reshape(size, n_fine, size, n_fine).sum(axis=(1, 3))


def test_intrapixel_matches_brute_force_integration():
    resp = PixelResponse(intrapixel=0.3, intrapixel_subpixels=6)
    g = ResponseGaussian(0.55, resp)
    for x0, y0 in ((0.0, 0.0), (0.31, -0.17), (-0.45, 0.4)):
        ref = _brute(x0, y0, 5, 0.55, resp.subpixel_map)
        np.testing.assert_allclose(g.stamp([x0], [y0], 5)[0], ref, atol=2e-6)
    s = intrapixel_profile(0.3, 6)
    assert s.mean() == pytest.approx(1.0) and s[0] < s[2]
    # a star at a pixel centre is seen brighter than one at a corner
    tot = g.stamp([0.0, 0.5], [0.0, 0.5], 9).sum(axis=(1, 2))
    assert tot[0] > tot[1]


def test_explicit_subpixel_map_and_flat_response():
    m = np.array([[1.0, 2.0], [0.5, 1.5]])
    resp = PixelResponse(intrapixel_map=m)
    g = ResponseGaussian(0.7, resp)
    np.testing.assert_allclose(g.stamp([0.2], [-0.1], 5)[0], _brute(0.2, -0.1, 5, 0.7, m / m.mean()), atol=2e-6)
    flat = ResponseGaussian(0.6, PixelResponse())
    np.testing.assert_allclose(flat.stamp([0.3], [0.1], 7), PixelGaussian(0.6).stamp([0.3], [0.1], 7), atol=1e-15)


def test_diffusion_adds_in_quadrature_and_crosstalk_on_stamps():
    g = ResponseGaussian(0.5, PixelResponse(diffusion_px=0.3))
    np.testing.assert_allclose(g.stamp([0.2], [0.1], 7), PixelGaussian(np.hypot(0.5, 0.3)).stamp([0.2], [0.1], 7),
                               atol=1e-14)
    resp = PixelResponse(crosstalk=0.08)
    g = ResponseGaussian(0.5, resp)
    big = PixelGaussian(0.5).stamp([0.2], [0.1], 13)[0]
    ref = convolve(big, resp.kernel, mode="constant")[3:-3, 3:-3]
    np.testing.assert_allclose(g.stamp([0.2], [0.1], 7)[0], ref, atol=1e-12)
    assert g.stamp([0.0], [0.0], 11).sum() == pytest.approx(1.0, abs=1e-6)
