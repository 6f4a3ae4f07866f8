"""Detector: noise statistics, gain, offset, rounding, clipping, full well, bad input."""

import logging

import numpy as np
import pytest
from scipy import stats

from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError


def _levels_image(shape, levels):
    """Mean image whose columns cycle through `levels` (electrons)."""
    img = np.zeros(shape)
    img[:] = np.resize(np.asarray(levels, float), shape[1])[None, :]
    return img


@pytest.mark.parametrize("gain", [1.0, 2.5])
def test_variance_is_mean_plus_read_noise_squared(gain):
    # 5 signal levels x 20000 pixels each; background and dark add to the mean
    levels = [0.0, 10.0, 100.0, 1000.0, 5000.0]
    shape = (400, 250)
    det = Detector(shape, read_noise_e=10.0, dark_current_e_s=4.0, exposure_s=2.5, background_e=30.0,
                   gain_e_per_adu=gain, offset_adu=200.0)
    signal = _levels_image(shape, levels)
    frame = det.expose(signal, rng=11)
    e = det.adu_to_electrons(frame)
    for j, s in enumerate(levels):
        v = e[:, j::len(levels)].ravel()
        mu = s + 30.0 + 10.0
        var = mu + 10.0**2 + gain**2 / 12.0  # + quantisation of one ADU
        n = v.size
        assert v.mean() == pytest.approx(mu, abs=5 * np.sqrt(var / n))
        # sd of the sample variance ~ var sqrt(2/(n-1)) (plus a small Poisson-kurtosis term)
        sd = var * np.sqrt(2.0 / (n - 1) + mu / var**2 / n)
        assert v.var(ddof=1) == pytest.approx(var, abs=5 * sd)
        assert det.pixel_variance_e(s) == pytest.approx(mu + 100.0)


def test_pure_poisson_without_read_noise():
    det = Detector((300, 300), read_noise_e=0.0, background_e=3.7, offset_adu=0.0)
    f = det.noise_frame(rng=5).astype(float).ravel()
    # the counts follow Poisson(3.7): chi-square over the bins 0..10 (+ tail)
    k = np.arange(11)
    obs = np.array([np.sum(f == i) for i in k] + [np.sum(f > 10)])
    exp = np.append(stats.poisson.pmf(k, 3.7), stats.poisson.sf(10, 3.7)) * f.size
    chi2 = ((obs - exp) ** 2 / exp).sum()
    assert stats.chi2.sf(chi2, len(obs) - 1) > 1e-3


def test_gain_offset_and_rounding_exact():
    # no noise at all: Poisson of 0 mean is 0, read noise 0 -> exactly round(offset)
    det = Detector((3, 4), read_noise_e=0.0, offset_adu=100.4)
    assert np.all(det.expose(np.zeros((3, 4)), rng=0) == 100)
    det = Detector((3, 4), read_noise_e=0.0, offset_adu=100.6)
    assert np.all(det.noise_frame(rng=0) == 101)
    # gain: N electrons -> N / g ADU, rounded half to even (np.rint)
    det = Detector((1, 1), read_noise_e=0.0, gain_e_per_adu=4.0, full_well_e=10.0, offset_adu=0.0)
    assert det.expose(np.full((1, 1), 1e6), rng=1)[0, 0] == np.rint(10.0 / 4.0) == 2
    assert det.adu_to_electrons(2) == 8.0
    assert det.electrons_to_adu(10.0) == 2.5


def test_clipping_full_well_and_adc():
    shape = (50, 50)
    det = Detector(shape, read_noise_e=0.0, full_well_e=1000.0, offset_adu=10.0)
    f = det.expose(np.full(shape, 5000.0), rng=2)
    assert np.all(f == 1010)
    assert det.saturation_adu == 1010
    det = Detector(shape, read_noise_e=5.0, bit_depth=12)
    f = det.expose(np.full(shape, 1e5), rng=3)
    assert f.dtype == np.uint16 and np.all(f == 4095) and det.saturation_adu == 4095
    # clip at 0: zero mean, read noise 10, no offset: about half the pixels at 0, none below
    det = Detector((200, 200), read_noise_e=10.0, offset_adu=0.0)
    f = det.noise_frame(rng=4)
    frac0 = np.mean(f == 0)
    assert frac0 == pytest.approx(stats.norm.cdf(0.5 / 10.0), abs=0.01)


