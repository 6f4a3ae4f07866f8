"""PSF width from a frame (startrack.psf_fit) on frames made of known pixel-integrated Gaussians."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.pipeline.sigma import estimate_sigma
from startrack.psf.models import pixel_integrated_gaussian
from startrack.psf.width import _model, fit_star


def _frame(sx, sy, *, n=40, shape=(400, 400), flux=(2e4, 8e4), bg=500.0, noise=5.0, rng=0):
    """A frame of separable pixel-integrated Gaussian stars on a grid (isolated), with Gaussian noise."""
    rng = np.random.default_rng(rng)
    img = np.full(shape, bg)
    g = int(np.ceil(np.sqrt(n)))
    step = min(shape) // (g + 1)
    k = 15
    c = np.arange(k) - k // 2
    for i in range(n):
        px, py = step * (1 + i % g), step * (1 + i // g)
        dx, dy = rng.uniform(-0.5, 0.5, 2)
        f = rng.uniform(*flux)
        stamp = f * np.outer(pixel_integrated_gaussian(c, dy, sy), pixel_integrated_gaussian(c, dx, sx))
        img[py - k // 2: py + k // 2 + 1, px - k // 2: px + k // 2 + 1] += stamp
    img += rng.normal(0, noise, shape)
    return np.clip(np.round(img), 0, 65535).astype(np.uint16)


def test_fit_star_recovers_parameters_without_noise():
    p_true = np.array([5e4, 0.23, -0.31, 0.58, 0.66, 120.0])
    stamp = _model(p_true, 9)
    p = fit_star(stamp)
    assert np.allclose(p, p_true, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("sx,sy", [(0.6, 0.6), (0.55, 0.65), (0.9, 0.8)])
def test_estimate_sigma_recovers_width(sx, sy):
    frame = _frame(sx, sy)
    gx, gy, info = estimate_sigma(frame)
    # 30 stars with SNR > 100 each: the median width is good to about 1%
    assert gx == pytest.approx(sx, rel=0.03)
    assert gy == pytest.approx(sy, rel=0.03)
    assert info["n_fit"] >= 20
    assert info["elongation"] == pytest.approx(sy / sx, rel=0.05)


def test_saturated_stars_are_not_used():
    frame = _frame(0.6, 0.6, flux=(2e4, 3e4)).astype(np.int64)
    # clip every star's core at a low level: the PSF looks wider; with the level given all are skipped
    clipped = np.minimum(frame, 3000).astype(np.uint16)
    with pytest.raises(FrameError, match="PSF width"):
        estimate_sigma(clipped, saturation=3000)


def test_no_stars_and_bad_input():
    rng = np.random.default_rng(1)
    flat = rng.normal(1000, 5, (200, 200)).astype(np.float32)
    with pytest.raises(FrameError, match="sigma_psf"):
        estimate_sigma(flat)
    with pytest.raises(ShapeError, match="`frame`"):
        estimate_sigma(np.zeros((10, 10, 2)))
    with pytest.raises(ParameterError, match="`stamp`"):
        estimate_sigma(flat, stamp=8)
    with pytest.raises(ParameterError, match="`peak_fraction`"):
        estimate_sigma(flat, peak_fraction=1.5)
    with pytest.raises(ShapeError, match="`stamp`"):
        fit_star(np.zeros((4, 4)))
