"""The tests' own sensor effects, independent of startrack.sensor: sharp hits, hot pixels, PRNU, vignetting."""

from __future__ import annotations

import numpy as np

from startrack.detector import Detector
from startrack.psf import PixelGaussian
from startrack.rendering import random_stars, render


def star_field(shape, n_stars, sigma, rng, *, flux_range_e=(2e3, 1e5), background_e=100.0, min_separation=10.0):
    """Noise-free mean electrons (H, W) of random stars on a flat background, and the truth table."""
    stars = random_stars(n_stars, shape, flux_range_e, rng, margin=6.0, min_separation=min_separation)
    det = Detector(shape=shape, read_noise_e=10.0, background_e=background_e)
    mean, truth = render(stars, PixelGaussian(sigma), det, noise=False)
    return mean, truth


def record(mean_e, rng, *, read_noise_e=10.0, offset_adu=100.0):
    """Poisson + Gaussian read noise + offset, rounded to uint16 ADU (gain 1)."""
    f = rng.poisson(np.maximum(mean_e, 0)) + rng.normal(offset_adu, read_noise_e, mean_e.shape)
    return np.clip(np.round(f), 0, 65535).astype(np.uint16)


def tracks(shape, n_hits, rng, *, charge_e=(600.0, 4000.0), max_length_px=6.0):
    """Deposited charge (H, W) of `n_hits` sharp hits: straight tracks of 0 to `max_length_px` px, no blur.

    The charge, `charge_e` (uniform) per px of track and at least that for a single pixel (a minimum-ionising
    particle leaves about 80 e-/um, so 440 e- or more per 5.5 um pixel crossed), is shared over points every
    1/8 px along the track, each to the pixel holding it.
    """
    h, w = shape
    img = np.zeros(shape)
    x0 = rng.uniform(0, w - 1, n_hits)
    y0 = rng.uniform(0, h - 1, n_hits)
    length = rng.uniform(0, max_length_px, n_hits) * (rng.random(n_hits) < 0.7)
    phi = rng.uniform(0, 2 * np.pi, n_hits)
    q = rng.uniform(*charge_e, n_hits) * np.maximum(length, 1.0)
    for i in range(n_hits):  # a few dozen hits
        m = max(1, int(np.ceil(length[i] * 8)))
        t = (np.arange(m) + 0.5) / m
        px = np.floor(x0[i] + t * length[i] * np.cos(phi[i]) + 0.5).astype(int)
        py = np.floor(y0[i] + t * length[i] * np.sin(phi[i]) + 0.5).astype(int)
        ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
        np.add.at(img, (py[ok], px[ok]), q[i] / m)
    return img


def hot_pixels(shape, fraction, rng, *, rate_e=(100.0, 3000.0)):
    """A hot-pixel map (H, W) bool and its extra dark signal per exposure (H, W), e- (log-uniform rates)."""
    hot = rng.random(shape) < fraction
    extra = np.zeros(shape)
    extra[hot] = np.exp(rng.uniform(np.log(rate_e[0]), np.log(rate_e[1]), int(hot.sum())))
    return hot, extra


def prnu_map(shape, rms, rng):
    """Relative pixel response 1 + N(0, rms)."""
    return 1.0 + rng.normal(0.0, rms, shape)


def vignetting(shape, loss):
    """1 - loss (r / r_corner)^2 about the frame centre."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w]
    r2 = (x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2
    return 1.0 - loss * r2 / r2.max()
