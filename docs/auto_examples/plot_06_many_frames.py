"""
Process many frames into a folder, resumably
============================================

:func:`startrack.batch.process_batch` (``startrack process FRAMES... --out
DIR`` on the command line) processes each frame on its own and writes one
result file per frame as soon as it is known. A second run on the same
folder skips what is done; a frame that cannot be read is reported and the
rest go on. ``scheduler="dask"`` or ``n_workers=`` run the frames in
parallel with the same results.
"""

import json
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

from startrack.batch import process_batch
from startrack.detector import Detector
from startrack.psf import PixelGaussian
from startrack.rendering import render_field, save_render

work = tempfile.TemporaryDirectory()
folder = Path(work.name)
frames = []
for k, (shape, n) in enumerate([((200, 240), 10), ((200, 240), 25), ((160, 320), 40), ((256, 256), 60)] * 3):
    det = Detector(shape, read_noise_e=10.0, background_e=30.0, offset_adu=100.0)
    frame, truth, settings = render_field(shape, n, PixelGaussian(0.8), det, k, flux_range_e=(3e3, 5e4),
                                          min_separation=9.0)
    save_render(folder / f"frame{k:02d}.png", frame, truth, settings)
    frames.append(folder / f"frame{k:02d}.png")
(folder / "broken.png").write_bytes(b"not a frame")
frames.append(folder / "broken.png")

res = process_batch(frames, folder / "results", sigma_psf=0.8, camera={"fov_deg": 4.0})
print(f"{res.n_run} frames run, {res.n_skipped} skipped, {res.n_failed} failed")
print(res.table["error"][-1])

# %%
# Run it again: every frame that has its result is skipped; the broken one
# is tried again (and fails again).
again = process_batch(frames, folder / "results", sigma_psf=0.8, camera={"fov_deg": 4.0})
print(f"{again.n_run} frames run, {again.n_skipped} skipped, {again.n_failed} failed")

# %%
# Each result file holds what ``startrack process FRAME --json`` writes.
rec = json.loads((folder / "results" / "frame02.process.json").read_text())
print(rec["shape"], rec["n_stars"], sorted(rec["stars"][0])[:8])

t = res.table
ok = t["status"] == "done"
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(t["n_stars"][ok], 1e3 * t["time_s"][ok], "o")
ax.set_xlabel("stars in the frame")
ax.set_ylabel("time per frame, ms")
ax.set_title("one result file per frame; mixed shapes")
fig.tight_layout()
work.cleanup()
