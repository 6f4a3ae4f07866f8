"""Shared helpers of the LUT tests: ROI-level acquisition offsets, the model LUT for sigma_psf 0.6, 3x3.

tests/lut/conftest.py wraps them in module-scoped fixtures.
"""

from __future__ import annotations

import functools

import numpy as np

from startrack.centroid import cog
from startrack.lut import model_lut
from startrack.psf import PixelGaussian

PSF06 = PixelGaussian(0.6)

def acquisition_offsets(n, psf, k, n_photons, *, read_noise_e=10.0, rng=0):
    """ROI-level acquisition: star uniform in a pixel, ROI on the noisy maximum of a (k+4)^2 patch.

    The acquisition scenario of ``docs/paper_notes.md`` ("Conventions").

    Returns the raw CoG offsets from the ROI centre and the true offsets
    from the same centre, both (n, 2).
    """
    g = np.random.default_rng(rng)
    p = k + 4
    x0, y0 = g.uniform(-0.5, 0.5, n), g.uniform(-0.5, 0.5, n)
    mean = n_photons * psf.stamp(x0, y0, p)
    img = g.poisson(mean) + g.normal(0.0, read_noise_e, mean.shape)
    r, c = np.divmod(img.reshape(n, -1).argmax(axis=1), p)
    h = k // 2
    r, c = np.clip(r, h, p - 1 - h), np.clip(c, h, p - 1 - h)
    d = np.arange(-h, h + 1)
    rois = img[np.arange(n)[:, None, None], r[:, None, None] + d[None, :, None], c[:, None, None] + d[None, None, :]]
    cx, cy = c - p // 2, r - p // 2
    return cog(rois), np.stack([x0 - cx, y0 - cy], axis=1)


def rms(a):
    """Root mean square of all values."""
    return float(np.sqrt(np.mean(np.square(a))))


@functools.cache
def model06_lut():
    """The model LUT of the CoG for a PixelGaussian of sigma 0.6 px, 3x3 ROI (built once)."""
    return model_lut("cog", PSF06, 3)


@functools.cache
def acq06_offsets():
    """4000 stars (20 frames x 200 stars), Np = 2e4, sigma 0.6, 3x3: (raw CoG offsets, true offsets), built once.

    Both arrays are read-only (shared by every test module).
    """
    meas, true = acquisition_offsets(4000, PSF06, 3, 2e4, rng=11)
    meas.setflags(write=False)
    true.setflags(write=False)
    return meas, true
