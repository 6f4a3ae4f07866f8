"""Tests of startrack.detect: background, noise, maxima, ROIs, flags, against brute-force references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from startrack.acquire import core as detect
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.psf.models import PixelGaussian


# -- background and noise ---------------------------------------------------------------------
@pytest.mark.parametrize("sigma", [2.0, 3.0, 10.0, 40.0])
def test_global_noise_is_unbiased_for_integer_frames(sigma):
    """Quantised Gaussian noise: the grouped quantiles remove the rounding bias a plain MAD has.

    (Down to about 2 quantisation steps; at sigma = 1 step about +6% remains.)
    """
    rng = np.random.default_rng(1)
    f = np.rint(rng.normal(500.0, sigma, (1024, 1024))).astype(np.uint16)
    b = detect.global_background(f)
    # the rounded values have variance sigma^2 + 1/12; 65536 samples: ~0.5% on the noise
    assert b.noise == pytest.approx(np.sqrt(sigma**2 + 1 / 12), rel=0.02)
    assert b.level == pytest.approx(500.0, abs=0.03 * sigma + 0.02)
    assert b.n_samples == 256 * 256  # stride 4


def test_global_background_quantised_steps_and_stars():
    """12-bit data shifted left by 4 (steps of 16 ADU, like the tetra3 frames) and a crowded star field."""
    rng = np.random.default_rng(2)
    raw = np.rint(rng.normal(200.0, 3.0, (512, 512)))
    f = (raw * 16).astype(np.uint16)
    b = detect.global_background(f)
    assert b.noise == pytest.approx(16 * np.sqrt(9 + 1 / 12), rel=0.03)
    assert b.level == pytest.approx(3200.0, abs=2.0)
    # 1% of the pixels lifted by bright stars barely moves the robust estimates
    g = f.copy()
    idx = rng.choice(g.size, g.size // 100, replace=False)
    g.flat[idx] = 60000
    b2 = detect.global_background(g)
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
    b = detect.global_background(f, mask=mask, step=1)
    ref = f[:100, 50:][np.isfinite(f[:100, 50:])]
    q25, med, q75 = np.percentile(ref, [25, 50, 75])
    assert b.level == pytest.approx(med, abs=0.01)
    assert b.noise == pytest.approx((q75 - q25) / 1.3489795, rel=0.01)
    assert np.isnan(detect.global_background(np.full((20, 20), np.nan)).level)


def test_local_background_follows_a_gradient_and_noise_ignores_it():
    rng = np.random.default_rng(4)
    h, w = 512, 640
    yy, xx = np.mgrid[0:h, 0:w]
    level = 1000.0 + 0.8 * xx - 0.5 * yy + 30 * np.sin(xx / 150.0)
    f = np.rint(level + rng.normal(0, 5.0, (h, w))).astype(np.uint16)
    b = detect.local_background(f, block_size=32)
    assert b.level.shape == (h, w) and b.level.dtype == np.float32
    err = b.level - level
    # block medians of 256 samples: 1.25 * 5 / 16 = 0.4 ADU each; interpolation of the sine adds < 0.3
    assert np.sqrt(np.mean(err**2)) < 0.8
    assert np.abs(err).max() < 3.0  # edges included: the grid is extended linearly
    assert b.noise == pytest.approx(np.sqrt(25 + 1 / 12), rel=0.03)
    assert b.noise_map.shape == (h, w)
    assert np.median(b.noise_map) == pytest.approx(b.noise, rel=0.05)
    assert detect.global_background(f).noise > 20 * b.noise  # the global estimate sees the gradient


def test_local_background_partial_blocks_mask_and_bad_options():
    rng = np.random.default_rng(5)
    f = rng.normal(50.0, 1.0, (100, 70)).astype(np.float32)
    f[:30, :30] = np.nan
    b = detect.local_background(f, block_size=32, interpolation="cubic")
    assert b.level.shape == (100, 70)
    assert np.all(np.abs(b.level - 50.0) < 0.5)
    with pytest.raises(ParameterError, match="`block_size`"):
        detect.local_background(f, block_size=30, step=4)
    with pytest.raises(ParameterError, match="`interpolation`"):
        detect.local_background(f, interpolation="nearest")
    with pytest.raises(ParameterError, match="`background`"):
        detect.estimate_background(f, "median")


# -- maxima -----------------------------------------------------------------------------------------
def _brute_maxima(f, level, radius):
    """Reference: scipy's maximum filter (a different implementation from OpenCV's dilate)."""
    mx = ndimage.maximum_filter(f, size=2 * radius + 1, mode="nearest")
    ys, xs = np.nonzero((f >= mx) & (f > level))
    return set(zip(xs.tolist(), ys.tolist()))


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint16, np.int32])
@pytest.mark.parametrize("radius", [1, 2, 3])
def test_maxima_match_brute_force(dtype, radius):
    rng = np.random.default_rng(radius)
    f = rng.normal(0, 1, (120, 90))
    if np.issubdtype(dtype, np.integer):
        f = rng.permutation(np.arange(f.size)).reshape(f.shape) - 3000  # distinct values: no plateaus
    f = f.astype(dtype)
    level = np.quantile(f, 0.8)
    ref = _brute_maxima(f, level, radius)
    assert len(ref) > 20
    for method in ("gather", "dilate"):
        p = detect.find_maxima(f, level, radius=radius, method=method)
        assert set(zip(p.x.tolist(), p.y.tolist())) == ref
        assert np.array_equal(p.value, f[p.y, p.x].astype(float))


def test_maxima_level_map_and_integer_threshold():
    f = np.zeros((20, 20), np.uint16)
    f[5, 5] = 10
    f[15, 15] = 11
    assert len(detect.find_maxima(f, 10.0)) == 1  # strictly above
    assert len(detect.find_maxima(f, 9.999)) == 2
    lvl = np.full(f.shape, 5.0)
    lvl[10:, 10:] = 20.0
    p = detect.find_maxima(f, lvl)
    assert (p.x.tolist(), p.y.tolist()) == ([5], [5])
    assert len(detect.find_maxima(f, np.inf)) == 0
    assert len(detect.find_maxima(f, 70000.0)) == 0
    e = detect.find_maxima(np.zeros((10, 10)), 1.0)
    assert e.x.shape == (0,) and e.x.dtype == np.int64 and len(e) == 0
    with pytest.raises(ShapeError, match="`level`"):
        detect.find_maxima(f, np.zeros((3, 3)))


def test_plateaus_give_one_maximum_each():
    f = np.zeros((40, 40), np.uint16)
    f[10:15, 10:15] = 4095  # a saturated core: the centre pixel
    f[30, 30] = f[30, 31] = 500  # two equal pixels
    f[5, 30] = f[5, 32] = 300  # equal, 2 apart: within radius 2, merged
    f[20, 3] = f[20, 7] = 300  # 4 apart: two maxima
    p = detect.find_maxima(f, 100.0, radius=2)
    got = sorted(zip(p.x.tolist(), p.y.tolist()))
    assert got == sorted([(12, 12), (30, 30), (30, 5), (3, 20), (7, 20)])
    # a ring-shaped plateau stays one group (connected through its members)
    g = np.zeros((30, 30))
    g[10, 10:20] = 5.0
    g[10:20, 10] = 5.0
    assert len(detect.find_maxima(g, 1.0, radius=1)) == 1


def test_edge_margin_and_border_maxima():
    f = np.zeros((30, 30))
    f[0, 0] = f[29, 15] = f[15, 2] = f[15, 15] = 1.0
    assert len(detect.find_maxima(f, 0.5)) == 4
    p = detect.find_maxima(f, 0.5, edge_margin=3)
    assert (p.x.tolist(), p.y.tolist()) == ([15], [15])


# -- ROIs ------------------------------------------------------------------------------------------------
def test_extract_rois_interior_and_edges():
    f = np.arange(12 * 15, dtype=np.uint16).reshape(12, 15)
    x = np.array([7, 0, 14, 3])
    y = np.array([5, 0, 11, 10])
    rois, outside, origin, flags = detect.extract_rois(f, x, y, 5)
    assert rois.shape == (4, 5, 5) and rois.dtype == np.uint16
    assert np.array_equal(rois[0], f[3:8, 5:10])
    assert np.array_equal(origin, np.stack([x - 2, y - 2], 1))
    assert flags.tolist() == [0, int(Flag.EDGE), int(Flag.EDGE), int(Flag.EDGE)]
    for m in range(4):  # brute force: pixel by pixel
        for j in range(5):
            for i in range(5):
                yy, xx = origin[m, 1] + j, origin[m, 0] + i
                inside = 0 <= yy < 12 and 0 <= xx < 15
                assert outside[m, j, i] == (not inside)
                if inside:
                    assert rois[m, j, i] == f[yy, xx]
    r0, o0, org0, f0 = detect.extract_rois(f, [], [], 3)
    assert r0.shape == (0, 3, 3) and f0.shape == (0,)
    with pytest.raises(ParameterError, match="`roi`"):
        detect.extract_rois(f, x, y, 4)


def test_tracking_centres_and_roi_offsets():
    p = np.array([[3.49, 2.5], [3.5, -0.2], [-0.51, 7.0]])
    cx, cy = detect.tracking_centres(p)
    assert cx.tolist() == [3, 4, -1] and cy.tolist() == [3, 0, 7]
    assert detect.roi_offsets([3, 4, 0], [3, 0, 9], p[:, 0], p[:, 1]).tolist() == [0, 0, 2]
    with pytest.raises(ShapeError, match="`predicted`"):
        detect.tracking_centres(np.zeros((2, 3)))
    with pytest.raises(ParameterError, match="`predicted`"):
        detect.tracking_centres([[np.nan, 1.0]])


def test_roi_offsets_grow_with_psf_width_at_low_signal():
    """The wrong-ROI effect (paper Fig. 6d): more offsets for broad, faint spots."""
    rng = np.random.default_rng(11)
    one, two = [], []
    for sg in (0.4, 0.6, 1.0, 1.6):
        n = 4000
        x0 = rng.uniform(-0.5, 0.5, n)
        y0 = rng.uniform(-0.5, 0.5, n)
        patch = rng.poisson(1e3 * PixelGaussian(sg).stamp(x0, y0, 9)) + rng.normal(0, 10, (n, 9, 9))
        k = np.argmax(patch[:, 1:8, 1:8].reshape(n, -1), axis=1)
        off = detect.roi_offsets(k % 7 - 3, k // 7 - 3, x0, y0)
        one.append(np.mean(off == 1))
        two.append(np.mean(off >= 2))
    assert np.all(np.diff(one) > 0)
    # offsets of 2 px appear only for broad spots (sigma ~ 1.4 and up in Fig. 6d)
    assert max(two[:3]) < 0.002 and two[3] > 0.01


# -- flags -------------------------------------------------------------------------------------------------
def test_hot_pixel_and_saturation_flags():
    star = 1e4 * PixelGaussian(0.45).stamp([0.3, 0.0], [0.0, -0.4], 3)
    spike = np.zeros((1, 3, 3))
    spike[0, 1, 1] = 800.0
    spike[0, 0, 0] = 12.0
    rois = np.concatenate([star, spike])
    assert detect.hot_pixel_flags(rois).tolist() == [0, 0, int(Flag.HOT_PIXEL)]
    nan_nb = rois.copy()
    nan_nb[0, 1, 2] = np.nan
    assert detect.hot_pixel_flags(nan_nb)[0] == 0
    adu = np.array([[[1, 2], [3, 4095]], [[1, 2], [3, 4094]]])
    assert detect.saturation_flags(adu, 4095).tolist() == [int(Flag.SATURATED), 0]
    assert detect.saturation_flags(adu, None).tolist() == [0, 0]
    out = np.zeros(adu.shape, bool)
    out[0, 1, 1] = True
    assert detect.saturation_flags(adu, 4095, out).tolist() == [0, 0]
    assert detect.default_saturation(np.uint8) == 255 and detect.default_saturation(np.float32) is None


def test_blend_flags():
    x = np.array([10, 12, 30, 50])
    y = np.array([10, 11, 30, 52])
    assert detect.blend_flags(x, y, 5).tolist() == [int(Flag.BLENDED)] * 2 + [0, 0]
    assert detect.blend_flags(x, y, 3).tolist() == [0, 0, 0, 0]
