"""The tests' own simple peak search, independent of startrack.acquire."""

from __future__ import annotations

import numpy as np


def bright_peaks(img, threshold, half=3):
    """Bright local maxima of a frame and their (2 half + 1)^2 centres of gravity above the median, (n, 2) (x, y).

    The tests' own simple peak search, independent of startrack.acquire.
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
