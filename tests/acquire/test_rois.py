"""ROI batches, tracking centres and ROI offsets (startrack.acquire) against pixel-by-pixel references."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.acquire import extract_rois, roi_offsets, tracking_centres
from startrack.errors import ParameterError, ShapeError
from startrack.flags import Flag
from startrack.psf import PixelGaussian


def test_extract_rois_interior_and_edges():
    f = np.arange(12 * 15, dtype=np.uint16).reshape(12, 15)
    x = np.array([7, 0, 14, 3])
    y = np.array([5, 0, 11, 10])
    rois, outside, origin, flags = extract_rois(f, x, y, 5)
    assert rois.shape == (4, 5, 5) and rois.dtype == np.uint16
    assert np.array_equal(rois[0], f[3:8, 5:10])
    assert np.array_equal(origin, np.stack([x - 2, y - 2], 1))
    assert flags.tolist() == [0, int(Flag.EDGE), int(Flag.EDGE), int(Flag.EDGE)]
    for m in range(4):  # brute force: pixel by pixel
        for j in range(5):
            for i in range(5):
                yy, xx = origin[m, 1] + j, origin[m, 0] + i
                inside = 0 <= yy < 12 and 0 <= xx < 15
                assert outside[m, j, i] == (not inside)
                if inside:
                    assert rois[m, j, i] == f[yy, xx]
    r0, o0, org0, f0 = extract_rois(f, [], [], 3)
    assert r0.shape == (0, 3, 3) and f0.shape == (0,)
    with pytest.raises(ParameterError, match="`roi`"):
        extract_rois(f, x, y, 4)


def test_tracking_centres_and_roi_offsets():
    p = np.array([[3.49, 2.5], [3.5, -0.2], [-0.51, 7.0]])
    cx, cy = tracking_centres(p)
    assert cx.tolist() == [3, 4, -1] and cy.tolist() == [3, 0, 7]
    assert roi_offsets([3, 4, 0], [3, 0, 9], p[:, 0], p[:, 1]).tolist() == [0, 0, 2]
    with pytest.raises(ShapeError, match="`predicted`"):
        tracking_centres(np.zeros((2, 3)))
    with pytest.raises(ParameterError, match="`predicted`"):
        tracking_centres([[np.nan, 1.0]])


def test_roi_offsets_grow_with_psf_width_at_low_signal():
    """The wrong-ROI effect (paper Fig. 6d): more offsets for broad, faint spots."""
    rng = np.random.default_rng(11)
    one, two = [], []
    for sg in (0.4, 0.6, 1.0, 1.6):
        n = 4000
        x0 = rng.uniform(-0.5, 0.5, n)
        y0 = rng.uniform(-0.5, 0.5, n)
        patch = rng.poisson(1e3 * PixelGaussian(sg).stamp(x0, y0, 9)) + rng.normal(0, 10, (n, 9, 9))
        k = np.argmax(patch[:, 1:8, 1:8].reshape(n, -1), axis=1)
        off = roi_offsets(k % 7 - 3, k // 7 - 3, x0, y0)
        one.append(np.mean(off == 1))
        two.append(np.mean(off >= 2))
    assert np.all(np.diff(one) > 0)
    # offsets of 2 px appear only for broad spots (sigma ~ 1.4 and up in Fig. 6d)
    assert max(two[:3]) < 0.002 and two[3] > 0.01
