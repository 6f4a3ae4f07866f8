"""ROI quality flags (startrack.acquire): hot pixels, saturation, blends, default saturation levels."""

from __future__ import annotations

import numpy as np

from startrack.acquire import blend_flags, default_saturation, hot_pixel_flags, saturation_flags
from startrack.flags import Flag
from startrack.psf import PixelGaussian


def test_hot_pixel_and_saturation_flags():
    star = 1e4 * PixelGaussian(0.45).stamp([0.3, 0.0], [0.0, -0.4], 3)
    spike = np.zeros((1, 3, 3))
    spike[0, 1, 1] = 800.0
    spike[0, 0, 0] = 12.0
    rois = np.concatenate([star, spike])
    assert hot_pixel_flags(rois).tolist() == [0, 0, int(Flag.HOT_PIXEL)]
    nan_nb = rois.copy()
    nan_nb[0, 1, 2] = np.nan
    assert hot_pixel_flags(nan_nb)[0] == 0
    adu = np.array([[[1, 2], [3, 4095]], [[1, 2], [3, 4094]]])
    assert saturation_flags(adu, 4095).tolist() == [int(Flag.SATURATED), 0]
    assert saturation_flags(adu, None).tolist() == [0, 0]
    out = np.zeros(adu.shape, bool)
    out[0, 1, 1] = True
    assert saturation_flags(adu, 4095, out).tolist() == [0, 0]
    assert default_saturation(np.uint8) == 255 and default_saturation(np.float32) is None


def test_blend_flags():
    x = np.array([10, 12, 30, 50])
    y = np.array([10, 11, 30, 52])
    assert blend_flags(x, y, 5).tolist() == [int(Flag.BLENDED)] * 2 + [0, 0]
    assert blend_flags(x, y, 3).tolist() == [0, 0, 0, 0]
