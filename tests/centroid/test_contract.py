"""The estimator contract (ARCHITECTURE.md), run over every registered estimator."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.centroid import CENTROIDERS, estimate_with_flags, get_centroider
from startrack.flags import BAD, Flag
from startrack.psf import PixelGaussian

SIGMA = 0.8

#: settings each registered estimator is run with in the contract suite (others: none)
SETTINGS = {
    "cog_lut": {"sigma_psf": SIGMA},
    "cog_linear": {"sigma_psf": SIGMA},
    "cog_threshold": {"threshold": 5.0},
    "iwcog": {"sigma_psf": SIGMA},
    "ilsqf": {"sigma_psf": SIGMA},
    "lsq": {"sigma_psf": SIGMA},
    "mle": {"sigma_psf": SIGMA, "read_noise_e": 10.0},
}
#: exactness of the symmetric-spot / mirror checks: closed forms to rounding, iterative ones to their tolerance
TOL = {"iwcog": 1e-6, "ilsqf": 1e-5, "lsq": 1e-7, "mle": 1e-6}
#: estimators whose result depends on the absolute intensity through an electron setting
SCALED_SETTINGS = {"cog_threshold": lambda s: {"threshold": 5.0 * s}}
NOT_SCALE_FREE = {"mle"}  # noise model in electrons: scale invariance only on model-shaped spots

NAMES = sorted(CENTROIDERS)


def make(name, **extra):
    return get_centroider(name, **{**SETTINGS.get(name, {}), **extra})


def tol(name):
    return TOL.get(name, 1e-9)


def noisy_rois(k=7, n=4, rng=3):
    rng = np.random.default_rng(rng)
    x0 = rng.uniform(-0.4, 0.4, n)
    y0 = rng.uniform(-0.4, 0.4, n)
    mean = 5e3 * PixelGaussian(SIGMA).stamp(x0, y0, k)
    return mean + rng.normal(0, 10.0, mean.shape) + 0.0


def test_all_issue_estimators_registered():
    expected = {"cog", "cog_lut", "cog_linear", "cog_threshold", "iwcog", "ilsqf", "gauss_regression", "mle", "lsq"}
    assert expected <= set(CENTROIDERS)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("k", [3, 5, 7])
def test_symmetric_spot_gives_exact_centre(name, k):
    rois = 1e4 * PixelGaussian(SIGMA).stamp([0.0], [0.0], k)
    xy = make(name)(rois)
    assert xy.shape == (1, 2)
    assert np.all(np.abs(xy) < tol(name)), xy


@pytest.mark.parametrize("name", NAMES)
def test_mirror_symmetry(name):
    rois = noisy_rois()
    est = make(name)
    xy = est(rois)
    t = 10 * tol(name)
    fx = est(rois[:, :, ::-1])  # flip columns: x -> -x
    np.testing.assert_allclose(fx[:, 0], -xy[:, 0], atol=t)
    np.testing.assert_allclose(fx[:, 1], xy[:, 1], atol=t)
    fy = est(rois[:, ::-1, :])  # flip rows: y -> -y
    np.testing.assert_allclose(fy[:, 0], xy[:, 0], atol=t)
    np.testing.assert_allclose(fy[:, 1], -xy[:, 1], atol=t)
    tr = est(rois.transpose(0, 2, 1))  # transpose: x <-> y
    np.testing.assert_allclose(tr[:, ::-1], xy, atol=t)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("scale", [0.01, 100.0])
def test_intensity_scale_invariance(name, scale):
    if name in NOT_SCALE_FREE:
        # model-shaped, noise-free spots: the estimate is the true centre at any flux
        clean = 1e4 * PixelGaussian(SIGMA).stamp([0.31, -0.2], [-0.12, 0.44], 7)
        np.testing.assert_allclose(make(name)(clean * scale), make(name)(clean), atol=1e-6)
        return
    rois = noisy_rois()
    base = make(name)(rois)
    extra = SCALED_SETTINGS[name](scale) if name in SCALED_SETTINGS else {}
    scaled = make(name, **extra)(rois * scale)
    np.testing.assert_allclose(scaled, base, atol=100 * tol(name), rtol=0)


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_dtypes(name):
    rois = noisy_rois(k=5, n=3)
    est = make(name)
    out64 = est(rois)
    assert out64.shape == (3, 2) and out64.dtype == np.float64
    out32 = est(rois.astype(np.float32))
    assert out32.shape == (3, 2) and out32.dtype == np.float32
    np.testing.assert_allclose(out32, out64, atol=2e-4)
    outint = est(np.round(rois).astype(np.int32))
    assert outint.dtype == np.float64
    np.testing.assert_allclose(outint, out64, atol=0.01)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_empty_batch(name, dtype):
    out = make(name)(np.zeros((0, 5, 5), dtype=dtype))
    assert out.shape == (0, 2)
    xy, flags = estimate_with_flags(make(name), np.zeros((0, 5, 5), dtype=dtype))
    assert xy.shape == (0, 2) and flags.shape == (0,)


@pytest.mark.parametrize("name", NAMES)
def test_nan_rows_for_all_zero_and_all_masked(name):
    rois = noisy_rois(k=5, n=3)
    rois[1] = 0.0
    mask = np.zeros(rois.shape, dtype=bool)
    mask[2] = True
    est = make(name)
    xy = est(rois, mask=mask)
    assert np.isnan(xy[1]).all() and np.isnan(xy[2]).all()
    np.testing.assert_allclose(xy[0], est(rois[:1])[0], atol=tol(name))  # the rest is unaffected
    _, flags = estimate_with_flags(est, rois, mask)
    assert flags[1] & Flag.ALL_MASKED and flags[2] & Flag.ALL_MASKED
    assert not flags[0] & BAD


@pytest.mark.parametrize("name", NAMES)
def test_nan_pixels_are_masked(name):
    rois = noisy_rois(k=7, n=2)
    with_nan = rois.copy()
    with_nan[0, 0, 1] = np.nan
    mask = np.zeros(rois.shape, dtype=bool)
    mask[0, 0, 1] = True
    est = make(name)
    a = est(with_nan)
    b = est(rois, mask=mask)
    assert np.isfinite(a).all()
    np.testing.assert_allclose(a, b, atol=tol(name))
    _, flags = estimate_with_flags(est, with_nan)
    assert flags[0] & Flag.MASKED and not flags[1] & Flag.MASKED


@pytest.mark.parametrize("name", NAMES)
def test_inputs_unchanged(name):
    rois = noisy_rois(k=5, n=3)
    rois[0, 1, 1] = np.nan
    mask = np.zeros(rois.shape, dtype=bool)
    mask[1, 0, 0] = True
    r0, m0 = rois.copy(), mask.copy()
    est = make(name)
    est(rois, mask=mask)
    estimate_with_flags(est, rois, mask)
    np.testing.assert_array_equal(rois, r0)
    np.testing.assert_array_equal(mask, m0)
    r32 = rois.astype(np.float32)
    c32 = r32.copy()
    est(r32)
    np.testing.assert_array_equal(r32, c32)


@pytest.mark.parametrize("name", NAMES)
def test_readable_repr(name):
    est = make(name)
    text = repr(est)
    assert text and "object at 0x" not in text


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("shape", [(5, 5), (2, 5, 4), (2, 4, 4), (2, 1, 1), (2, 5, 5, 1)])
def test_bad_roi_shapes_raise(name, shape):
    from startrack.errors import ShapeError

    with pytest.raises(ShapeError, match="rois"):
        make(name)(np.ones(shape))


@pytest.mark.parametrize("name", NAMES)
def test_bad_mask_shape_raises(name):
    from startrack.errors import ShapeError

    with pytest.raises(ShapeError, match="mask"):
        make(name)(np.ones((2, 5, 5)), mask=np.zeros((2, 3, 3), dtype=bool))


@pytest.mark.parametrize("name", NAMES)
def test_results_do_not_depend_on_chunking(name, monkeypatch):
    import startrack.centroid._batch as batch

    rois = noisy_rois(k=5, n=10)
    mask = np.zeros(rois.shape, dtype=bool)
    mask[3, 0, 0] = True
    whole = estimate_with_flags(make(name), rois, mask)
    monkeypatch.setattr(batch, "CHUNK", 3)
    parts = estimate_with_flags(make(name), rois, mask)
    np.testing.assert_allclose(parts[0], whole[0], atol=1e-12)
    np.testing.assert_array_equal(parts[1], whole[1])
    with pytest.raises(Exception, match="mask"):
        make(name)(rois, mask=mask[:9])


@pytest.mark.parametrize("name", NAMES)
def test_hopeless_rois_give_flagged_nan_rows_not_errors(name):
    # pure noise, a constant ROI, hot-pixel spikes, a huge flux: never an exception or warning;
    # every NaN row carries a flag
    rng = np.random.default_rng(0)
    n = 3 if name == "ilsqf" else 60
    cases = [
        rng.normal(0, 10, (n, 5, 5)),
        np.full((n, 5, 5), 7.0),
        np.where(rng.random((n, 5, 5)) < 0.04, 1e5, 0.0) + rng.normal(0, 1, (n, 5, 5)),
        1e9 * PixelGaussian(SIGMA).stamp(rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), 5),
    ]
    for rois in cases:
        xy, flags = estimate_with_flags(make(name), rois)
        bad = np.isnan(xy).any(axis=1)
        assert np.all(flags[bad] != 0)
