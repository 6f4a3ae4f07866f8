"""Smeared stars in the renderer: against a brute-force time integral, truth columns, edge flags, memory, bad input."""

import numpy as np
import pytest

from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.limits import set_memory_limit
from startrack.psf import Airy, PixelGaussian, pixel_integrated_gaussian
from startrack.rendering import mean_signal, render, render_field, rerender
from startrack.rendering.frame import check_render_memory, render_memory
from startrack.table import Table

N_STEPS = 10_000  # brute-force time steps (midpoint rule)


def _stars(x, y, flux):
    return Table({"id": np.arange(len(x)), "x": np.asarray(x, float), "y": np.asarray(y, float),
                  "flux_e": np.asarray(flux, float)})


def _brute_gaussian(shape, x0, y0, flux, d, sigma):
    """Mean image of uniformly moving stars: N_STEPS midpoint steps of the exact separable model (Eq. 31), no stamp."""
    h, w = shape
    u = (np.arange(N_STEPS) + 0.5) / N_STEPS - 0.5
    img = np.zeros(shape)
    for xs, ys, f, (dx, dy) in zip(x0, y0, flux, d):
        fx = pixel_integrated_gaussian(np.arange(w)[:, None], (xs + u * dx)[None, :], sigma)  # (w, N)
        gy = pixel_integrated_gaussian(np.arange(h)[:, None], (ys + u * dy)[None, :], sigma)  # (h, N)
        img += f / N_STEPS * (gy @ fx.T)
    return img


def _assert_rel(img, ref, rel=1e-4, floor=1e-6, atol=None):
    """Every pixel within `rel` of the reference where it exceeds `floor` of its peak; `atol` x peak below."""
    peak = ref.max()
    big = ref > floor * peak
    assert np.all(np.abs(img - ref)[big] <= rel * ref[big]), np.max(np.abs(img - ref)[big] / ref[big])
    assert np.all(np.abs(img - ref)[~big] <= (rel * floor if atol is None else atol) * peak)


@pytest.mark.parametrize("sigma", [0.6, 1.0])
def test_smeared_mean_matches_brute_force_time_integral(sigma):
    shape = (40, 64)
    x0, y0, flux = [20.3, 45.1], [18.7, 22.4], [1e4, 3e3]
    d = [(14.2, -6.3), (-3.1, 9.7)]
    psf = PixelGaussian(sigma)
    k = 2 * int(np.ceil(8 * sigma)) + 1  # stamp light lost < 1e-14: compare the time integral alone
    img, flux_frame, flags = mean_signal(_stars(x0, y0, flux), psf, shape, stamp_size=k, smear_px=np.array(d))
    ref = _brute_gaussian(shape, x0, y0, flux, d, sigma)
    _assert_rel(img, ref)
    np.testing.assert_allclose(flux_frame, flux, rtol=1e-10)
    assert flags.tolist() == [0, 0]


def test_smeared_any_psf_matches_brute_force_stamps():
    """An Airy PSF (tabulated): the node stamps against N_STEPS stamps along the path (same stamp size)."""
    psf = Airy(0.55, 8.0, 5.0).as_image_psf()  # core FWHM 0.9 px; sharper spots need finer panels
    k = 21
    shape = (40, 56)
    x0, y0, d = 25.4, 19.8, (9.0, 4.5)
    img, _, _ = mean_signal(_stars([x0], [y0], [1e4]), psf, shape, stamp_size=k, smear_px=d)
    u = (np.arange(N_STEPS) + 0.5) / N_STEPS - 0.5
    xs, ys = x0 + u * d[0], y0 + u * d[1]
    ix, iy = np.floor(xs + 0.5).astype(int), np.floor(ys + 0.5).astype(int)
    stamps = psf.stamp(xs - ix, ys - iy, k) * (1e4 / N_STEPS)
    r = k // 2
    rows = iy[:, None, None] + np.arange(-r, r + 1)[None, :, None]
    cols = ix[:, None, None] + np.arange(-r, r + 1)[None, None, :]
    ref = np.bincount((rows * shape[1] + cols).ravel(), weights=stamps.ravel(), minlength=shape[0] * shape[1])
    # the 21 x 21 stamp cuts the outer rings: where a pixel enters or leaves a node's stamp the integrand
    # jumps, so the far wings (< 1 % of the peak) agree to 1e-5 of the peak rather than 1e-4 relative
    _assert_rel(img, ref.reshape(shape), floor=1e-2, atol=1e-5)


