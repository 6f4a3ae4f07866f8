"""Frames for the batch tests, and a slow job to interrupt a batch at a known point."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from startrack.batch import ProcessJob, run_batch
from startrack.detector import Detector
from startrack.psf import PixelGaussian
from startrack.rendering import render_field, save_render

#: the settings every batch test processes with
SETTINGS = {"sigma_psf": 0.7, "estimator": "cog_lut", "roi": 3}
#: frame shapes of a mixed batch (H, W)
SHAPES = [(120, 160), (120, 160), (96, 200), (150, 110), (120, 160), (80, 80)]

#: keys of a result that hold wall-clock times (the only ones that may differ between two runs)
TIMING_KEYS = ("timings_ms", "time_s")


def make_frames(folder: Path, shapes=SHAPES, *, seed: int = 0) -> list:
    """Render one small star field per shape into `folder`; return the frame paths."""
    paths = []
    for k, shape in enumerate(shapes):
        det = Detector(shape, read_noise_e=10.0, offset_adu=100.0)
        frame, truth, settings = render_field(shape, 6, PixelGaussian(0.7), det, seed + k, flux_range_e=(5e3, 3e4),
                                              min_separation=12.0)
        p = folder / f"f{k:02d}.png"
        save_render(p, frame, truth, settings)
        paths.append(p)
    return paths


def strip_times(rec):
    """`rec` without its wall-clock entries (at any depth)."""
    if isinstance(rec, dict):
        return {k: strip_times(v) for k, v in rec.items() if k not in TIMING_KEYS}
    if isinstance(rec, list):
        return [strip_times(v) for v in rec]
    return rec


def read_results(folder: Path, kind: str = "process") -> dict:
    """{name: result without times} of every result file in `folder`."""
    return {p.name[: -len(f".{kind}.json")]: strip_times(json.loads(p.read_text()))
            for p in sorted(folder.glob(f"*.{kind}.json"))}


@dataclass(frozen=True)
class SlowJob:
    """A :class:`ProcessJob` that sleeps `delay_s` before each frame (same settings, so the same folder)."""

    delay_s: float = 0.3
    inner: ProcessJob = field(default_factory=lambda: ProcessJob(settings=SETTINGS))
    kind = "process"

    def config(self):
        return self.inner.config()

    def prepare(self):
        self.inner.prepare()

    def summary(self, rec):
        return self.inner.summary(rec)

    def __call__(self, path):
        time.sleep(self.delay_s)
        return self.inner(path)


@dataclass(frozen=True)
class InterruptingJob:
    """A :class:`ProcessJob` that raises KeyboardInterrupt on the frame named `stop_at`."""

    stop_at: str
    inner: ProcessJob = field(default_factory=lambda: ProcessJob(settings=SETTINGS))
    kind = "process"

    def config(self):
        return self.inner.config()

    def prepare(self):
        pass

    def summary(self, rec):
        return self.inner.summary(rec)

    def __call__(self, path):
        if Path(path).stem == self.stop_at:
            raise KeyboardInterrupt
        return self.inner(path)


if __name__ == "__main__":  # python batch_util.py [--dask] OUT FRAME...: a slow batch, to be killed or interrupted
    args = sys.argv[1:]
    dask = args[0] == "--dask"
    args = args[1:] if dask else args
    try:
        run_batch(args[1:], args[0], SlowJob(), **({"scheduler": "dask", "n_workers": 2} if dask else {}))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
