"""PixelGaussian (paper Eq. 4) against numerical integration of the continuous Gaussian."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate
from scipy.special import erf

from startrack.errors import ParameterError
from startrack.psf import PixelGaussian, pixel_integrated_gaussian, pixel_integrated_gaussian_deriv


def _gauss(x, x0, s):
    return np.exp(-0.5 * ((x - x0) / s) ** 2) / (np.sqrt(2 * np.pi) * s)


def _quad_pixel(xc, x0, s):
    # epsabs=0: relative accuracy even in the far tails
    val, _ = integrate.quad(_gauss, xc - 0.5, xc + 0.5, args=(x0, s), epsabs=0.0, epsrel=1e-12, limit=200)
    return val


@pytest.mark.parametrize("sigma", [0.3, 0.6, 0.85, 1.7])
@pytest.mark.parametrize("x0", [0.0, 0.23, -0.5, 0.49, -1.3])
def test_profile_matches_quadrature(sigma, x0):
    k = 9
    prof = PixelGaussian(sigma).profile_1d([x0], k)[0]
    ref = np.array([_quad_pixel(xc, x0, sigma) for xc in np.arange(k) - k // 2])
    # relative 1e-9 wherever the pixel holds more than 1e-250 of the light (tails included)
    keep = ref > 1e-250
    np.testing.assert_allclose(prof[keep], ref[keep], rtol=1e-9, atol=0)


@pytest.mark.parametrize("sigma", [0.4, 1.1])
def test_stamp_is_2d_pixel_integral(sigma):
    x0, y0 = 0.31, -0.17
    stamp = PixelGaussian(sigma).stamp([x0], [y0], 5)[0]
    j, i = 1, 3  # row 1 (y = -1), column 3 (x = +1)
    ref, _ = integrate.dblquad(
        lambda y, x: _gauss(x, x0, sigma) * _gauss(y, y0, sigma), 0.5, 1.5, -1.5, -0.5, epsabs=0, epsrel=1e-11
    )
    assert stamp[j, i] == pytest.approx(ref, rel=1e-8)
    # the whole plane holds all the light: a large stamp sums to 1
    assert PixelGaussian(sigma).stamp([x0], [y0], 31).sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("sigma", [0.35, 0.9])
def test_derivative_matches_finite_difference(sigma):
    xi = np.arange(7) - 3.0
    x0, h = 0.27, 1e-5
    fd = (pixel_integrated_gaussian(xi, x0 + h, sigma) - pixel_integrated_gaussian(xi, x0 - h, sigma)) / (2 * h)
    np.testing.assert_allclose(pixel_integrated_gaussian_deriv(xi, x0, sigma), fd, rtol=1e-6, atol=1e-12)
    psf = PixelGaussian(sigma)
    f, dfx, dfy = psf.stamp_deriv([x0], [-0.1], 5)
    fdx = (psf.stamp([x0 + h], [-0.1], 5) - psf.stamp([x0 - h], [-0.1], 5)) / (2 * h)
    fdy = (psf.stamp([x0], [-0.1 + h], 5) - psf.stamp([x0], [-0.1 - h], 5)) / (2 * h)
    np.testing.assert_allclose(dfx, fdx, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(dfy, fdy, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(f, psf.stamp([x0], [-0.1], 5), rtol=0, atol=0)


def test_vectorised_over_centres_equals_loop():
    rng = np.random.default_rng(3)
    x0, y0 = rng.uniform(-0.5, 0.5, 17), rng.uniform(-0.5, 0.5, 17)
    psf = PixelGaussian(0.7)
    batch = psf.stamp(x0, y0, 5)
    assert batch.shape == (17, 5, 5)
    for m in range(17):
        np.testing.assert_array_equal(batch[m], psf.stamp(x0[m], y0[m], 5)[0])
    # orientation: out[m, row j, column i]; a spot moved right puts more light in column 3 than column 1
    s = psf.stamp([0.3], [0.0], 5)[0]
    assert s[2, 3] > s[2, 1] and s[1, 2] == pytest.approx(s[3, 2], rel=1e-14)


def test_box_fraction_and_stamp_size():
    psf = PixelGaussian(0.85)
    e = erf(3 / (2 * np.sqrt(2) * 0.85))  # light inside +-1.5 px per axis
    assert float(psf.box_fraction(3)[0]) == pytest.approx(e**2, rel=1e-13)
    assert 1 - e**2 == pytest.approx(0.15, abs=0.005)  # Sec. 3.2: 15% outside a 3x3 ROI
    for frac in (1e-3, 1e-6):
        k = psf.stamp_size(frac)
        assert k % 2 == 1
        assert 1 - float(psf.box_fraction(k)[0]) <= frac


@pytest.mark.parametrize("bad", [0.0, -0.5, np.nan, np.inf])
def test_bad_sigma(bad):
    with pytest.raises(ParameterError, match="`sigma`"):
        PixelGaussian(bad)


def test_bad_centres_and_size():
    psf = PixelGaussian(0.6)
    with pytest.raises(ParameterError, match="`x0`.*nan"):
        psf.stamp([np.nan], [0.0], 3)
    with pytest.raises(ParameterError, match="`y0`"):
        psf.stamp([0.0], [np.nan], 3)
    with pytest.raises(ParameterError, match="`size`.*4"):
        psf.stamp([0.0], [0.0], 4)


def test_describe_and_immutable():
    psf = PixelGaussian(0.6)
    assert psf.describe() == {"type": "PixelGaussian", "sigma": 0.6}
    with pytest.raises(AttributeError):
        psf.sigma = 1.0  # type: ignore[misc]
