"""process_frame with smear_px: streak search, streak-sized ROIs, STREAK_CUT, the estimator's smear_px, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from streaks_util import streak_frame

from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.pipeline import PipelineSettings, process_frame
from startrack.psf import PixelGaussian
from startrack.registry import CENTROIDERS, register_centroider

SIGMA = 0.6
NOISE = math.sqrt(125.0)
F5 = 5 * NOISE / float(PixelGaussian(SIGMA).stamp(0, 0, 1)[0, 0, 0])


def _stars(n_side, spacing, rng):
    c = np.arange(1, n_side + 1) * spacing
    gx, gy = np.meshgrid(c, c)
    return np.stack([gx.ravel(), gy.ravel()], axis=1) + rng.uniform(-0.5, 0.5, (n_side * n_side, 2))


def _nearest(t, xy, cols=("x", "y")):
    d = np.hypot(t[cols[0]][:, None] - xy[None, :, 0], t[cols[1]][:, None] - xy[None, :, 1])
    return d.min(axis=1), d.argmin(axis=1)


def test_faint_streaks_found_with_smear_and_missed_without():
    rng = np.random.default_rng(21)
    smear = (9.0, -4.0)
    xy = _stars(6, 40, rng)
    frame = streak_frame((280, 280), xy, 3.0 * F5, smear, SIGMA, rng=rng)
    static = process_frame(frame, estimator="cog", sigma_psf=SIGMA)
    assert len(static) < 0.3 * len(xy)  # the brightest pixel of these streaks is mostly below 5 sigma
    t = process_frame(frame, estimator="cog", sigma_psf=SIGMA, smear_px=smear)
    d, idx = _nearest(t, xy, ("roi_x", "roi_y"))
    assert len(np.unique(idx[d < 2.5])) >= 0.9 * len(xy)  # found: ROI centres near the mid-exposure positions
    for c in ("smear_dx", "smear_dy", "streak_snr"):
        assert c in t.colnames
    assert np.allclose(t["smear_dx"], 9.0) and np.allclose(t["smear_dy"], -4.0)
    assert np.all(t["streak_snr"] >= 5.0)
    assert t.meta["smear_px"] == smear and t.meta["streak_threshold"] == 5.0 and t.meta["n_streak_filters"] == 1


def test_bright_streaks_are_centred_on_mid_exposure():
    """cog on the streak-sized ROI: the centroid of a whole streak is its mid-exposure position.

    At 500 F5 (about 79,000 e-) the CoG noise over the 17 x 17 ROI is about 0.01 px per axis; 0.05 px
    bounds the bias of the ROI cut (the ROI is centred on the pixel holding the mid-exposure position, and
    with roi=5 the streak's ends lie at least 2 px inside its edge).
    """
    rng = np.random.default_rng(4)
    smear = (12.0, 5.0)
    xy = _stars(4, 50, rng)
    frame = streak_frame((250, 250), xy, 500 * F5, smear, SIGMA, rng=rng)
    t = process_frame(frame, estimator="cog", roi=5, sigma_psf=SIGMA, smear_px=smear)
    assert len(t) == len(xy)  # one detection per streak, none along them
    d, _ = _nearest(t, xy)
    assert np.all(d < 0.05)
    assert np.all(t["flags"] & int(Flag.STREAK_CUT) == 0)
    assert np.all(t["flags"] & int(Flag.PSF_MISMATCH) == 0)
    assert t["flux_e"] == pytest.approx(np.full(len(t), 500 * F5), rel=0.02)


def test_auto_finds_the_frame_streak():
    rng = np.random.default_rng(9)
    smear = (-8.0, 8.0)  # folded to dx >= 0: (8, -8)
    xy = _stars(4, 55, rng)
    frame = streak_frame((260, 260), xy, 100 * F5, smear, SIGMA, rng=rng)
    t = process_frame(frame, estimator="cog", sigma_psf=SIGMA, smear_px="auto")
    assert len(t) == len(xy)
    d, _ = _nearest(t, xy)
    assert np.all(d < 0.25)  # CoG noise about 0.05 px per axis
    sx, sy = t.meta["smear_px"]
    assert math.hypot(sx - 8.0, sy + 8.0) < 3.0  # the bank's nearest kernel (12 px at about -45 deg)
    assert t.meta["streak_threshold"] > 5.0


def test_streak_leaving_the_frame_is_flagged():
    rng = np.random.default_rng(6)
    smear = (16.0, 0.0)
    xy = np.array([[100.0, 60.0], [3.0, 30.0], [196.5, 90.0]])
    frame = streak_frame((120, 200), xy, 60 * F5, smear, SIGMA, rng=rng)
    t = process_frame(frame, estimator="cog", sigma_psf=SIGMA, smear_px=smear)
    d, idx = _nearest(t, xy)
    cut = (t["flags"] & int(Flag.STREAK_CUT)) != 0
    inner = idx == 0
    assert inner.sum() == 1 and not cut[inner].any()
    assert cut[~inner].all() and len(np.unique(idx[~inner])) == 2


def test_tracking_with_smear_cuts_streak_rois():
    rng = np.random.default_rng(7)
    smear = (10.0, 0.0)
    xy = np.array([[60.3, 40.2], [4.0, 20.0]])
    frame = streak_frame((80, 120), xy, 40 * F5, smear, SIGMA, rng=rng)
    t = process_frame(frame, estimator="cog", sigma_psf=SIGMA, smear_px=smear, mode="tracking", predicted=xy)
    order = np.argsort(t["pred_index"])
    x, y, flags = t["x"][order], t["y"][order], t["flags"][order]
    assert abs(x[0] - 60.3) < 0.15 and abs(y[0] - 40.2) < 0.15
    assert flags[0] & int(Flag.STREAK_CUT) == 0 and flags[1] & int(Flag.STREAK_CUT)
    assert t["streak_snr"][order][0] > 50


def test_no_smear_keeps_the_static_table():
    rng = np.random.default_rng(1)
    frame = streak_frame((96, 96), _stars(2, 32, rng), 20 * F5, (0.0, 0.0), SIGMA, rng=rng)
    a = process_frame(frame, sigma_psf=SIGMA)
    b = process_frame(frame, sigma_psf=SIGMA, smear_px=None)
    assert a.colnames == b.colnames and "smear_dx" not in a.colnames
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["flags"], b["flags"])


def test_estimators_that_take_smear_px_get_it():
    seen = []

    class _Probe:
        def __init__(self, *, roi=3, smear_px=None):
            seen.append((roi, smear_px))

        def __call__(self, rois, mask=None):
            return np.zeros((len(rois), 2))

    register_centroider("_smear_probe", _Probe)
    try:
        rng = np.random.default_rng(3)
        frame = streak_frame((100, 100), np.array([[50.0, 50.0]]), 40 * F5, (6.0, 2.0), SIGMA, rng=rng)
        process_frame(frame, estimator="_smear_probe", sigma_psf=SIGMA, smear_px=(6.0, 2.0))
        assert seen[-1] == (11, (6.0, 2.0))  # streak_roi_size(3, (6, 2), 0.6)
        process_frame(frame, estimator="_smear_probe", sigma_psf=SIGMA, smear_px=(6.0, 2.0),
                      estimator_settings={"smear_px": (5.0, 1.0)})
        assert seen[-1][1] == (5.0, 1.0)  # the user's estimator_settings win
        process_frame(frame, estimator="cog", sigma_psf=SIGMA, smear_px=(6.0, 2.0))  # cog takes none: not offered
    finally:
        CENTROIDERS.pop("_smear_probe", None)


@pytest.mark.parametrize("bad", [(np.nan, 0.0), (0.0, np.inf), "fast", (1.0, 2.0, 3.0), 5.0])
def test_bad_smear_is_refused(bad):
    with pytest.raises(ParameterError, match="smear_px"):
        PipelineSettings(smear_px=bad)
    with pytest.raises(ParameterError, match="smear_px"):
        process_frame(np.zeros((32, 32)), smear_px=bad)


def test_auto_smear_needs_acquisition():
    with pytest.raises(ParameterError, match="smear_px.*acquisition"):
        process_frame(np.zeros((32, 32)), smear_px="auto", mode="tracking", predicted=np.zeros((1, 2)))


@pytest.mark.parametrize("mode", ["acquisition", "tracking"])
def test_streak_longer_than_the_frame_is_refused(mode):
    frame = np.random.default_rng(0).normal(100, 10, (40, 64))
    pred = np.array([[20.0, 20.0]]) if mode == "tracking" else None
    with pytest.raises(ParameterError, match=r"smear_px.*longer than the frame.*\(40, 64\)"):
        process_frame(frame, smear_px=(0.0, 45.0), mode=mode, predicted=pred)


def test_settings_store_the_smear_as_floats():
    s = PipelineSettings(smear_px=np.array([3, -4]))
    assert s.smear_px == (3.0, -4.0) and all(type(v) is float for v in s.smear_px)
    assert PipelineSettings(smear_px="auto").smear_px == "auto"


def test_empty_frame_has_the_streak_columns():
    frame = np.random.default_rng(2).normal(100.0, 10.0, (64, 64))
    t = process_frame(frame, sigma_psf=SIGMA, smear_px=(6.0, 0.0))
    assert len(t) == 0 and {"smear_dx", "smear_dy", "streak_snr"} <= set(t.colnames)
