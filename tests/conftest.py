"""Shared fixtures: paths to the real frames in ../shared/data/real."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_real_dir() -> Path:
    """Folder of the real frames: $STARTRACK_SHARED_DATA, or ../shared/data/real beside the repo."""
    env = os.environ.get("STARTRACK_SHARED_DATA")
    if env:
        return Path(env)
    return REPO.parent / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def real_dir() -> Path:
    d = shared_real_dir()
    if not (d / "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff").exists():
        pytest.skip(f"real frames not found in {d} (set STARTRACK_SHARED_DATA or place ../shared beside the repo)")
    return d


def bright_peaks(img, threshold, half=3):
    """Bright local maxima of a frame and their (2 half + 1)^2 centres of gravity above the median, (n, 2) (x, y).

    The tests' own simple peak search, independent of startrack.detect.
    """
    import cv2

    d = img.astype(float) - np.median(img)
    mx = cv2.dilate(d, np.ones((2 * half + 1, 2 * half + 1)))
    ys, xs = np.nonzero((d == mx) & (d > threshold))
    keep = (xs >= half) & (xs < img.shape[1] - half) & (ys >= half) & (ys < img.shape[0] - half)
    g = np.arange(-half, half + 1)
    out = []
    for x, y in zip(xs[keep], ys[keep]):  # a few dozen peaks
        r = np.clip(d[y - half:y + half + 1, x - half:x + half + 1], 0, None)
        out.append((x + (r.sum(0) * g).sum() / r.sum(), y + (r.sum(1) * g).sum() / r.sum()))
    return np.array(out)
