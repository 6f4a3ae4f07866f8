"""process_frame with a dark, a flat, a defect map and cosmic-ray rejection: what each restores, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from robustness_util import hot_pixels, prnu_map, record, star_field, tracks, vignetting

from startrack.acquire.calibration import master_dark, master_flat
from startrack.errors import CalibrationError, ParameterError, ShapeError
from startrack.flags import Flag
from startrack.pipeline import process_frame

SHAPE = (384, 384)
SIGMA = 0.85
KW = {"sigma_psf": SIGMA, "estimator": "cog_lut", "roi": 3}


def _stats(t, exclude=Flag.SATURATED | Flag.EDGE):
    """completeness, false detections, RMS radial error (px) of matched stars without the `exclude` flags."""
    matched = t["truth_id"] >= 0
    good = matched & ((t["flags"] & int(exclude)) == 0)
    err = np.hypot(t["err_x"][good], t["err_y"][good])
    return t.meta["completeness"], int((~matched).sum()), float(np.sqrt(np.nanmean(err**2)))


def _darks(rng, dark_e, n=7):
    return [record(dark_e, rng) for _ in range(n)]


def test_dark_and_flat_restore_the_clean_accuracy_for_prnu_and_vignetting():
    rng = np.random.default_rng(21)
    mean, truth = star_field(SHAPE, 120, SIGMA, rng, flux_range_e=(2e4, 2e5))
    resp = prnu_map(SHAPE, 0.05, rng) * vignetting(SHAPE, 0.3)
    dsnu = rng.normal(20.0, 5.0, SHAPE).clip(0)
    clean = process_frame(record(mean, rng), truth=truth, **KW)
    frame = record(mean * resp + dsnu, rng)
    raw = process_frame(frame, truth=truth, **KW)
    dark = master_dark(_darks(rng, dsnu))
    # flats of a uniform source through the same response, 30000 e-, with the darks' signal
    flat = master_flat([record(30000 * resp + dsnu, rng) for _ in range(7)], dark=dark)
    fixed = process_frame(frame, truth=truth, dark=dark, flat=flat, **KW)
    c0, f0, rms0 = _stats(clean)
    c1, f1, rms1 = _stats(raw)
    c2, f2, rms2 = _stats(fixed)
    assert c2 == c0 == 1.0
    # PRNU of 5 % biases bright stars' centroids well beyond their noise; the flat takes it away.
    # The corrected frame has fewer photons at the corners (vignetting), so its RMS may be a little larger.
    assert rms1 > 1.5 * rms0
    assert rms2 < 1.15 * rms0
    assert fixed.meta["dark"] and fixed.meta["flat"]


def test_master_dark_hot_pixels_are_masked_not_detected():
    rng = np.random.default_rng(22)
    mean, truth = star_field(SHAPE, 60, SIGMA, rng)
    hot, extra = hot_pixels(SHAPE, 1e-3, rng)
    frame = record(mean + extra, rng)
    plain = process_frame(frame, truth=truth, **KW)
    assert int((plain["truth_id"] < 0).sum()) > 0.7 * hot.sum()  # most hot pixels become detections
    dark = master_dark(_darks(rng, extra, n=12), gain_e_per_adu=1.0)
    # the hot pixels whose shot noise would survive the subtraction are masked: noise above 2.1 x the read
    # noise (12 frames), i.e. a dark above (2.1 x 10)^2 - 100 = 340 e-; 12 frames estimate a standard deviation
    # to about 20 %, so the test takes those well above (2000 e-: noise 4.6 x) and well below (100 e-: 1.4 x)
    assert dark.defects[extra > 2000].all() and not dark.defects[hot & (extra < 100)].any()
    assert dark.defects[hot].mean() > 0.5
    t = process_frame(frame, truth=truth, dark=dark, **KW)
    assert int((t["truth_id"] < 0).sum()) <= 1
    assert t.meta["completeness"] == 1.0
    assert t.meta["n_defect_pixels"] == int(dark.defects.sum())


def test_a_defect_under_a_star_flags_it_and_never_drops_it():
    rng = np.random.default_rng(23)
    mean, truth = star_field(SHAPE, 40, SIGMA, rng)
    frame = record(mean, rng)
    defects = np.zeros(SHAPE, bool)
    xs = np.round(truth["x"][:10]).astype(int)
    ys = np.round(truth["y"][:10]).astype(int)
    defects[ys, xs] = True  # the brightest pixel of ten stars
    defects[5:8, 200] = True  # a short bad column segment on the sky
    t = process_frame(frame, truth=truth, defect_map=defects, **KW)
    assert t.meta["completeness"] == 1.0
    rows = {int(i): k for k, i in enumerate(t["truth_id"]) if i >= 0}
    for i in range(10):
        f = int(t["flags"][rows[int(truth["id"][i])]])
        assert f & int(Flag.DEFECT) and f & int(Flag.MASKED)
        assert np.isfinite(t["x"][rows[int(truth["id"][i])]])
    others = [rows[int(i)] for i in truth["id"][10:]]
    assert not np.any(t["flags"][others] & int(Flag.DEFECT))


def test_cosmic_ray_rejection_removes_false_detections_and_flags_hit_stars():
    rng = np.random.default_rng(24)
    mean, truth = star_field(SHAPE, 80, SIGMA, rng)
    hit_e = tracks(SHAPE, 60, rng)
    x0, y0 = int(round(truth["x"][3])), int(round(truth["y"][3]))
    hit_e[y0 - 1, x0] += 2000.0  # a hit beside a star's peak
    frame = record(mean + hit_e, rng)
    clean = process_frame(record(mean, rng), truth=truth, **KW)
    raw = process_frame(frame, truth=truth, **KW)
    t = process_frame(frame, truth=truth, cosmic_rays="reject", **KW)
    _, f0, rms0 = _stats(clean)
    _, f1, _ = _stats(raw)
    c2, f2, _ = _stats(t)
    assert f1 >= 30 and f2 <= f0 + 1
    assert c2 == 1.0
    # stars a hit touched are flagged (their masked pixels cost accuracy); the others keep the clean accuracy
    rms2 = _stats(t, Flag.SATURATED | Flag.EDGE | Flag.COSMIC_RAY)[2]
    assert rms2 < 1.05 * rms0
    star = int(np.flatnonzero(t["truth_id"] == truth["id"][3])[0])
    assert t["flags"][star] & int(Flag.COSMIC_RAY)
    assert t.meta["n_cosmic_hits"] >= 50
    # only stars whose ROI holds deposited charge are flagged
    flagged = np.flatnonzero(t["flags"] & int(Flag.COSMIC_RAY))
    for i in flagged:
        x, y = int(t["roi_x"][i]), int(t["roi_y"][i])
        assert hit_e[y - 2:y + 3, x - 2:x + 3].sum() > 0


def test_the_raw_frame_decides_saturation_after_a_dark():
    rng = np.random.default_rng(25)
    mean, truth = star_field(SHAPE, 20, SIGMA, rng, flux_range_e=(1e6, 2e6))
    frame = record(mean, rng)
    assert (frame == 65535).any()
    dark = np.full(SHAPE, 100.0, np.float32)
    a = process_frame(frame, **KW)
    b = process_frame(frame, dark=dark, **KW)
    sat = int(Flag.SATURATED)
    assert np.count_nonzero(a["flags"] & sat) == np.count_nonzero(b["flags"] & sat) > 0


def test_bad_calibration_settings():
    frame = np.zeros(SHAPE, np.uint16)
    with pytest.raises(ShapeError, match="`dark` has shape"):
        process_frame(frame, dark=np.zeros((10, 10)), **KW)
    with pytest.raises(ShapeError, match="`defect_map` has shape"):
        process_frame(frame, defect_map=np.zeros((10, 10), bool), **KW)
    flat = np.ones(SHAPE)
    flat[3, 3] = 0
    with pytest.raises(CalibrationError, match="`flat`"):
        process_frame(frame, flat=flat, **KW)
    flat[3, 3] = np.nan
    with pytest.raises(CalibrationError, match="`flat`"):
        process_frame(frame, flat=flat, **KW)
    with pytest.raises(ParameterError, match="`dark` has dtype uint8"):
        process_frame(frame, dark=np.zeros(SHAPE, np.uint8), **KW)
    with pytest.raises(ParameterError, match="`cosmic_rays`"):
        process_frame(frame, cosmic_rays="yes", **KW)
    with pytest.raises(ParameterError, match="`cosmic_rays`"):
        process_frame(frame, cosmic_rays=True, **KW)
    with pytest.raises(ParameterError, match="bool"):
        process_frame(frame, defect_map=np.zeros(SHAPE, np.uint8), **KW)
