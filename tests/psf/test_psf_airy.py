"""Airy and ImagePSF: normalisation, encircled/ensquared energy, pixel integration accuracy."""

import numpy as np
import pytest
from scipy import integrate

from startrack.errors import ParameterError, ShapeError
from startrack.psf import Airy, ImagePSF, PixelGaussian


@pytest.fixture(scope="module")
def airy():
    # w = lambda N / p = 0.6 * 6 / 4 = 0.9 px
    return Airy(wavelength_um=0.6, f_number=6.0, pixel_pitch_um=4.0)


def test_scale_and_fwhm(airy):
    assert airy.scale_px == pytest.approx(0.9)
    # half maximum at r = 0.5145 w (FWHM 1.029 w); first zero at 1.2197 w
    assert airy.intensity(0.51449 * airy.scale_px) / airy.intensity(0.0) == pytest.approx(0.5, abs=1e-4)
    assert airy.intensity(airy.first_zero_px) / airy.intensity(0.0) < 1e-20


@pytest.mark.parametrize("r_w", [0.3, 1.2197, 2.2331, 3.2383, 7.3])
def test_encircled_energy_against_numerical_integral(airy, r_w):
    r = r_w * airy.scale_px
    num, _ = integrate.quad(lambda t: 2 * np.pi * t * float(airy.intensity(t)), 0, r, limit=200, epsabs=1e-13)
    assert airy.encircled_energy(r) == pytest.approx(num, abs=1e-10)


def test_encircled_energy_textbook_values(airy):
    w = airy.scale_px
    # Born & Wolf: 83.8% inside the first dark ring, 91.0% the second, 93.8% the third
    assert airy.encircled_energy(1.2197 * w) == pytest.approx(0.838, abs=5e-4)
    assert airy.encircled_energy(2.2331 * w) == pytest.approx(0.910, abs=5e-4)
    assert airy.encircled_energy(3.2383 * w) == pytest.approx(0.938, abs=5e-4)


@pytest.mark.parametrize("k", [3, 7, 15])
def test_centred_stamp_sums_to_ensquared_energy(airy, k):
    s = airy.stamp([0.0], [0.0], k)[0]
    assert s.sum() == pytest.approx(airy.ensquared_energy(k), abs=1e-6)
    # ensquared energy lies between the inscribed and circumscribed encircled energies
    assert airy.encircled_energy(k / 2) < airy.ensquared_energy(k) < airy.encircled_energy(k / np.sqrt(2))


def test_pixel_integration_converges(airy):
    x0, y0 = np.array([0.0, 0.37, -0.21]), np.array([0.0, -0.44, 0.12])
    ref = Airy(0.6, 6.0, 4.0, samples=2 * airy.samples).stamp(x0, y0, 9)
    assert np.abs(airy.stamp(x0, y0, 9) - ref).max() < 1e-6
    # brute force on one pixel: 2-D adaptive quadrature of the intensity over the centre pixel
    val, _ = integrate.dblquad(lambda y, x: float(airy.intensity(np.hypot(x - 0.37, y + 0.44))),
                               -0.5, 0.5, -0.5, 0.5, epsabs=1e-11)
    assert airy.stamp([0.37], [-0.44], 3)[0, 1, 1] == pytest.approx(val, abs=1e-7)


def test_undersampled_airy_uses_more_nodes():
    psf = Airy(0.55, 1.9, 6.9)  # the tetra3 camera: w = 0.15 px
    assert psf.samples >= 32 or psf.samples >= 6 / psf.scale_px
    s = psf.stamp([0.2], [0.1], 11)[0]
    ref = Airy(0.55, 1.9, 6.9, samples=64).stamp([0.2], [0.1], 11)[0]
    assert np.abs(s - ref).max() < 1e-5


