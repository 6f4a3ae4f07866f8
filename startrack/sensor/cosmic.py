"""Cosmic-ray hits: how many, where, how long, how much charge.

The model (stated, simple):

* Count: Poisson with mean ``rate * A * t``; `rate` in hits / cm^2 / s, A =
  H W pitch^2 the sensor area (cm^2), t the exposure (s). Near solar minimum
  in low Earth orbit outside the South Atlantic Anomaly, a few hits / cm^2 / s;
  inside it, hundreds.
* Entry point: uniform over the frame area [-0.5, W - 0.5] x [-0.5, H - 0.5].
* Direction: isotropic particles crossing a plane have cos(theta) with
  density 2 cos(theta) on [0, 1] (theta from the normal), so cos(theta) =
  sqrt(U), U uniform; the azimuth is uniform.
* Track: a straight segment through a sensitive layer of thickness
  `depth_um`; its projected length is ``depth_um tan(theta) / pitch_um`` px
  (capped at the frame diagonal) and its path in silicon ``depth_um /
  cos(theta)`` um.
* Charge: ``path_um * q``, q ~ Moyal(loc=`e_per_um`, scale=`width_e_per_um`)
  (a Landau-like energy-loss distribution: most probable value `e_per_um`,
  about 80 e-/um for a minimum-ionising particle in silicon), deposited
  uniformly along the projected track: the track is sampled at
  ``SAMPLES_PER_PX`` points per px (at least one), each carrying an equal
  share, and each share goes to the pixel that holds it. Shares outside the
  frame are lost. A short track (theta near 0) is a single sharp pixel; the
  charge is not blurred by the optics.
"""

from __future__ import annotations

__all__ = ["CosmicHits", "draw_cosmic_hits", "SAMPLES_PER_PX", "expected_hits"]

from dataclasses import dataclass

import numpy as np

#: samples per px of projected track length
SAMPLES_PER_PX = 8


def expected_hits(rate_cm2_s: float, shape, pitch_um: float, exposure_s: float) -> float:
    """Mean number of hits in one exposure: rate * H W (pitch in cm)^2 * exposure."""
    h, w = shape
    return float(rate_cm2_s * h * w * (pitch_um * 1e-4) ** 2 * exposure_s)


@dataclass(frozen=True)
class CosmicHits:
    """The hits of one frame: per-hit arrays (m,) and the deposited-charge image as flat indices and charges."""

    x: np.ndarray
    y: np.ndarray
    x_end: np.ndarray
    y_end: np.ndarray
    charge_e: np.ndarray
    cos_theta: np.ndarray
    n_pixels: np.ndarray
    charge_frame_e: np.ndarray
    pixel_index: np.ndarray
    pixel_charge_e: np.ndarray

    def image(self, shape) -> np.ndarray:
        """Deposited charge (H, W), e-."""
        h, w = shape
        return np.bincount(self.pixel_index, weights=self.pixel_charge_e, minlength=h * w).reshape(h, w)


def draw_cosmic_hits(rate_cm2_s, shape, pitch_um, exposure_s, rng, *, depth_um=10.0, e_per_um=80.0,
                     width_e_per_um=8.0) -> CosmicHits:
    """Draw the cosmic-ray hits of one exposure (module docstring); `rng` a numpy Generator."""
    from scipy.stats import moyal

    h, w = shape
    m = int(rng.poisson(expected_hits(rate_cm2_s, shape, pitch_um, exposure_s)))
    x = rng.uniform(-0.5, w - 0.5, m)
    y = rng.uniform(-0.5, h - 0.5, m)
    cos_t = np.sqrt(rng.random(m))
    cos_t = np.maximum(cos_t, 1e-12)
    phi = rng.uniform(0.0, 2 * np.pi, m)
    q = moyal.rvs(loc=e_per_um, scale=width_e_per_um, size=m, random_state=rng) if m else np.zeros(0)
    path_um = depth_um / cos_t
    charge = np.maximum(path_um * q, 0.0)
    length = np.minimum(depth_um * np.sqrt(1.0 - cos_t**2) / cos_t / pitch_um, float(np.hypot(h, w)))
    x1 = x + length * np.cos(phi)
    y1 = y + length * np.sin(phi)
    ns = np.maximum(np.ceil(length * SAMPLES_PER_PX).astype(np.int64), 1)
    hit = np.repeat(np.arange(m), ns)
    start = np.concatenate([[0], np.cumsum(ns)[:-1]]) if m else np.zeros(0, np.int64)
    j = np.arange(int(ns.sum())) - np.repeat(start, ns)
    t = (j + 0.5) / ns[hit]
    px = np.floor(x[hit] + t * (x1 - x)[hit] + 0.5).astype(np.int64)
    py = np.floor(y[hit] + t * (y1 - y)[hit] + 0.5).astype(np.int64)
    share = charge[hit] / ns[hit]
    inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    flat = py[inside] * w + px[inside]
    # merge the shares per (hit, pixel)
    key = hit[inside] * (h * w) + flat
    uk, inv = np.unique(key, return_inverse=True)
    pc = np.bincount(inv, weights=share[inside], minlength=len(uk))
    uhit = uk // (h * w)
    npix = np.bincount(uhit, minlength=m).astype(np.int64)
    qframe = np.bincount(uhit, weights=pc, minlength=m)
    return CosmicHits(x, y, x1, y1, charge, cos_t, npix, qframe, (uk % (h * w)).astype(np.int64), pc)
