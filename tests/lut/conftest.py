"""Fixtures of the LUT tests: acquisition offsets and the model LUT for sigma_psf 0.6, 3x3 (built once, cached)."""

from __future__ import annotations

import pytest
from lut_util import acq06_offsets, model06_lut


@pytest.fixture(scope="module")
def acq06():
    # read-only arrays: a test that changes them works on a copy
    return acq06_offsets()


@pytest.fixture(scope="module")
def model06():
    return model06_lut()