def test_symmetry_and_stamp_size(airy):
    a = airy.stamp([0.3], [-0.2], 9)[0]
    b = airy.stamp([-0.3], [-0.2], 9)[0]
    assert np.allclose(a, b[:, ::-1], atol=1e-15)
    c = airy.stamp([-0.2], [0.3], 9)[0]
    assert np.allclose(a, c.T, atol=1e-15)
    k = airy.stamp_size()
    assert k % 2 == 1 and airy.encircled_energy(k / 2) >= 0.99
    assert airy.encircled_energy((k - 2) / 2) < 0.99 + 1e-3
    assert airy.describe() == {"type": "Airy", "wavelength_um": 0.6, "f_number": 6.0, "pixel_pitch_um": 4.0,
                               "samples": airy.samples}


def _gauss_image(sigma, o, half_px=6.0, shift=(0.0, 0.0)):
    n = int(half_px * o)
    g = np.arange(-n, n + 1) / o
    xx, yy = np.meshgrid(g - shift[0], g - shift[1])
    return np.exp(-(xx**2 + yy**2) / (2 * sigma**2))


@pytest.mark.parametrize("sigma,o,tol", [(1.0, 8, 1e-6), (1.2, 3, 2e-5), (0.8, 5, 1e-5)])
def test_image_psf_reproduces_pixel_gaussian(sigma, o, tol):
    psf = ImagePSF(_gauss_image(sigma, o), oversampling=o)
    x0 = np.array([0.0, 0.31, -0.47])
    y0 = np.array([0.0, -0.12, 0.5])
    ref = PixelGaussian(sigma).stamp(x0, y0, 7)
    assert np.abs(psf.stamp(x0, y0, 7) - ref).max() < tol
    assert psf.stamp([0.0], [0.0], 15).sum() == pytest.approx(1.0, abs=1e-6)


def test_image_psf_centre_and_asymmetric_image():
    o = 6
    img = _gauss_image(1.0, o, shift=(0.5, 0.0))  # Gaussian centred half a pixel right of the image centre
    n = (img.shape[1] - 1) / 2
    psf = ImagePSF(img, o, centre=(n + 0.5 * o, n))
    ref = PixelGaussian(1.0).stamp([0.2], [0.1], 7)
    assert np.abs(psf.stamp([0.2], [0.1], 7) - ref).max() < 1e-5
    assert psf.describe()["oversampling"] == 6


def test_bad_inputs():
    with pytest.raises(ParameterError, match="`wavelength_um`"):
        Airy(-0.5, 4, 5)
    with pytest.raises(ParameterError, match="`f_number`"):
        Airy(0.5, np.nan, 5)
    with pytest.raises(ParameterError, match="`pixel_pitch_um`"):
        Airy(0.5, 4, 0)
    with pytest.raises(ParameterError, match="`samples`"):
        Airy(0.5, 4, 5, samples=0)
    with pytest.raises(ParameterError, match="`x0`"):
        Airy(0.5, 4, 5).stamp([np.nan], [0.0], 5)
    with pytest.raises(ParameterError, match="`size`"):
        Airy(0.5, 4, 5).stamp([0.0], [0.0], 4)
    with pytest.raises(ShapeError, match="`image`"):
        ImagePSF(np.ones(5), 2)
    with pytest.raises(ParameterError, match="`image`"):
        ImagePSF(-np.ones((5, 5)), 2)
    with pytest.raises(ParameterError, match="`image`"):
        ImagePSF(np.full((5, 5), np.nan), 2)
    with pytest.raises(ParameterError, match="`oversampling`"):
        ImagePSF(np.ones((5, 5)), 0)


@pytest.mark.parametrize("args", [(0.55, 4.0, 5.0), (0.55, 1.9, 6.9)])
def test_airy_table_matches_exact(args):
    psf = Airy(*args)
    tab = psf.as_image_psf()
    k = psf.stamp_size()
    rng = np.random.default_rng(4)
    x0, y0 = rng.uniform(-0.5, 0.5, 20), rng.uniform(-0.5, 0.5, 20)
    exact = psf.stamp(x0, y0, k)
    fast = tab.stamp(x0, y0, k)
    assert np.abs(exact - fast).max() < 3e-5
    assert np.abs(exact.sum(axis=(1, 2)) - fast.sum(axis=(1, 2))).max() < 3e-5
    assert tab.total == pytest.approx(psf.ensquared_energy(k + 4))
