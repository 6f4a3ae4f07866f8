"""Single-frame cosmic-ray rejection: the PSF-sharpness bound, hits found, stars untouched, bad input."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from robustness_util import hot_pixels, record, star_field, tracks
from scipy.integrate import quad

from startrack.acquire import global_background
from startrack.acquire.cosmics import (
    diagonal_ratio,
    fill_from_neighbours,
    find_cosmic_rays,
    lacosmic_map,
    neighbour_ratio,
    sharpness_map,
)
from startrack.errors import ParameterError, ShapeError

SHAPE = (256, 256)


def _pixel_light(c, sigma):
    """Light of the pixel centred at c of a unit 1-D Gaussian at 0, by numerical integration."""
    return quad(lambda t: math.exp(-t * t / (2 * sigma**2)) / (math.sqrt(2 * math.pi) * sigma), c - 0.5, c + 0.5)[0]


@pytest.mark.parametrize("sigma", [0.4, 0.6, 0.85, 1.5])
def test_neighbour_ratio_is_the_centred_star_by_integration(sigma):
    ref = 2 * _pixel_light(1.0, sigma) / _pixel_light(0.0, sigma)
    assert neighbour_ratio(sigma) == pytest.approx(ref, rel=1e-6)
    # and no sub-pixel position does better: brute force over phases and over the next pixels
    worst = min((_pixel_light(i - u - 1, sigma) + _pixel_light(i - u + 1, sigma)) / _pixel_light(i - u, sigma)
                for u in np.linspace(-0.5, 0.5, 41) for i in (0, 1, 2))
    assert neighbour_ratio(sigma) <= worst + 1e-9


@pytest.mark.parametrize("sigma", [0.5, 0.85, 1.5])
def test_no_star_pixel_is_called_a_hit(sigma):
    rng = np.random.default_rng(int(sigma * 100))
    mean, truth = star_field(SHAPE, 80, sigma, rng, flux_range_e=(1e3, 3e5), min_separation=6.0)
    frame = record(mean, rng)
    bg = global_background(frame)
    hits = sharpness_map(frame, bg.level, bg.noise, sigma_psf=sigma)
    assert hits.info["n_pixels"] == 0
    # also without the frame's PSF radius (the floor of 0.4 px)
    assert sharpness_map(frame, bg.level, bg.noise).info["n_pixels"] == 0


def test_hits_and_tracks_are_found_and_grown():
    rng = np.random.default_rng(7)
    mean, _ = star_field(SHAPE, 40, 0.85, rng)
    hit_e = tracks(SHAPE, 40, rng)
    frame = record(mean + hit_e, rng)
    bg = global_background(frame)
    hits = sharpness_map(frame, bg.level, bg.noise, sigma_psf=0.85)
    # hits not buried in a bright star (a hit below twice the star's own light on a pixel cannot be told apart)
    shown = hit_e > 2 * np.maximum(mean - 100.0, 0)
    strong = (hit_e > 10 * bg.noise) & shown
    assert hits.mask[strong].mean() > 0.99
    # charge left unmasked above the detection level of 5 noise sigmas: at most a pixel or two
    assert np.count_nonzero((hit_e > 5 * bg.noise) & shown & ~hits.mask) <= 2
    assert 30 <= hits.info["n_hits"] <= 45


def test_a_hit_on_a_star_is_found_and_hot_pixels_are_sharp_too():
    rng = np.random.default_rng(8)
    mean, truth = star_field(SHAPE, 30, 0.85, rng)
    hot, extra = hot_pixels(SHAPE, 2e-3, rng, rate_e=(500.0, 3000.0))
    x, y = int(round(truth["x"][0])), int(round(truth["y"][0]))
    hit = np.zeros(SHAPE)
    hit[y + 1, x] = 3000.0
    frame = record(mean + extra + hit, rng)
    bg = global_background(frame)
    m = sharpness_map(frame, bg.level, bg.noise, sigma_psf=0.85).mask
    assert m[y + 1, x]
    assert m[hot].mean() > 0.95


def test_masked_pixels_are_neither_hits_nor_neighbours():
    rng = np.random.default_rng(9)
    frame = rng.normal(100, 5, SHAPE).astype(np.float32)
    frame[50, 50] += 2000
    mask = np.zeros(SHAPE, bool)
    mask[50, 50] = True
    assert not sharpness_map(frame, 100.0, 5.0, mask=mask).mask.any()
    mask[50, 50] = False
    mask[50, 51] = True  # a masked neighbour does not make its neighbour sharp
    frame2 = frame.copy()
    frame2[50, 52] += 2000
    res = sharpness_map(frame2, 100.0, 5.0, mask=mask)
    assert res.mask[50, 50] and res.mask[50, 52] and not res.mask[50, 51]


def test_fill_from_neighbours_is_the_mean_of_the_others():
    rng = np.random.default_rng(10)
    f = rng.normal(0, 1, (20, 20))
    mask = np.zeros(f.shape, bool)
    mask[5, 5] = mask[5, 6] = True
    out = fill_from_neighbours(f, mask)
    nb = [f[5 + dy, 5 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) not in ((0, 0), (0, 1))]
    assert out[5, 5] == pytest.approx(np.mean(nb), rel=1e-5)
    np.testing.assert_array_equal(out[~mask], f[~mask].astype(out.dtype))
    assert not np.isnan(out).any()


def test_lacosmic_through_astroscrappy_finds_a_single_hit():
    pytest.importorskip("astroscrappy")
    rng = np.random.default_rng(11)
    frame = rng.normal(100, 5, SHAPE).astype(np.float32)
    frame[60, 70] += 3000
    res = find_cosmic_rays(frame, 100.0, 5.0, method="lacosmic", sigma_psf=0.85)
    assert res.method == "lacosmic" and res.mask[60, 70] and res.info["n_pixels"] <= 3


def test_lacosmic_without_astroscrappy_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "astroscrappy", None)
    with pytest.raises(ParameterError, match="astroscrappy"):
        lacosmic_map(np.zeros(SHAPE), 5.0)


def test_bad_input():
    f = np.zeros(SHAPE)
    with pytest.raises(ParameterError, match="noise_adu"):
        sharpness_map(f, 0.0, 0.0)
    with pytest.raises(ParameterError, match="noise_adu"):
        sharpness_map(f, 0.0, -1.0)
    with pytest.raises(ShapeError, match="mask"):
        sharpness_map(f, 0.0, 1.0, mask=np.zeros((3, 3), bool))
    with pytest.raises(ShapeError, match="2-D"):
        sharpness_map(np.zeros(5), 0.0, 1.0)
    with pytest.raises(ParameterError, match="method"):
        find_cosmic_rays(f, 0.0, 1.0, method="median")
    with pytest.raises(ParameterError, match="sigma_px"):
        neighbour_ratio(-0.5)
    with pytest.raises(ParameterError, match="`k`"):
        sharpness_map(f, 0.0, 1.0, k=0)


@pytest.mark.parametrize("sigma", [0.5, 0.68, 1.2])
def test_diagonal_ratio_bounds_every_star_position_by_integration(sigma):
    q = diagonal_ratio(sigma)
    ref = 2 * (_pixel_light(1.0, sigma) / _pixel_light(0.0, sigma)) ** 2  # the centred star
    assert q <= ref + 1e-9
    rng = np.random.default_rng(12)
    for u, v in rng.uniform(-0.5, 0.5, (20, 2)):  # positions off the grid, pixels around the star, both diagonals
        for i in (-1, 0, 1):
            for j in (-1, 0, 1):
                p = _pixel_light(i - u, sigma) * _pixel_light(j - v, sigma)
                for sy in (1, -1):
                    a = _pixel_light(i - 1 - u, sigma) * _pixel_light(j - sy - v, sigma)
                    b = _pixel_light(i + 1 - u, sigma) * _pixel_light(j + sy - v, sigma)
                    assert (a + b) / p >= q * (1 - 1e-3)
