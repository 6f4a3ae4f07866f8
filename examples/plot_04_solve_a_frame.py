"""
Solve a star-camera frame lost in space
=======================================

Detect and centroid the stars of a frame, identify them in the Yale Bright
Star Catalogue from star patterns alone, and fit the attitude, the focal
length and a radial distortion term. The frame is a real one from the tetra3
project when its files are found beside the repository
(``../shared/data/real``, or ``$STARTRACK_SHARED_DATA``); otherwise a
catalogue field rendered at that frame's published attitude stands in.
The first solve builds the pattern database (a few seconds, once) and caches it.
"""

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from startrack.attitude import predict_catalogue
from startrack.camera import Camera
from startrack.detector import Detector
from startrack.io import read_real_frame
from startrack.pipeline import solve_frame
from startrack.plots import overlay
from startrack.psf import PixelGaussian
from startrack.rendering import render_sky_field

NAME = "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff"
candidates = [Path(os.environ.get("STARTRACK_SHARED_DATA", "")) / NAME,
              Path.cwd().parent / "shared" / "data" / "real" / NAME,          # run from the repository
              Path.cwd().parent.parent / "shared" / "data" / "real" / NAME]   # run from examples/
found = [p for p in candidates if p.is_file()]
if found:
    rf = read_real_frame(found[0])
    frame, epoch, saturation, what = rf.data, rf.epoch, rf.saturation, f"real frame {NAME}"
else:
    shape = (768, 1024)
    det = Detector(shape, read_noise_e=10.0, background_e=100.0, offset_adu=100.0, exposure_s=0.2)
    frame, _, _ = render_sky_field(Camera.from_fov(11.425, shape), (172.369, 57.649, 303.422), PixelGaussian(0.6),
                                   det, 1, aperture_mm=18.4, epoch=2019.57)
    epoch, saturation, what = 2019.57, None, "synthetic sky frame (the real frames are not here)"
print(what, frame.shape, frame.dtype)

# %%
# Solve with the nominal field of view (11.4 deg; +-12 % is tolerated).
res, stars = solve_frame(frame, 11.4, epoch=epoch, saturation=saturation)
print(f"solved: {res.solved}; RA {res.ra_deg:.4f} deg, Dec {res.dec_deg:.4f} deg, roll {res.roll_deg:.3f} deg")
print(f"FOV {res.fov_deg:.4f} deg, {res.n_matches} stars matched, residual {res.rms_arcsec:.2f} arcsec RMS, "
      f"false-match probability {res.p_false:.1e}")

# %%
# The detections and the catalogue stars the solution predicts on the frame.
pred = predict_catalogue(res)
fig = overlay(frame, stars, truth=pred if len(pred) else None,
              title=f"{res.n_matches} matches, RA {res.ra_deg:.3f} Dec {res.dec_deg:.3f} roll {res.roll_deg:.2f}")

# %%
# The residual of each matched star after the fit, in pixels.
m = res.matches
fig, ax = plt.subplots(figsize=(6, 4))
q = ax.quiver(m["x"], m["y"], m["dx_px"], m["dy_px"], angles="xy", scale_units="xy", scale=0.002, color="tab:red")
ax.set_xlim(0, frame.shape[1])
ax.set_ylim(frame.shape[0], 0)
ax.set_aspect("equal")
ax.set_title(f"residuals x 500 (RMS {np.sqrt(np.mean(m['dx_px'] ** 2)):.3f} px in x)")
ax.set_xlabel("x, px")
ax.set_ylabel("y, px")
fig.tight_layout()
