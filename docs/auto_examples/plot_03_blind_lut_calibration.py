"""
Calibrate a lookup table from star fields alone
===============================================

The centre of gravity of a small ROI is pulled towards the pixel centre; a
lookup table (LUT) maps its biased offsets back to true ones (paper Eqs.
27-28). A model LUT needs the right PSF; a *blind* LUT needs no model and no
truth: star positions are uniform within a pixel, so the raw offsets of many
stars, sorted, trace the table. Here the optics are 20% wider than we
assume (sigma_psf 0.72 px rendered, 0.6 assumed).
"""

import matplotlib.pyplot as plt
import numpy as np

from startrack.detector import Detector
from startrack.lut import model_lut
from startrack.pipeline import accuracy, blind_lut_from_frames, process_frame
from startrack.psf import PixelGaussian
from startrack.rendering import render_field

det = Detector((384, 384), read_noise_e=10.0, offset_adu=100.0)
frames, truths = [], []
for seed in range(5):
    frame, truth, _ = render_field(det.shape, 150, PixelGaussian(0.72), det, seed, flux_range_e=(1.5e4, 3e4),
                                   min_separation=8.0)
    frames.append(frame)
    truths.append(truth)

# %%
# The blind LUT from the first four frames (no truth used), checked on the
# fifth: the sub-pixel phases of the corrected positions should be uniform.
blind, report = blind_lut_from_frames(frames[:4], estimator="cog", roi=3, sigma_psf=0.6, rng=1)
print(f"blind LUT from {blind.n_samples} offsets")

rows = []
for label, kw in (("plain CoG", dict(estimator="cog")),
                  ("model LUT for the assumed 0.6", dict(estimator="cog_lut", sigma_psf=0.6)),
                  ("blind LUT", dict(estimator="cog_lut", lut=blind)),
                  ("model LUT for the true 0.72", dict(estimator="cog_lut", sigma_psf=0.72))):
    kw.setdefault("sigma_psf", 0.6)
    acc = accuracy(process_frame(frames[4], roi=3, truth=truths[4], **kw))
    rows.append((label, acc["rms_x"]))
    print(f"{label:32s} RMS x {acc['rms_x']:.4f} px")

# %%
# The tables: biased offset in, true offset out. The blind one follows the
# model of the true PSF, not the one we assumed.
z = np.linspace(-0.45, 0.45, 181)
fig, (ax, bx) = plt.subplots(1, 2, figsize=(9, 3.6))
for label, lut in (("model, sigma 0.6 (assumed)", model_lut("cog", PixelGaussian(0.6), 3)),
                   ("model, sigma 0.72 (true)", model_lut("cog", PixelGaussian(0.72), 3)),
                   ("blind, from the frames", blind)):
    ax.plot(z, lut.apply(z) - z, label=label)
ax.set_xlabel("raw CoG offset, px")
ax.set_ylabel("correction, px")
ax.legend(fontsize=8)
bx.barh([r[0] for r in rows][::-1], [r[1] for r in rows][::-1], color="tab:blue")
bx.set_xlabel("RMS x error on a held-out frame, px")
fig.tight_layout()
