"""PSF width from a frame (startrack.pipeline: estimate_sigma, resolve_sigma) on frames of known Gaussian stars."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.pipeline import estimate_sigma, process_frame, resolve_sigma
from startrack.psf import fit_star, pixel_integrated_gaussian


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


def _stamp(p, k):
    """A k x k stamp of fit_star's model A f(x; x0, sx) f(y; y0, sy) + b, from the public 1-D profile."""
    amp, x0, y0, sx, sy, b = p
    c = np.arange(k) - k // 2
    return amp * np.outer(pixel_integrated_gaussian(c, y0, sy), pixel_integrated_gaussian(c, x0, sx)) + b


def test_fit_star_recovers_parameters_without_noise():
    p_true = np.array([5e4, 0.23, -0.31, 0.58, 0.66, 120.0])
    stamp = _stamp(p_true, 9)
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


def test_resolve_sigma_auto_is_the_fit_and_numbers_pass_checked():
    frame = _frame(0.55, 0.65)
    sx, sy, info = estimate_sigma(frame)
    s, fit = resolve_sigma("auto", frame)
    assert s == pytest.approx(np.sqrt(sx * sy), rel=1e-12)
    assert fit["sigma_x"] == sx and fit["sigma_y"] == sy and fit["n_fit"] == info["n_fit"]
    assert set(fit) == {"sigma_x", "sigma_y", "n_fit", "n_candidates", "spread_x", "spread_y", "elongation"}
    pair, _ = resolve_sigma("auto", frame, elliptical=True)
    assert pair == (sx, sy)
    assert resolve_sigma(0.7, frame) == (0.7, None)
    assert resolve_sigma([0.6, 0.8], None) == ((0.6, 0.8), None)
    assert resolve_sigma(None, None) == (None, None)
    with pytest.raises(ParameterError, match="`sigma_psf`"):
        resolve_sigma("fit", frame)
    with pytest.raises(ParameterError, match="`sigma_psf`"):
        resolve_sigma(-1.0, frame)
    with pytest.raises(FrameError, match="sigma_psf"):
        resolve_sigma("auto", np.full((64, 64), 100, np.uint16))


def test_process_frame_auto_uses_resolve_sigma():
    """sigma_psf="auto" in the pipeline is resolve_sigma on the frame, recorded in the table's meta."""
    frame = _frame(0.7, 0.7, n=25)
    t = process_frame(frame, estimator="cog_lut", sigma_psf="auto")
    s, fit = resolve_sigma("auto", frame)
    assert t.meta["sigma_psf"] == s and t.meta["sigma_psf_fit"] == fit
    assert t.meta["timings_ms"]["sigma_fit"] > 0
    assert "sigma_fit" not in process_frame(frame, estimator="cog_lut", sigma_psf=s).meta["timings_ms"]
