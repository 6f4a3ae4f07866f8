"""Streaked test frames: the time average of pixel-integrated Gaussian stamps along each star's path."""

from __future__ import annotations

__all__ = ["add_streaks", "streak_frame"]

import math

import numpy as np

from startrack.psf import PixelGaussian, smear_nodes


def add_streaks(image, xy, flux, smear, sigma):
    """Add streaks of total `flux` e- centred (mid-exposure) on `xy` (n, 2) with vector `smear` (dx, dy) to `image`.

    Light falling outside the frame is lost (a streak leaving the frame is cut, not shortened).
    """
    xy = np.atleast_2d(np.asarray(xy, float))
    flux = np.broadcast_to(np.asarray(flux, float), (len(xy),))
    dx, dy = (float(v) for v in smear)
    u, w = smear_nodes(math.hypot(dx, dy))
    half = math.ceil(max(abs(dx), abs(dy)) / 2 + 5 * sigma) + 1
    k = 2 * half + 1
    cx = np.floor(xy[:, 0] + 0.5).astype(int)
    cy = np.floor(xy[:, 1] + 0.5).astype(int)
    ox = (xy[:, 0] - cx)[:, None] + u[None, :] * dx
    oy = (xy[:, 1] - cy)[:, None] + u[None, :] * dy
    st = PixelGaussian(sigma).stamp(ox.ravel(), oy.ravel(), k).reshape(len(xy), len(u), k, k)
    stamps = np.einsum("m,nmji->nji", w, st) * flux[:, None, None]
    offs = np.arange(-half, half + 1)
    rows = cy[:, None, None] + offs[None, :, None] + 0 * offs[None, None, :]
    cols = cx[:, None, None] + offs[None, None, :] + 0 * offs[None, :, None]
    h, wd = image.shape
    ok = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < wd)
    np.add.at(image, (rows[ok], cols[ok]), stamps[ok])
    return image


def streak_frame(shape, xy, flux, smear, sigma, *, background_e=100.0, read_noise_e=5.0, rng=None):
    """A noisy frame in e- (Poisson signal and background, Gaussian read noise) with the streaks of `xy`."""
    rng = np.random.default_rng(rng)
    mean = np.full(shape, float(background_e))
    if len(np.atleast_2d(xy)) and np.size(xy):
        add_streaks(mean, xy, flux, smear, sigma)
    return rng.poisson(mean).astype(np.float64) + rng.normal(0.0, read_noise_e, shape)