def test_truth_columns_and_static_limit():
    det = Detector((50, 60), read_noise_e=0.0, exposure_s=0.2)
    psf = PixelGaussian(0.7)
    stars = _stars([20.0, 40.2], [25.0, 24.6], [5e3, 2e3])
    smear = np.array([[6.0, 2.0], [-1.5, 0.5]])
    frame, truth = render(stars, psf, det, noise=False, smear_px=smear)
    np.testing.assert_array_equal(truth["x"], stars["x"])
    np.testing.assert_allclose(np.column_stack([truth["dx"], truth["dy"]]), smear, atol=1e-12)
    np.testing.assert_allclose(truth["t_mid_s"], 0.1)
    # the frame's light centroid of each streak is its mid-exposure position (uniform motion)
    yy, xx = np.mgrid[:50, :60]
    left = xx < 32
    for sel, x, y in ((left, 20.0, 25.0), (~left, 40.2, 24.6)):
        m = np.where(sel, frame, 0.0)
        assert (m * xx).sum() / m.sum() == pytest.approx(x, abs=2e-5)  # the stamp leaves 1e-6 of the light
        assert (m * yy).sum() / m.sum() == pytest.approx(y, abs=2e-5)
    static, t0 = render(stars, psf, det, noise=False)
    zero, tz = render(stars, psf, det, noise=False, smear_px=(0.0, 0.0))
    np.testing.assert_allclose(zero, static, rtol=0, atol=1e-12)
    assert "dx" not in t0.colnames and tz["dx"].tolist() == [0.0, 0.0]


def test_noise_reproducible_and_saturation_along_streak():
    det = Detector((40, 80), read_noise_e=5.0, full_well_e=20000.0, offset_adu=100.0)
    stars = _stars([40.0], [20.0], [3e6])
    f1, t1 = render(stars, PixelGaussian(0.7), det, rng=3, smear_px=(30.0, 0.0))
    f2, _ = render(stars, PixelGaussian(0.7), det, rng=3, smear_px=(30.0, 0.0))
    assert np.array_equal(f1, f2)
    assert t1["flags"][0] & Flag.SATURATED
    assert f1[20, 27] >= det.saturation_adu  # the start of the streak, 13 px from the mid position


def test_streak_leaving_the_frame_is_flagged_not_shortened():
    det = Detector((40, 60), read_noise_e=0.0)
    stars = _stars([50.0, 30.0, 30.0], [20.0, 20.0, 2.0], [1e4, 1e4, 1e4])
    smear = np.array([[25.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    frame, truth = render(stars, PixelGaussian(0.6), det, noise=False, smear_px=smear)
    flags = truth["flags"]
    assert flags[0] & Flag.STREAK_CUT and not flags[1] & Flag.STREAK_CUT and not flags[2] & Flag.STREAK_CUT
    assert truth["dx"][0] == 25.0  # the truth keeps the full streak
    # the part on the frame is (59.5 - 37.5) / 25 of the light (to the edge pixel's outer boundary)
    assert truth["flux_frame_e"][0] == pytest.approx(1e4 * 22.0 / 25.0, rel=2e-3)
    assert flags[2] & Flag.PARTLY_OUTSIDE and not flags[2] & Flag.STREAK_CUT


def test_memory_guard_counts_the_streak_nodes():
    shape, k = (2048, 2048), 11
    static = render_memory(200, shape, k)
    assert render_memory(200, shape, k, n_nodes=200 * 200) > static + 200 * 200 * 100
    assert render_memory(200, shape, k, n_nodes=0, rolling=True) >= static
    psf = PixelGaussian(0.6)
    previous = set_memory_limit(static * 1.05 / 1e9)
    try:
        check_render_memory(200, shape, psf)  # static fits
        with pytest.raises(ParameterError, match="quadrature nodes"):
            check_render_memory(200, shape, psf, smear_length_px=1500.0)
        with pytest.raises(ParameterError, match="quadrature nodes"):
            render(_stars(np.full(200, 1000.0), np.full(200, 1000.0), np.ones(200)), psf, Detector(shape),
                   noise=False, smear_px=(1500.0, 0.0))
    finally:
        set_memory_limit(previous)


def test_render_field_smear_rerenders_bit_for_bit():
    psf, det = PixelGaussian(0.7), Detector((64, 96), read_noise_e=5.0, offset_adu=100.0)
    f1, t1, s1 = render_field((64, 96), 6, psf, det, seed=4, smear_px=(7.5, -3.0), margin=12.0)
    assert s1["smear_px"] == [7.5, -3.0]
    f2, t2, _ = rerender(s1)
    assert np.array_equal(f1, f2) and np.array_equal(t1["dx"], t2["dx"])
    _, _, plain = render_field((64, 96), 6, psf, det, seed=4)
    assert "smear_px" not in plain


@pytest.mark.parametrize("smear,err,match", [
    ((np.nan, 1.0), ParameterError, "smear_px"),
    ((np.inf, 0.0), ParameterError, "smear_px"),
    ((1.0, 2.0, 3.0), ShapeError, "smear_px"),
    (np.zeros((3, 2)), ShapeError, "smear_px"),
    ((60.0, 0.0), ParameterError, "longer than the frame"),
    ((0.0, -45.0), ParameterError, "longer than the frame"),
    ("fast", ParameterError, "smear_px"),
])
def test_bad_smear(smear, err, match):
    det = Detector((40, 60))
    with pytest.raises(err, match=match):
        render(_stars([30.0, 20.0], [20.0, 10.0], [1e3, 1e3]), PixelGaussian(0.6), det, smear_px=smear)
