"""Statistics of the fixed-pattern maps, the illumination fields and the cosmic-ray model against the stated model."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from startrack.sensor import (
    Sensor,
    draw_cosmic_hits,
    expected_hits,
    limb_glow_map,
    stray_light_map,
    vignetting_map,
)

SHAPE = (512, 512)
N = SHAPE[0] * SHAPE[1]


def test_prnu_map_moments():
    r = Sensor(prnu=0.02, seed=3).maps(SHAPE).response.ravel()
    assert abs(r.mean() - 1) < 4 * 0.02 / np.sqrt(N)
    assert abs(r.std() - 0.02) < 4 * 0.02 / np.sqrt(2 * N)
    assert abs(stats.skew(r)) < 4 * np.sqrt(6 / N)


def test_dsnu_map_moments():
    d = Sensor(dsnu_e_s=1.5, seed=4).maps(SHAPE, dark_current_e_s=20.0).dark_e_s.ravel()
    assert abs(d.mean() - 20) < 4 * 1.5 / np.sqrt(N)
    assert abs(d.std() - 1.5) < 4 * 1.5 / np.sqrt(2 * N)


def test_hot_pixels_fraction_rates_and_telegraph():
    s = Sensor(hot_pixels=2e-3, hot_dark_e_s=300.0, hot_dark_sigma=0.8, telegraphic=0.3, seed=5)
    m = s.maps(SHAPE)
    n_hot = len(m.hot_index)
    assert abs(n_hot - 2e-3 * N) < 4 * np.sqrt(N * 2e-3)
    assert len(np.unique(m.hot_index)) == n_hot
    ln = np.log(m.hot_rate_e_s)
    assert abs(ln.mean() - np.log(300.0)) < 4 * 0.8 / np.sqrt(n_hot)
    assert abs(ln.std() - 0.8) < 4 * 0.8 / np.sqrt(2 * n_hot)
    p = m.hot_telegraphic.mean()
    assert abs(p - 0.3) < 4 * np.sqrt(0.3 * 0.7 / n_hot)
    # per frame: a telegraph pixel is high with probability telegraph_duty, and then at its full rate
    rng = np.random.default_rng(1)
    highs = []
    for _ in range(20):
        ev = s.expose(np.zeros(SHAPE), rng=rng).events
        rts = ev[ev["kind"] == "hot_rts"]
        highs.append(rts["high"])
        lo = rts["high"] == 0
        idx = np.searchsorted(m.hot_index, (rts["y"] * SHAPE[1] + rts["x"]).astype(np.int64))
        np.testing.assert_allclose(rts["value"][lo], 0.1 * m.hot_rate_e_s[idx][lo])
        np.testing.assert_allclose(rts["value"][~lo], m.hot_rate_e_s[idx][~lo])
    h = np.concatenate(highs)
    assert abs(h.mean() - 0.5) < 4 * np.sqrt(0.25 / len(h))


def test_hot_pixel_dark_signal_in_the_mean_frame():
    s = Sensor(hot_pixels=1e-3, telegraphic=0.0, seed=6)
    m = s.maps(SHAPE)
    f = s.expose(np.zeros(SHAPE), dark_current_e_s=1.0, exposure_s=0.5)
    np.testing.assert_allclose(f.mean_e.ravel()[m.hot_index], 0.5 * (1.0 + m.hot_rate_e_s))
    other = np.ones(N, bool)
    other[m.hot_index] = False
    np.testing.assert_allclose(f.mean_e.ravel()[other], 0.5)


def test_dead_low_pixels_and_columns():
    s = Sensor(dead_pixels=1e-3, low_pixels=2e-3, low_response=0.4, dead_columns=3, low_columns=2, seed=7)
    m = s.maps(SHAPE)
    for idx, f in ((m.dead_index, 1e-3), (m.low_index, 2e-3)):
        assert abs(len(idx) - f * N) < 4 * np.sqrt(f * N)
    r = m.response.ravel()
    assert np.all(r[m.dead_index] == 0)
    low_only = np.setdiff1d(m.low_index, m.dead_index)
    cols = np.concatenate([m.dead_columns, m.low_columns])
    low_only = low_only[~np.isin(low_only % SHAPE[1], cols)]
    np.testing.assert_allclose(r[low_only], 0.4)
    assert len(m.dead_columns) == 3 and len(m.low_columns) == 2 and len(np.unique(cols)) == 5
    assert np.all(m.response[:, m.dead_columns] == 0)
    mask = m.defect_mask()
    assert mask[:, cols].all() and mask.ravel()[m.dead_index].all()


def test_maps_repeat_per_seed_and_hits_differ_per_frame():
    s = Sensor(prnu=0.01, hot_pixels=1e-3, cosmic_rate=500.0, seed=11)
    a, b = s.maps(SHAPE), Sensor.from_dict(s.describe()).maps(SHAPE)
    assert np.array_equal(a.response, b.response) and np.array_equal(a.hot_index, b.hot_index)
    c = Sensor(prnu=0.01, hot_pixels=1e-3, seed=12).maps(SHAPE)
    assert not np.array_equal(a.response, c.response)
    # turning another effect on leaves the maps alone
    d = Sensor(prnu=0.01, hot_pixels=1e-3, dead_pixels=1e-3, seed=11).maps(SHAPE)
    assert np.array_equal(a.hot_index, d.hot_index)
    rng = np.random.default_rng(0)
    e1, e2 = (s.expose(np.zeros(SHAPE), rng=rng).events for _ in range(2))
    h1, h2 = e1[e1["kind"] == "cosmic"], e2[e2["kind"] == "cosmic"]
    assert len(h1) and len(h2) and not np.array_equal(h1["x"][:1], h2["x"][:1])
    assert np.array_equal(e1[e1["kind"] == "hot"]["x"], e2[e2["kind"] == "hot"]["x"])


def test_vignetting_models():
    for model in ("poly", "cos4"):
        v = vignetting_map((101, 201), 0.3, model)
        assert v[50, 100] == pytest.approx(1.0)
        for corner in (v[0, 0], v[0, -1], v[-1, 0], v[-1, -1]):
            assert corner == pytest.approx(0.7, rel=1e-12)
    # cos^4: the angle from the focal length independently
    v = vignetting_map((101, 201), 0.3, "cos4")
    rc = np.hypot(50, 100)
    f = rc / np.tan(np.arccos(0.7 ** 0.25))
    assert v[50, 0] == pytest.approx(np.cos(np.arctan(100 / f)) ** 4)
    # poly: quadratic in r
    vp = vignetting_map((101, 201), 0.3, "poly")
    assert vp[50, 0] == pytest.approx(1 - 0.3 * 100**2 / rc**2)


def test_stray_light_and_limb_glow():
    g = stray_light_map((64, 128), 50.0, 0.0)
    assert g[:, 0].max() == 0 and g[:, -1].min() == pytest.approx(50.0)
    np.testing.assert_allclose(np.diff(g, 2, axis=1), 0, atol=1e-12)
    g90 = stray_light_map((64, 128), 50.0, 90.0)
    assert g90[-1, 5] == pytest.approx(50.0) and g90[0, 5] == pytest.approx(0.0, abs=1e-12)
    lg = limb_glow_map((64, 128), 100.0, 180.0, 20.0)
    np.testing.assert_allclose(lg[:, 0], 100.0)
    np.testing.assert_allclose(lg[:, 40], 100.0 * np.exp(-2.0))


def test_cosmic_ray_rate_within_poisson_error():
    shape, pitch, t, rate = (256, 256), 10.0, 2.0, 20.0
    mu = expected_hits(rate, shape, pitch, t)
    assert mu == pytest.approx(20 * (256 * 10e-4) ** 2 * 2)
    rng = np.random.default_rng(2)
    n = [len(draw_cosmic_hits(rate, shape, pitch, t, rng).x) for _ in range(400)]
    assert abs(np.mean(n) - mu) < 4 * np.sqrt(mu / 400)
    assert abs(np.var(n) / mu - 1) < 4 * np.sqrt(2 / 400)


def test_cosmic_ray_charge_and_geometry_follow_the_model():
    rng = np.random.default_rng(3)
    hits = draw_cosmic_hits(1e5, (512, 512), 5.5, 1.0, rng, depth_um=12.0, e_per_um=80.0, width_e_per_um=8.0)
    m = len(hits.x)
    assert m > 1000
    # charge per um of path ~ Moyal(80, 8)
    q = hits.charge_e * hits.cos_theta / 12.0
    assert stats.kstest(q, stats.moyal(loc=80.0, scale=8.0).cdf).pvalue > 1e-3
    # isotropic through a plane: cos^2 theta uniform
    assert stats.kstest(hits.cos_theta**2, "uniform").pvalue > 1e-3
    # projected length depth tan(theta) / pitch
    length = np.hypot(hits.x_end - hits.x, hits.y_end - hits.y)
    tan = np.sqrt(1 - hits.cos_theta**2) / hits.cos_theta
    np.testing.assert_allclose(length, np.minimum(12.0 * tan / 5.5, np.hypot(512, 512)), rtol=1e-9)
    # charge lands on the frame: all of it for tracks inside, never more; pixels touched ~ track length
    inside = (np.minimum(hits.x, hits.x_end) > 0) & (np.maximum(hits.x, hits.x_end) < 511) \
        & (np.minimum(hits.y, hits.y_end) > 0) & (np.maximum(hits.y, hits.y_end) < 511)
    np.testing.assert_allclose(hits.charge_frame_e[inside], hits.charge_e[inside], rtol=1e-9)
    assert np.all(hits.charge_frame_e <= hits.charge_e * (1 + 1e-12))
    assert np.all(hits.n_pixels[inside] <= np.ceil(length[inside]) * 2 + 2)
    cheb = np.maximum(np.abs(hits.x_end - hits.x), np.abs(hits.y_end - hits.y))  # pixels a line must cross
    assert np.all(hits.n_pixels[inside] >= np.floor(cheb[inside] - 1 / 8))
    single = hits.n_pixels[inside] == 1
    assert 0.05 < single.mean() < 0.95  # single- and multi-pixel tracks
    img = hits.image((512, 512))
    assert img.sum() == pytest.approx(hits.charge_frame_e.sum())