@pytest.mark.parametrize("bits,dtype,top", [(8, np.uint8, 255), (10, np.uint16, 1023), (16, np.uint16, 65535),
                                            (20, np.uint32, 2**20 - 1)])
def test_bit_depth_dtype(bits, dtype, top):
    det = Detector((4, 4), bit_depth=bits, read_noise_e=0)
    f = det.expose(np.full((4, 4), 1e9), rng=0)
    assert f.dtype == dtype and det.max_adu == top and np.all(f == top)


def test_same_seed_same_frame():
    det = Detector((64, 64), background_e=20.0)
    s = np.zeros((64, 64))
    a, b, c = det.expose(s, rng=7), det.expose(s, rng=7), det.expose(s, rng=8)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_background_map_and_inputs_unchanged():
    bg = np.linspace(0, 100, 20 * 30).reshape(20, 30)
    det = Detector((20, 30), background_e=bg, read_noise_e=0.0)
    bg[0, 0] = 1e9  # the detector keeps its own copy
    assert det.mean_background_e()[0, 0] == 0.0
    s = np.ones((20, 30))
    det.expose(s, rng=0)
    assert np.all(s == 1)
    assert det.describe()["background_e"] == {"map_mean": pytest.approx(50.0)}
    d2 = Detector.from_dict(Detector((5, 6), read_noise_e=3.0, full_well_e=2e4).describe())
    assert d2.describe() == Detector((5, 6), read_noise_e=3.0, full_well_e=2e4).describe()


def test_bad_inputs():
    for shape in [(0, 5), (-1, 5), (5,), (5.5, 4), "ab"]:
        with pytest.raises(ParameterError, match="`shape`"):
            Detector(shape)
    for name in ["read_noise_e", "dark_current_e_s", "background_e"]:
        with pytest.raises(ParameterError, match=f"`{name}`"):
            Detector((4, 4), **{name: -1.0})
        with pytest.raises(ParameterError, match=f"`{name}`"):
            Detector((4, 4), **{name: np.nan})
    for name in ["exposure_s", "gain_e_per_adu", "full_well_e", "qe"]:
        with pytest.raises(ParameterError, match=f"`{name}`"):
            Detector((4, 4), **{name: 0.0})
    with pytest.raises(ParameterError, match="`qe`"):
        Detector((4, 4), qe=1.2)
    for bits in [0, 33, 12.5, "16", None]:
        with pytest.raises(ParameterError, match="`bit_depth`"):
            Detector((4, 4), bit_depth=bits)
    with pytest.raises(ShapeError, match="`background_e`"):
        Detector((4, 4), background_e=np.zeros((3, 4)))
    det = Detector((4, 4))
    with pytest.raises(ShapeError, match="`mean_signal_e`"):
        det.expose(np.zeros((4, 5)))
    with pytest.raises(ParameterError, match="`mean_signal_e`"):
        det.expose(np.full((4, 4), -1.0))
    with pytest.raises(ParameterError, match="`mean_signal_e`"):
        det.expose(np.full((4, 4), np.nan))
    with pytest.raises(ParameterError, match="`mean_signal_e`"):
        det.expose(np.full((4, 4), 1e20))


def test_record_is_expose_on_the_full_mean_image():
    """Detector.record takes the mean image with background and dark; expose adds them and records."""
    det = Detector((6, 7), read_noise_e=3.0, background_e=20.0, dark_current_e_s=2.0, exposure_s=0.5,
                   gain_e_per_adu=2.0, offset_adu=10.0, bit_depth=12)
    signal = np.arange(42, dtype=float).reshape(6, 7) * 10.0
    a = det.expose(signal, rng=5)
    b = det.record(det.mean_image_e(signal), rng=np.random.default_rng(5))
    assert a.dtype == b.dtype == np.uint16 and np.array_equal(a, b)
    assert np.array_equal(det.noise_frame(rng=6), det.record(det.mean_image_e(np.zeros((6, 7))), rng=6))


# -- the default bias offset and the ADC-clipping warning ---------------------------------------------------------
class _Records(logging.Handler):
    """Collects the records of the ``startrack.detector`` logger itself.

    Whatever was done to the logging tree before: propagation turned off, or the logger disabled by a
    ``logging.config`` call with ``disable_existing_loggers`` (import-linter, run in-process by the architecture
    test, does that).
    """

    def __init__(self):
        super().__init__(logging.WARNING)
        self.records = []

    def emit(self, record):
        self.records.append(record)

    def __enter__(self):
        self.logger = logging.getLogger("startrack.detector")
        self.old_level, self.old_disabled = self.logger.level, self.logger.disabled
        self.logger.setLevel(logging.WARNING)
        self.logger.disabled = False
        self.logger.addHandler(self)
        return self

    def __exit__(self, *exc):
        self.logger.removeHandler(self)
        self.logger.setLevel(self.old_level)
        self.logger.disabled = self.old_disabled


