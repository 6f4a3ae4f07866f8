"""Background and noise (startrack.acquire): robust statistics against brute-force references."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.acquire import estimate_background, global_background, local_background
from startrack.errors import ParameterError


@pytest.mark.parametrize("sigma", [2.0, 3.0, 10.0, 40.0])
def test_global_noise_is_unbiased_for_integer_frames(sigma):
    """Quantised Gaussian noise: the grouped quantiles remove the rounding bias a plain MAD has.

    (Down to about 2 quantisation steps; at sigma = 1 step about +6% remains.)
    """
    rng = np.random.default_rng(1)
    f = np.rint(rng.normal(500.0, sigma, (1024, 1024))).astype(np.uint16)
    b = global_background(f)
    # the rounded values have variance sigma^2 + 1/12; 65536 samples: ~0.5% on the noise
    assert b.noise == pytest.approx(np.sqrt(sigma**2 + 1 / 12), rel=0.02)
    assert b.level == pytest.approx(500.0, abs=0.03 * sigma + 0.02)
    assert b.n_samples == 256 * 256  # stride 4


def test_global_background_quantised_steps_and_stars():
    """12-bit data shifted left by 4 (steps of 16 ADU, like the tetra3 frames) and a crowded star field."""
    rng = np.random.default_rng(2)
    raw = np.rint(rng.normal(200.0, 3.0, (512, 512)))
    f = (raw * 16).astype(np.uint16)
    b = global_background(f)
    assert b.noise == pytest.approx(16 * np.sqrt(9 + 1 / 12), rel=0.03)
    assert b.level == pytest.approx(3200.0, abs=2.0)
    # 1% of the pixels lifted by bright stars barely moves the robust estimates
    g = f.copy()
    idx = rng.choice(g.size, g.size // 100, replace=False)
    g.flat[idx] = 60000
    b2 = global_background(g)
    assert b2.level == pytest.approx(b.level, abs=0.02 * b.noise)
    assert b2.noise == pytest.approx(b.noise, rel=0.04)


def test_global_background_float_with_nan_and_mask():
    rng = np.random.default_rng(3)
    f = rng.normal(10.0, 2.0, (300, 400))
    f[:, :50] = np.nan
    f[5, 5] = np.inf
    mask = np.zeros(f.shape, bool)
    mask[100:, :] = True
    f[100:, 60:] = 1e6  # hidden by the mask
    b = global_background(f, mask=mask, step=1)
    ref = f[:100, 50:][np.isfinite(f[:100, 50:])]
    q25, med, q75 = np.percentile(ref, [25, 50, 75])
    assert b.level == pytest.approx(med, abs=0.01)
    assert b.noise == pytest.approx((q75 - q25) / 1.3489795, rel=0.01)
    assert np.isnan(global_background(np.full((20, 20), np.nan)).level)


def test_local_background_follows_a_gradient_and_noise_ignores_it():
    rng = np.random.default_rng(4)
    h, w = 512, 640
    yy, xx = np.mgrid[0:h, 0:w]
    level = 1000.0 + 0.8 * xx - 0.5 * yy + 30 * np.sin(xx / 150.0)
    f = np.rint(level + rng.normal(0, 5.0, (h, w))).astype(np.uint16)
    b = local_background(f, block_size=32)
    assert b.level.shape == (h, w) and b.level.dtype == np.float32
    err = b.level - level
    # block medians of 256 samples: 1.25 * 5 / 16 = 0.4 ADU each; interpolation of the sine adds < 0.3
    assert np.sqrt(np.mean(err**2)) < 0.8
    assert np.abs(err).max() < 3.0  # edges included: the grid is extended linearly
    assert b.noise == pytest.approx(np.sqrt(25 + 1 / 12), rel=0.03)
    assert b.noise_map.shape == (h, w)
    assert np.median(b.noise_map) == pytest.approx(b.noise, rel=0.05)
    assert global_background(f).noise > 20 * b.noise  # the global estimate sees the gradient


def test_local_background_partial_blocks_mask_and_bad_options():
    rng = np.random.default_rng(5)
    f = rng.normal(50.0, 1.0, (100, 70)).astype(np.float32)
    f[:30, :30] = np.nan
    b = local_background(f, block_size=32, interpolation="cubic")
    assert b.level.shape == (100, 70)
    assert np.all(np.abs(b.level - 50.0) < 0.5)
    with pytest.raises(ParameterError, match="`block_size`"):
        local_background(f, block_size=30, step=4)
    with pytest.raises(ParameterError, match="`interpolation`"):
        local_background(f, interpolation="nearest")
    with pytest.raises(ParameterError, match="`background`"):
        estimate_background(f, "median")
