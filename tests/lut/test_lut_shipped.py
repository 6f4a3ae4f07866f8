"""Shipped LUT families, find_lut and load_lut of shipped names."""

from __future__ import annotations

import os

import numpy as np
import pytest

from startrack.centroid import cog
from startrack.errors import CalibrationError
from startrack.lut import CALIB_DIR, find_lut, load_lut, load_lut_family, model_lut, shipped_luts
from startrack.lut.shipped import clear_caches
from startrack.psf import PixelGaussian


def test_shipped_luts_equal_model_and_are_small():
    names = shipped_luts()
    assert {"cog_roi3", "cog_roi5", "cog_roi7"} <= set(names)
    size = sum(os.path.getsize(CALIB_DIR / f"{n}{ext}") for n in names for ext in (".npz", ".json"))
    assert size < 2e6
    for k in (3, 5, 7):
        fam = load_lut_family(f"cog_roi{k}")
        assert fam.roi == k and fam.sigma[0] == pytest.approx(0.45) and fam.sigma[-1] == pytest.approx(1.5)
        for s in fam.sigma[::5]:
            ref = model_lut("cog", PixelGaussian(float(s)), k)
            np.testing.assert_array_equal(fam.lut(float(s)).measured, ref.measured)
            np.testing.assert_array_equal(fam.lut(float(s)).true, ref.true)


def test_find_lut_uses_shipped_then_model():
    clear_caches()
    a = find_lut("cog", PixelGaussian(0.6), 3)
    assert a.meta.get("family") == "cog_roi3"
    b = find_lut("cog", PixelGaussian(0.62), 3)  # off the 0.05 grid: computed
    assert b.meta.get("family") is None and b.method == "model"
    np.testing.assert_array_equal(b.measured, model_lut("cog", PixelGaussian(0.62), 3).measured)
    assert find_lut("cog", PixelGaussian(0.6), 3) is a  # cached


def test_load_family_member_needs_sigma():
    lut = load_lut("cog_roi5", sigma_psf=0.85)
    assert lut.roi == 5 and lut.psf["sigma"] == 0.85
    with pytest.raises(CalibrationError, match="`sigma_psf`"):
        load_lut("cog_roi5")
    with pytest.raises(CalibrationError, match="not on the grid"):
        load_lut("cog_roi5", sigma_psf=0.86)


def test_find_lut_takes_an_estimator_callable():
    # a callable is never matched to a shipped file (only names are); it gets the model LUT, cached
    a = find_lut(cog, PixelGaussian(0.6), 3)
    assert a.estimator == "cog" and a.meta.get("family") is None and a.method == "model"
    np.testing.assert_array_equal(a.measured, find_lut("cog", PixelGaussian(0.6), 3).measured)
    assert find_lut(cog, PixelGaussian(0.6), 3) is a

    class Unhashable:
        name = "cog_copy"
        __hash__ = None

        def __call__(self, rois, mask=None):
            return cog(rois)

    b = find_lut(Unhashable(), PixelGaussian(0.6), 3)  # works, not cached
    assert b.estimator == "cog_copy" and find_lut(Unhashable(), PixelGaussian(0.6), 3) is not b
    np.testing.assert_array_equal(b.measured, a.measured)
