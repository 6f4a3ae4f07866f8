"""The Sensor in the renderer: ideal is bit for bit, effects land where stated, truth lists defects and hits."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.psf import Airy, PixelGaussian
from startrack.rendering import render_field, rerender
from startrack.rendering.frame import render
from startrack.sensor import Sensor
from startrack.table import Table

SHAPE = (128, 160)


def _stars():
    return Table({"x": [40.2, 100.7, 20.0], "y": [30.4, 80.1, 100.3], "flux_e": [5e4, 2e4, 1e4]})


def _none():
    return Table({"x": np.zeros(0), "y": np.zeros(0), "flux_e": np.zeros(0)})


def test_ideal_sensor_changes_nothing():
    det = Detector(SHAPE, background_e=30.0, dark_current_e_s=2.0)
    for noise in (True, False):
        f0, t0 = render(_stars(), PixelGaussian(0.6), det, rng=5, noise=noise)
        f1, t1 = render(_stars(), PixelGaussian(0.6), det, rng=5, noise=noise, sensor=Sensor(seed=9))
        assert np.array_equal(f0, f1) and f0.dtype == f1.dtype
        assert "sensor" not in t1.meta and np.array_equal(t0["flags"], t1["flags"])


def test_mean_frame_is_the_stated_model():
    det = Detector(SHAPE, background_e=40.0, dark_current_e_s=3.0, exposure_s=0.5)
    s = Sensor(crosstalk=0.05, prnu=0.02, vignetting=0.2, stray_light_e=10.0, limb_glow_e=5.0, limb_angle_deg=90,
               dsnu_e_s=0.5, hot_pixels=1e-3, telegraphic=0.0, seed=2)
    mean, _ = render(_stars(), PixelGaussian(0.6), det, noise=False, sensor=s)
    stars_e, _ = render(_stars(), PixelGaussian(0.6), Detector(SHAPE, read_noise_e=0), noise=False)
    m = s.maps(SHAPE, 3.0)
    light = (s.response.apply_crosstalk(stars_e) + 40.0) * s.vignetting_map(SHAPE) + s.additive_light_e(SHAPE)
    dark = m.dark_e_s.ravel().copy()
    dark[m.hot_index] += m.hot_rate_e_s
    np.testing.assert_allclose(mean, light * m.response + 0.5 * dark.reshape(SHAPE), rtol=1e-12)


def test_star_fluxes_survive_crosstalk_and_diffusion():
    det = Detector(SHAPE, read_noise_e=0)
    s = Sensor(crosstalk=0.1, diffusion_px=0.3)
    mean, truth = render(_stars(), PixelGaussian(0.6), det, noise=False, sensor=s)
    ref, _ = render(_stars(), PixelGaussian(np.hypot(0.6, 0.3)), det, noise=False)
    # same total light, spread more widely
    assert mean.sum() == pytest.approx(ref.sum(), rel=1e-6)
    assert mean[30, 40] < ref[30, 40]


def test_truth_lists_defects_hits_and_flags():
    det = Detector(SHAPE)
    s = Sensor(hot_pixels=5e-3, dead_columns=1, cosmic_rate=2000.0, seed=1)
    m = s.maps(SHAPE)
    hx, hy = int(m.hot_index[0] % SHAPE[1]), int(m.hot_index[0] // SHAPE[1])
    stars = Table({"x": [hx + 0.2, 64.0], "y": [hy - 0.1, 64.0], "flux_e": [1e4, 1e4]})
    frame, truth = render(stars, PixelGaussian(0.6), det, rng=3, sensor=s)
    ev = truth.meta["sensor_events"]
    kinds = set(ev["kind"])
    assert {"hot", "dead_column", "cosmic"} <= kinds
    assert truth["flags"][0] & Flag.DEFECT
    assert Sensor.from_dict(truth.meta["sensor"]) == s
    hits = ev[ev["kind"] == "cosmic"]
    # the hit charge is in the frame (single pixel hits far from stars: at least its charge minus 5 sigma noise)
    h1 = hits[(hits["n_pixels"] == 1) & (hits["value"] > 2000)]
    for x, y, q in zip(h1["x"][:5], h1["y"][:5], h1["value"][:5]):
        ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
        if 0 <= ix < SHAPE[1] and 0 <= iy < SHAPE[0]:
            assert frame[iy, ix] - det.offset_adu > q - 5 * np.sqrt(q + 100) - 1


def test_render_field_sidecar_rerenders_bit_for_bit():
    det = Detector(SHAPE, background_e=20.0)
    s = Sensor(hot_pixels=1e-3, cosmic_rate=500.0, prnu=0.01, vignetting=0.1, crosstalk=0.03, seed=4)
    f, t, settings = render_field(SHAPE, 10, PixelGaussian(0.7), det, 7, sensor=s)
    f2, t2, _ = rerender(settings)
    assert np.array_equal(f, f2)
    assert np.array_equal(t.meta["sensor_events"]["x"], t2.meta["sensor_events"]["x"])
    f3, _, _ = render_field(SHAPE, 10, PixelGaussian(0.7), det, 8, sensor=s)
    assert not np.array_equal(f, f3)
    # without a sensor the settings and frame are those of before
    f4, _, s4 = render_field(SHAPE, 10, PixelGaussian(0.7), det, 7)
    assert "sensor" not in s4


@pytest.mark.parametrize("kw", [{"hot_pixels": -1e-4}, {"hot_pixels": 1.5}, {"cosmic_rate": -5}, {"prnu": -0.01},
                                {"dead_pixels": 2.0}, {"telegraphic": 1.1}, {"vignetting": 1.0},
                                {"vignetting_model": "cos3"}, {"dsnu_e_s": -1}, {"dead_columns": -1},
                                {"dead_columns": 1.5}, {"pixel_pitch_um": 0}, {"seed": -1}, {"prnu": 0.5},
                                {"crosstalk_kernel": [[0, 0.1, 0], [0.1, 0.5, 0.1], [0, 0.1, 0]]},
                                {"stray_light_e": float("nan")}, {"limb_scale_px": -3}])
def test_bad_sensor_input(kw):
    with pytest.raises(ParameterError):
        Sensor(**kw)


def test_sensor_errors_in_render():
    det = Detector((16, 8))
    with pytest.raises(ParameterError, match="columns"):
        render(_none(), PixelGaussian(0.6), det, sensor=Sensor(dead_columns=9))
    with pytest.raises(ParameterError, match="PixelGaussian"):
        render(_none(), Airy(0.55, 4.0, 5.0), Detector(SHAPE), sensor=Sensor(intrapixel=0.1))
    with pytest.raises(ParameterError, match="sensor"):
        render(_none(), PixelGaussian(0.6), det, sensor={"prnu": 0.01})
    with pytest.raises(ParameterError, match="unknown sensor"):
        Sensor.from_dict({"type": "Sensor", "hot_pixel": 1e-4})
    # crosstalk alone works with any PSF
    render(_stars()[[0]], Airy(0.55, 4.0, 5.0), Detector(SHAPE), sensor=Sensor(crosstalk=0.05))


def test_sky_field_with_sensor_rerenders():
    from startrack.camera import Camera
    from startrack.rendering import render_sky_field

    cam = Camera(shape=(96, 128), focal_length_px=500.0)
    det = Detector((96, 128), exposure_s=0.2)
    s = Sensor(hot_pixels=1e-3, cosmic_rate=3000.0, crosstalk=0.1, seed=2)
    f, t, settings = render_sky_field(cam, (172.369, 57.649, 303.422), PixelGaussian(0.7), det, 5, aperture_mm=18.4,
                                      sensor=s)
    assert settings["sensor"] == s.describe()
    f2, t2, _ = rerender(settings)
    assert np.array_equal(f, f2) and len(t2.meta["sensor_events"]) == len(t.meta["sensor_events"])
    f0, _, s0 = render_sky_field(cam, (172.369, 57.649, 303.422), PixelGaussian(0.7), det, 5, aperture_mm=18.4)
    assert "sensor" not in s0 and not np.array_equal(f, f0)
