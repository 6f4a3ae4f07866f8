"""
Track a turning camera over a sequence
======================================

A star tracker solves its first frame lost in space, then predicts where each
star will be in the next frame from the attitude and the body rate, and only
centroids ROIs there: much faster, and it keeps going through frames a
lost-in-space solve could not do alone. Here a catalogue sequence is rendered
along a constant body rate (stars smeared by the motion during each
exposure), and :class:`startrack.sequence.Tracker` runs over it.
"""

import tempfile

import matplotlib.pyplot as plt
import numpy as np

from startrack.motion import Trajectory
from startrack.sequence import Tracker, read_sequence, render_sequence, track_sequence

work = tempfile.TemporaryDirectory()
trajectory = Trajectory.constant_rate((172.4, 57.6, 303.4), (0.05, -0.1, 0.2))   # deg/s on the camera axes
render_sequence(work.name, trajectory, n_frames=12, fps=4.0, exposure_s=0.1, fov_deg=11.4, shape=(480, 640),
                sigma_psf=0.7, background_e=50.0, aperture_mm=20.0, seed=1)
sequence = read_sequence(work.name)
records, summary = track_sequence(Tracker(11.4), sequence)

for r in records:
    print(f"frame {r['frame']:2d} t {r['t_s']:5.2f} s  {r['mode']:>14s}  {r['n_stars']:3d} stars  "
          f"error {r['err_cross_arcsec']:6.2f} arcsec across, {r['err_roll_arcsec']:7.2f} in roll  "
          f"{r['time_ms']:6.1f} ms")

# %%
# Attitude error against the truth (across the boresight and in roll), and
# the time per frame: the first frame is the lost-in-space solve.
t = np.array([r["t_s"] for r in records])
fig, (ax, bx) = plt.subplots(2, 1, figsize=(6.4, 5), sharex=True)
ax.plot(t, [r["err_cross_arcsec"] for r in records], "o-", label="across the boresight")
ax.plot(t, [r["err_roll_arcsec"] for r in records], "s-", label="roll")
ax.set_ylabel("error, arcsec")
ax.legend(fontsize=8)
bx.semilogy(t, [r["time_ms"] for r in records], "o-", color="tab:green")
bx.set_ylabel("time per frame, ms")
bx.set_xlabel("t, s")
fig.tight_layout()
work.cleanup()
