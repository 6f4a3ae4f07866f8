"""Helpers shared by the centroid tests: noisy ROIs of the paper's model."""

from __future__ import annotations

import numpy as np

from startrack.psf import PixelGaussian


def tracking_rois(n, n_photons, sigma_psf, k, read_noise_e=10.0, rng=0):
    """Tracking case: centres uniform in [-1/2, 1/2], Poisson + Gaussian pixel noise.

    The paper's noise model (``docs/paper_notes.md``, "Conventions").

    Returns (rois (n, k, k) float64, x0 (n,), y0 (n,)).
    """
    rng = np.random.default_rng(rng)
    x0 = rng.uniform(-0.5, 0.5, n)
    y0 = rng.uniform(-0.5, 0.5, n)
    mean = n_photons * PixelGaussian(sigma_psf).stamp(x0, y0, k)
    rois = rng.poisson(mean) + rng.normal(0.0, read_noise_e, mean.shape)
    return rois, x0, y0


def clean_grid(sigma_psf, k, n_side=9, scale=1e4, half=0.5):
    """Noise-free spots on a grid of sub-pixel centres in [-half, half]^2."""
    g = np.linspace(-half, half, n_side)
    X, Y = np.meshgrid(g, g)
    X, Y = X.ravel(), Y.ravel()
    return scale * PixelGaussian(sigma_psf).stamp(X, Y, k), X, Y
