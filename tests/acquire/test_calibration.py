"""Master darks and flats from stacks, defect maps, frame correction, and their bad input."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.acquire.calibration import (
    MasterDark,
    MasterFlat,
    calibrate_frame,
    calibration_inputs,
    combine_stack,
    hot_pixel_map,
    master_dark,
    master_flat,
)
from startrack.errors import CalibrationError, ParameterError, ShapeError

SHAPE = (96, 128)


def _darks(rng, n=9, noise=5.0, hot_fraction=2e-3, telegraph=((10, 20),)):
    """Dark frames, gain 1: offset 100 + DSNU (sigma 1) + hot pixels (60..600 e-, with their shot noise) + read
    noise + telegraphic pixels 300 e- higher in 4 of n frames."""
    offset = 100 + rng.normal(0, 1.0, SHAPE)
    hot_e = np.zeros(SHAPE)
    hot = rng.random(SHAPE) < hot_fraction
    for y, x in telegraph:
        hot[y, x] = False
    hot_e[hot] = rng.uniform(60, 600, int(hot.sum()))
    frames = []
    for i in range(n):
        f = offset + rng.poisson(hot_e) + rng.normal(0, noise, SHAPE)
        for y, x in telegraph:
            f[y, x] += rng.poisson(300) if i % 2 == 0 and i < 8 else 0
        frames.append(np.clip(np.round(f), 0, 65535).astype(np.uint16))
    return frames, offset + hot_e, hot_e


def test_clipped_mean_rejects_a_hit_and_keeps_the_mean():
    rng = np.random.default_rng(1)
    truth = rng.uniform(50, 150, SHAPE)
    stack = np.stack([truth + rng.normal(0, 4.0, SHAPE) for _ in range(7)]).astype(np.float32)
    stack[2, 30, 40] += 5000.0
    out, info = combine_stack(stack)
    err = out - truth
    # the clipped mean of 7 values has nearly the mean's error 4 / sqrt(7) = 1.51 (the median's would be ~1.9)
    assert abs(err.std() - 4 / np.sqrt(7)) < 0.12
    assert abs(err[30, 40]) < 4 * 4 / np.sqrt(6)
    assert info["n_frames"] == 7 and 0 < info["rejected_fraction"] < 0.01
    mean, _ = combine_stack(stack, "mean")
    np.testing.assert_allclose(mean, stack.mean(axis=0), rtol=1e-6)
    med, _ = combine_stack(list(stack), "median")
    np.testing.assert_allclose(med, np.median(stack, axis=0), rtol=1e-6)


def test_master_dark_finds_noisy_hot_and_telegraphic_pixels_not_a_hit():
    rng = np.random.default_rng(2)
    frames, level, hot_e = _darks(rng)
    frames[4][50, 60] = 60000  # a cosmic-ray hit in one dark
    md = master_dark(frames)
    assert isinstance(md, MasterDark) and md.n_frames == 9
    assert md.level.dtype == np.float32
    good = hot_e == 0
    good[10, 20] = False
    # the master follows the level within the clipped mean's error (5 / sqrt(9) plus rounding)
    assert np.std(md.level[good] - level[good]) < 2.0
    # hot: noise sqrt(25 + d) above f x 5 with f = max(2, sqrt(chi2.isf(1e-6, 8) / 8)), i.e. d > (5 f)^2 - 25;
    # pixels near the limit may go either way (9 frames estimate a standard deviation to about 25 %)
    from scipy.stats import chi2

    f = max(2.0, np.sqrt(chi2.isf(1e-6, 8) / 8))
    limit = (f * 5.0) ** 2 - 25
    assert md.info["noise_factor"] == pytest.approx(f)
    assert md.defects[hot_e > 3 * limit].all()
    assert not md.defects[(hot_e > 0) & (hot_e < 0.3 * limit)].any()
    assert md.defects[10, 20]
    assert not md.defects[50, 60]
    assert abs(md.level[50, 60] - level[50, 60]) < 6
    assert not md.defects[good].any()
    assert md.info["n_telegraphic"] == 1


def test_a_master_dark_with_one_sided_dsnu_is_not_all_defects():
    rng = np.random.default_rng(6)
    dark_e = np.maximum(rng.normal(0, 50.0, SHAPE), 0)  # dark-signal non-uniformity clipped at zero
    frames = [np.round(100 + rng.poisson(dark_e) + rng.normal(0, 10.0, SHAPE)).astype(np.uint16) for _ in range(12)]
    md = master_dark(frames)
    # the noisiest pixels (dark 150 to 200 e-: noise 1.6 to 1.7 x the read noise) stay mostly below the limit
    # of 2.1 x (a subtracted DSNU costs no more than that); masking on the level would take half the frame
    assert md.defects.mean() < 1e-3
    assert np.std(md.level - 100 - dark_e) < 10.0 / np.sqrt(12) * 1.5


def test_hot_pixel_map_of_a_master_finds_the_bright_hot_pixels():
    rng = np.random.default_rng(3)
    frames, level, hot_e = _darks(rng, telegraph=())
    md = master_dark(frames)
    # a single master: level above the median by 5 robust sigmas of the map (DSNU 1 and noise 5 / 3: about 2)
    found = hot_pixel_map(md.level)
    assert found[hot_e > 20].all() and not found[hot_e == 0].any()
    np.testing.assert_array_equal(hot_pixel_map(md), found)


def test_master_flat_recovers_the_response_and_masks_dead_pixels():
    rng = np.random.default_rng(4)
    frames, level, _ = _darks(rng, hot_fraction=0, telegraph=())
    md = master_dark(frames)
    resp = (1 + rng.normal(0, 0.02, SHAPE)) * (1 - 0.3 * np.linspace(0, 1, SHAPE[1]) ** 2)
    resp[:, 7] = 0.2  # a low-response column
    resp[40, 41] = 0.0  # a dead pixel
    flats = [np.clip(rng.poisson(level + 20000 * s * resp), 0, 65535).astype(np.uint16) for s in (1, 0.8, 1.2, 1, 0.9)]
    mf = master_flat(flats, dark=md)
    assert isinstance(mf, MasterFlat) and mf.n_frames == 5
    assert mf.defects[:, 7].all() and mf.defects[40, 41] and mf.defects.sum() == SHAPE[0] + 1
    assert np.all(mf.response[mf.defects] == 1) and np.all(mf.response > 0)
    good = ~mf.defects
    ref = resp / np.median(resp[good])
    # Poisson error of 5 frames of ~20000 e-: 1 / sqrt(1e5) = 0.0032 relative
    rel = mf.response[good] / ref[good] - 1
    assert abs(np.median(mf.response[good]) - 1) < 1e-3
    assert rel.std() < 0.0045


def test_calibrate_frame_is_dark_subtraction_and_flat_division():
    rng = np.random.default_rng(5)
    frame = rng.integers(0, 4000, SHAPE).astype(np.uint16)
    dark = rng.uniform(90, 110, SHAPE).astype(np.float32)
    flat = rng.uniform(0.7, 1.1, SHAPE)
    before = frame.copy(), dark.copy(), flat.copy()
    out = calibrate_frame(frame, dark=dark, flat=flat)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, (frame.astype(float) - dark) / flat, rtol=1e-5, atol=1e-3)
    for a, b in zip((frame, dark, flat), before):
        np.testing.assert_array_equal(a, b)
    assert calibrate_frame(frame) is frame
    assert calibrate_frame(frame.astype(np.float64), dark=dark).dtype == np.float64


# -- bad input ----------------------------------------------------------------------------------------------------
def test_a_stack_of_one_frame_is_refused():
    f = np.zeros(SHAPE, np.uint16)
    with pytest.raises(ParameterError, match="1 frame"):
        master_dark([f])
    with pytest.raises(ShapeError, match="single 2-D frame"):
        combine_stack(f)
    with pytest.raises(ParameterError, match="at least 3"):
        master_flat([f + 100, f + 100])
    combine_stack([f, f], "mean")  # two frames are enough for a plain mean


def test_stacks_of_mixed_frames_are_refused():
    a = np.zeros(SHAPE, np.uint16)
    with pytest.raises(ShapeError, match=r"frames\[2\]"):
        master_dark([a, a, np.zeros((10, 10), np.uint16)])
    with pytest.raises(ParameterError, match="dtype uint8"):
        master_dark([a, a, a.astype(np.uint8)])
    with pytest.raises(ParameterError, match="real numbers"):
        combine_stack([a.astype(complex)] * 3)
    nan = a.astype(float)
    nan[3, 3] = np.nan
    with pytest.raises(CalibrationError, match="NaN"):
        master_dark([nan, nan, nan])
    with pytest.raises(ParameterError, match="method"):
        combine_stack([a] * 3, "mode")
    with pytest.raises(ParameterError, match="clip_sigma"):
        combine_stack([a] * 3, clip_sigma=0)
    with pytest.raises(ParameterError, match="hot_sigma"):
        master_dark([a] * 3, hot_sigma=-1)


@pytest.mark.parametrize("low", [-0.1, 0.0, 1.0, 1.5, float("nan"), "half"])
def test_flat_fractions_outside_0_1_are_refused(low):
    f = np.full(SHAPE, 1000, np.uint16)
    with pytest.raises(ParameterError, match="`low`"):
        master_flat([f, f, f], low=low)


def test_flat_high_limit_and_dark_frames_as_flats_are_refused():
    f = np.full(SHAPE, 1000, np.uint16)
    with pytest.raises(ParameterError, match="`high`"):
        master_flat([f, f, f], high=0.9)
    with pytest.raises(CalibrationError, match="illumination"):
        master_flat([f, f, f], dark=np.full(SHAPE, 1000.0))
    with pytest.raises(ShapeError, match="`dark`"):
        master_flat([f, f, f], dark=np.zeros((4, 4)))


def test_dark_and_flat_of_another_shape_or_dtype_are_refused():
    frame = np.zeros(SHAPE, np.uint16)
    with pytest.raises(ShapeError, match="`dark` has shape"):
        calibrate_frame(frame, dark=np.zeros((SHAPE[1], SHAPE[0])))
    with pytest.raises(ShapeError, match="`flat` has shape"):
        calibrate_frame(frame, flat=np.ones((10, 10)))
    with pytest.raises(ParameterError, match="`dark` has dtype uint8"):
        calibrate_frame(frame, dark=np.zeros(SHAPE, np.uint8))
    calibrate_frame(frame, dark=np.zeros(SHAPE, np.uint16))  # a raw dark of the frame's own format is fine
    with pytest.raises(ParameterError, match="`flat` has dtype"):
        calibrate_frame(frame, flat=np.ones(SHAPE, np.uint16))
    with pytest.raises(ParameterError, match="real numbers"):
        calibrate_frame(frame, dark=np.zeros(SHAPE, bool))


@pytest.mark.parametrize("bad", [0.0, -0.5, np.nan, np.inf])
def test_flat_with_zeros_or_nan_is_refused(bad):
    flat = np.ones(SHAPE)
    flat[5, 6] = bad
    err = CalibrationError
    with pytest.raises(err, match="`flat`"):
        calibrate_frame(np.zeros(SHAPE, np.uint16), flat=flat)
    with pytest.raises(err, match="`flat`"):
        calibration_inputs(flat=flat)


def test_dark_with_nan_and_defect_maps_of_the_wrong_kind_are_refused():
    dark = np.zeros(SHAPE)
    dark[1, 1] = np.nan
    with pytest.raises(CalibrationError, match="`dark`"):
        calibration_inputs(dark=dark)
    with pytest.raises(ParameterError, match="bool"):
        calibration_inputs(defect_map=np.zeros(SHAPE, np.uint8))
    with pytest.raises(ShapeError, match="different shapes"):
        calibration_inputs(dark=np.zeros(SHAPE), defect_map=np.zeros((3, 3), bool))
    with pytest.raises(ParameterError, match="`dark` must be"):
        calibration_inputs(dark="dark.tif")
