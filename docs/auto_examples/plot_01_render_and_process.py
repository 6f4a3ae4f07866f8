"""
Render a frame and find its stars
=================================

Render a star field with exact ground truth, process it with the default
pipeline (background, maximum search, 3x3 ROIs, the LUT-corrected centre of
gravity) and compare every star with the truth.
"""

import matplotlib.pyplot as plt
import numpy as np

from startrack.camera import Camera
from startrack.detector import Detector
from startrack.pipeline import accuracy, process_frame
from startrack.plots import overlay
from startrack.psf import PixelGaussian
from startrack.rendering import random_stars, render

# %%
# A 256 x 256 detector with 10 e- read noise and 50 e- of sky background, and
# 40 stars of 1e3 to 1e5 electrons, at least 8 px apart. ``render`` returns
# the uint16 frame in ADU and the truth table (exact positions and fluxes).
det = Detector((256, 256), read_noise_e=10.0, background_e=50.0, offset_adu=100.0)
truth_in = random_stars(40, det.shape, (1e3, 1e5), rng=1, min_separation=8.0)
frame, truth = render(truth_in, PixelGaussian(0.7), det, rng=2)
print(frame.dtype, frame.shape, len(truth), "stars")

# %%
# Process it. With a camera, each star also gets its angles from the optical
# axis and a unit vector; with a truth table, its position error.
camera = Camera.from_fov(2.0, frame.shape)
stars = process_frame(frame, sigma_psf=0.7, estimator="cog_lut", roi=3, camera=camera, truth=truth)
acc = accuracy(stars)
print(f"{len(stars)} detections, completeness {acc['completeness']:.3f}, "
      f"RMS error x {acc['rms_x']:.4f} px, y {acc['rms_y']:.4f} px")

# %%
# The frame with the detections (and the truth) drawn over it.
fig = overlay(frame, stars, truth=truth, title="cog_lut 3x3 on a rendered field")

# %%
# The position error of each star against its flux: the error falls as
# 1/sqrt(flux) until the read noise no longer matters.
ok = np.isfinite(stars["err_x"])
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.loglog(stars["flux_e"][ok], np.hypot(stars["err_x"][ok], stars["err_y"][ok]), "o", ms=4)
ax.set_xlabel("flux, e-")
ax.set_ylabel("position error, px")
ax.set_title("error against flux")
fig.tight_layout()