def test_default_offset_keeps_the_noise_inside_the_adc_range():
    from startrack.detector import default_offset_adu

    assert Detector((4, 4)).offset_adu == 100.0 == default_offset_adu()
    assert Detector((4, 4), read_noise_e=50.0).offset_adu == 500.0  # 10 read-noise widths
    assert Detector((4, 4), read_noise_e=10.0, gain_e_per_adu=0.5).offset_adu == 200.0  # in ADU: 20 ADU noise
    assert Detector((4, 4), bit_depth=8).offset_adu == 32.0  # 1/8 of the 8-bit range
    assert Detector((4, 4), bit_depth=12, read_noise_e=1000.0).offset_adu == 512.0
    assert Detector((4, 4), offset_adu=0).offset_adu == 0.0  # an explicit offset stays
    d = Detector((5, 6), read_noise_e=3.0)
    assert Detector.from_dict(d.describe()).describe() == d.describe() and d.describe()["offset_adu"] == 100.0


@pytest.mark.parametrize("background_e", [0.0, 20.0])
def test_default_noise_frame_has_the_model_variance(background_e):
    # chi-square per pixel of a default frame against the model: 1 within 5 sd (sd = sqrt(2 / n) = 0.0055);
    # with offset 0 and no background the clipped frame gave 0.51
    shape = (256, 256)
    det = Detector(shape, background_e=background_e)
    with _Records() as rec:
        f = det.noise_frame(rng=21)
    assert not rec.records
    mean_adu = det.offset_adu + background_e  # gain 1
    var = det.read_noise_e**2 + background_e + 1.0 / 12.0  # read noise, shot noise, quantisation
    chi2 = np.mean((f.astype(float) - mean_adu) ** 2 / var)
    assert chi2 == pytest.approx(1.0, abs=5 * np.sqrt(2.0 / f.size))
    assert f.min() > 0 and det.adc_clipping(f) == {"at_zero": 0.0, "at_full_scale": 0.0}


def test_offset_zero_frame_warns_and_says_so_in_the_sidecar():
    from startrack.psf import PixelGaussian
    from startrack.rendering import render_field

    shape = (128, 128)
    det = Detector(shape, read_noise_e=10.0, offset_adu=0.0)
    with _Records() as rec:
        frame, _, settings = render_field(shape, 5, PixelGaussian(0.7), det, seed=3)
    msgs = [r.getMessage() for r in rec.records]
    assert len(msgs) == 1 and "clipped" in msgs[0] and "at 0 ADU" in msgs[0] and "offset_adu=0" in msgs[0]
    clip = settings["adc_clipped_fraction"]
    # P(read noise < 0.5 ADU) = Phi(0.05) = 0.520 of the pixels read 0 (stars cover a few dozen pixels)
    assert clip["at_zero"] == pytest.approx(stats.norm.cdf(0.05), abs=0.01) and clip["at_full_scale"] == 0.0
    assert frame.min() == 0
    noise = det.noise_frame(rng=5).astype(float)  # the clipped noise keeps half its variance: chi-square 0.5
    assert np.mean(noise**2 / (100.0 + 1 / 12)) == pytest.approx(0.5, abs=0.03)
    with _Records() as rec:
        _, _, ok = render_field(shape, 5, PixelGaussian(0.7), Detector(shape, read_noise_e=10.0), seed=3)
    assert not rec.records and ok["adc_clipped_fraction"] == {"at_zero": 0.0, "at_full_scale": 0.0}
    _, _, mean_only = render_field(shape, 5, PixelGaussian(0.7), det, seed=3, noise=False)
    assert mean_only["adc_clipped_fraction"] is None  # no ADC without noise


def test_full_scale_clipping_warns():
    det = Detector((40, 40), read_noise_e=2.0, bit_depth=8)
    with _Records() as rec:
        f = det.expose(np.full((40, 40), 1e4), rng=0)
    assert np.all(f == 255) and det.adc_clipping(f)["at_full_scale"] == 1.0
    assert any("at full scale (255 ADU, 8 bits)" in r.getMessage() for r in rec.records)
