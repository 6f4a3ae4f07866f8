"""process_frame on frames of every integer and float dtype: the stars of the float64 frame of the same values."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.detector import Detector
from startrack.errors import FrameError
from startrack.pipeline import process_frame
from startrack.psf import PixelGaussian
from startrack.rendering import random_stars, render

SHAPE = (96, 96)
SIGMA = 0.7


@pytest.fixture(scope="module")
def field():
    """A 16-bit frame (offset 100 ADU, background 50 e-, read noise 5 e-) with 8 isolated stars, and its truth."""
    rng = np.random.default_rng(12)
    stars = random_stars(8, SHAPE, (3e3, 5e3), rng, margin=8, min_separation=14)
    det = Detector(SHAPE, read_noise_e=5.0, background_e=50.0, offset_adu=100.0)
    return render(stars, PixelGaussian(SIGMA), det, rng=rng)


def _as(dtype, u16):
    """The frame as `dtype`, mapped linearly into the dtype's range (the same values for the float64 reference)."""
    u = u16.astype(np.int64)
    if dtype in ("uint8", "int8"):
        v = np.clip(np.round((u - 100) / 8.0) + 10, 0, 255)  # noise ~1 ADU, peaks < 255
        return (v - 128 if dtype == "int8" else v).astype(dtype)
    if dtype == "int16":
        # background near -15000, peaks near +28000: differences overflow int16 (the step is 34 ADU)
        return (u * 34 - 20000).astype(np.int16)
    return u16.astype(dtype)


DTYPES = ["uint8", "uint16", "uint32", "uint64", "int8", "int16", "int32", "int64", "float16", "float32", "float64"]


@pytest.mark.parametrize("background", ["global", "local"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_every_dtype_finds_the_stars_of_the_float64_frame(field, dtype, background):
    frame, truth = field
    f = _as(dtype, frame)
    assert f.dtype == np.dtype(dtype)
    if dtype == "int16":
        assert f.min() < -15000 and f.max() > 15000  # the case that overflowed
    kw = dict(sigma_psf=SIGMA, background=background)
    if background == "local":
        kw["background_options"] = {"block_size": 32}
    ref = process_frame(f.astype(np.float64), **kw)
    got = process_frame(f, **kw)
    assert len(got) == len(ref) == len(truth)
    # the same stars, sorted the same way, at the same positions
    np.testing.assert_array_equal(got["roi_x"], ref["roi_x"])
    np.testing.assert_array_equal(got["roi_y"], ref["roi_y"])
    # the background sees whole numbers in both, so it is the same estimate: the same positions to rounding
    np.testing.assert_allclose(got["x"], ref["x"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got["y"], ref["y"], rtol=0, atol=1e-9)
    assert got.meta["noise_adu"] == pytest.approx(ref.meta["noise_adu"], rel=1e-12)
    np.testing.assert_array_equal(got["flags"], ref["flags"])
    # and they are the true stars (independent reference: the render's truth)
    d = np.hypot(got["x"][:, None] - truth["x"][None, :], got["y"][:, None] - truth["y"][None, :])
    assert np.all(d.min(axis=1) < 0.15), d.min(axis=1)


def test_int16_with_extreme_pixels_gives_a_background_not_an_overflow():
    f = np.full((64, 64), -20000, np.int16)
    f += np.random.default_rng(0).integers(0, 20, f.shape).astype(np.int16)
    f[10, 10] = 20000
    f[40, 50] = 20000
    t = process_frame(f, sigma_psf=SIGMA)
    assert abs(t.meta["background_adu"] - (-20000 + 9.5)) < 1.5
    assert sorted(zip(t["roi_x"].tolist(), t["roi_y"].tolist())) == [(10, 10), (50, 40)]


@pytest.mark.parametrize("dtype", ["int64", "uint64"])
def test_64_bit_frames_spanning_the_whole_range(dtype):
    info = np.iinfo(dtype)
    f = np.random.default_rng(1).integers(info.min, info.max, (48, 48), dtype=dtype, endpoint=True)
    t = process_frame(f, sigma_psf=SIGMA)  # noise: a result (no star is 5 sigma above uniform noise), no overflow
    assert np.isfinite(t.meta["noise_adu"]) and t.meta["noise_adu"] > 0


def test_bool_frame_is_refused_naming_the_dtype():
    f = np.zeros((32, 32), bool)
    f[10, 10] = True
    with pytest.raises(FrameError, match=r"dtype bool.*mask=.*astype\(np.uint8\)"):
        process_frame(f, sigma_psf=SIGMA)
    img = np.random.default_rng(2).poisson(20.0, f.shape).astype(np.uint8) + f.astype(np.uint8) * 200
    t = process_frame(img, sigma_psf=SIGMA)  # the explicit conversion of a 0/1 image works
    assert (10, 10) in set(zip(t["roi_x"].tolist(), t["roi_y"].tolist()))


@pytest.mark.parametrize("shape", [(0, 64), (64, 0), (0, 0)])
def test_frame_without_pixels_gives_an_empty_table(shape):
    t = process_frame(np.zeros(shape, np.uint16), sigma_psf=SIGMA)
    assert len(t) == 0 and t.meta["shape"] == shape
    assert np.isnan(t.meta["background_adu"]) and np.isnan(t.meta["noise_e"])


# -- property: any integer frame gives a finite background, the same as its float64 copy -----------------------
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from startrack.acquire import global_background, local_background  # noqa: E402

INT_DTYPES = [np.int8, np.uint8, np.int16, np.uint16, np.int32, np.uint32, np.int64, np.uint64]


@st.composite
def integer_frames(draw):
    dtype = np.dtype(draw(st.sampled_from(INT_DTYPES)))
    info = np.iinfo(dtype)
    # values anywhere in the dtype's range, within 2^53 so that the float64 copy is exact
    lo = draw(st.integers(max(info.min, -(2**53)), min(info.max, 2**53)))
    span = draw(st.integers(0, min(info.max, 2**53) - lo))
    shape = draw(st.tuples(st.integers(1, 40), st.integers(2, 40)))
    elements = st.integers(lo, lo + span)
    return draw(hnp.arrays(dtype, shape, elements=elements))


@settings(max_examples=60, deadline=None)
@given(integer_frames())
def test_integer_frames_of_any_range_give_the_background_of_their_float64_copy(frame):
    a = global_background(frame)
    b = global_background(frame.astype(np.float64))
    assert np.isfinite(a.level) and np.isfinite(a.noise) and a.noise >= 0
    assert int(frame.min()) - 1 <= a.level <= int(frame.max()) + 1
    assert a.level == pytest.approx(b.level, rel=1e-12, abs=1e-9)
    assert a.noise == pytest.approx(b.noise, rel=1e-9, abs=1e-9)
    if min(frame.shape) >= 8:
        loc = local_background(frame, block_size=8, step=1)
        assert np.isfinite(loc.noise)
