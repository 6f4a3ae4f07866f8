"""Tests of startrack.pipeline.process_frame: the full-frame pipeline against independent ROI-level simulations.

The reference for the pipeline's errors is a Monte Carlo written here from
the paper's noise model (``docs/paper_notes.md``, "Conventions"): a star of Np electrons at a uniform
sub-pixel phase, Poisson shot noise plus Gaussian pixel noise, rounded to
ADU as the detector does; for acquisition the maximum pixel within +-3 px of
the true pixel is searched and the ROI centred on it; for tracking the ROI is
centred on the pixel holding the prediction. The pipeline runs on whole
rendered frames with its own background estimate, maximum search, ROI cutting
and matching, and must reproduce the RMS x error per flux level within 10%.
"""

from __future__ import annotations

import numpy as np
import pytest

from startrack.camera import Camera
from startrack.centroid import get_centroider
from startrack.detector import Detector
from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.flags import Flag
from startrack.pipeline import accuracy, process_frame, process_frames
from startrack.psf import PixelGaussian
from startrack.rendering import random_stars, render
from startrack.table import Table

SIGMA = 0.7
RN = 10.0
ROI = 3
LEVELS = (1e3, 3e3, 1e4)
SHAPE = (768, 768)
N_PER_FRAME = 330
N_FRAMES = 6  # 1980 stars: 660 per flux level, RMS resolved to about 3% (1 sigma)
OFFSET = 100.0
ESTIMATORS = ("cog", "cog_lut", "mle")
N_MC = 20000  # ROI-level samples per flux level: 0.5% on the RMS


def _estimator(name, roi=ROI):
    settings = {"cog": {}, "cog_lut": {"sigma_psf": SIGMA, "roi": roi}, "mle": {"sigma_psf": SIGMA, "read_noise_e": RN}}
    return get_centroider(name, **settings[name])


@pytest.fixture(scope="module")
def frames():
    """Rendered frames with stars at three flux levels (the same number of each)."""
    rng = np.random.default_rng(20261213)
    det = Detector(SHAPE, read_noise_e=RN, offset_adu=OFFSET)
    psf = PixelGaussian(SIGMA)
    out = []
    for _ in range(N_FRAMES):
        stars = random_stars(N_PER_FRAME, SHAPE, rng=rng, margin=6, min_separation=9.0)
        stars["flux_e"] = np.asarray(LEVELS)[np.arange(N_PER_FRAME) % len(LEVELS)]
        frame, truth = render(stars, psf, det, rng=rng, stamp_size=11)
        out.append((frame, truth))
    return out


def _mc(name, level, *, mode, rng, shift=0.2):
    """ROI-level Monte Carlo of the x error (independent of the pipeline)."""
    half = 4  # 9 x 9 patch around the true pixel
    x0 = rng.uniform(-0.5, 0.5, N_MC)
    y0 = rng.uniform(-0.5, 0.5, N_MC)
    mean = level * PixelGaussian(SIGMA).stamp(x0, y0, 2 * half + 1)
    patch = np.rint(rng.poisson(mean) + rng.normal(0.0, RN, mean.shape))  # ADU with gain 1, offset removed
    n = N_MC
    if mode == "acquisition":
        win = patch[:, half - 3 : half + 4, half - 3 : half + 4].reshape(n, -1)
        k = np.argmax(win, axis=1)
        dy, dx = k // 7 - 3, k % 7 - 3
    else:  # tracking: the pixel holding the prediction (truth + shift)
        dx = np.floor(x0 + shift + 0.5).astype(int)
        dy = np.floor(y0 + shift + 0.5).astype(int)
    r = ROI // 2
    rows = half + dy[:, None] + np.arange(-r, r + 1)
    cols = half + dx[:, None] + np.arange(-r, r + 1)
    rois = patch[np.arange(n)[:, None, None], rows[:, :, None], cols[:, None, :]]
    xy = np.asarray(_estimator(name)(rois))
    err = xy[:, 0] - (x0 - dx)
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err**2)))


def _pipeline_errors(frames, name, **kw):
    errs = {lv: [] for lv in LEVELS}
    found = {lv: [0, 0] for lv in LEVELS}
    for frame, truth in frames:
        t = process_frame(frame, estimator=name, roi=ROI, sigma_psf=SIGMA, read_noise_e=RN, truth=truth, **kw)
        m = (t["truth_id"] >= 0) & np.isfinite(t["err_x"])
        for lv in LEVELS:
            sel = m & (t["truth_flux_e"] == lv)
            errs[lv].append(t["err_x"][sel])
            inlv = truth["flux_e"] == lv
            found[lv][0] += int(np.count_nonzero(t.meta["truth_found"] & inlv))
            found[lv][1] += int(np.count_nonzero(inlv))
    rms = {lv: float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for lv, e in errs.items()}
    return rms, found


@pytest.mark.slow
@pytest.mark.parametrize("name", ESTIMATORS)
def test_acquisition_errors_match_roi_level_monte_carlo(frames, name):
    rng = np.random.default_rng(7)
    rms, found = _pipeline_errors(frames, name)
    for lv in LEVELS:
        ref = _mc(name, lv, mode="acquisition", rng=rng)
        assert rms[lv] == pytest.approx(ref, rel=0.10), (name, lv, rms[lv], ref)
    # Completeness: every star above 10 x the detection threshold is found. The
    # threshold flux is the one whose centred peak pixel reaches 5 sigma_eta.
    peak_fraction = float(PixelGaussian(SIGMA).stamp([0.0], [0.0], 1)[0, 0, 0])
    np_threshold = 5.0 * RN / peak_fraction
    for lv in LEVELS:
        if lv >= 10 * np_threshold:
            assert found[lv][0] == found[lv][1], (lv, found[lv])
    assert 10 * np_threshold < LEVELS[1]  # the test covers two levels


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cog_lut", "mle"])
def test_tracking_with_predictions_off_by_a_fifth_of_a_pixel(frames, name):
    rng = np.random.default_rng(8)
    errs = {lv: [] for lv in LEVELS}
    for frame, truth in frames[:3]:
        pred = truth.xy() + 0.2
        t = process_frame(frame, estimator=name, roi=ROI, sigma_psf=SIGMA, read_noise_e=RN, mode="tracking",
                          predicted=pred, truth=truth)
        # the ROI centre is the pixel that contains each prediction
        p = pred[t["pred_index"]]
        assert np.array_equal(t["roi_x"], np.floor(p[:, 0] + 0.5).astype(int))
        assert np.array_equal(t["roi_y"], np.floor(p[:, 1] + 0.5).astype(int))
        assert np.all(t["truth_id"] == truth["id"][t["pred_index"]])
        for lv in LEVELS:
            errs[lv].append(t["err_x"][t["truth_flux_e"] == lv])
    for lv in LEVELS:
        e = np.concatenate(errs[lv])
        rms = float(np.sqrt(np.mean(e**2)))
        ref = _mc(name, lv, mode="tracking", rng=rng, shift=0.2)
        assert rms == pytest.approx(ref, rel=0.13), (name, lv, rms, ref)  # 330 stars per level: 4% (1 sigma)


def test_catalogue_field_angles_match_catalogue_separations():
    """Angles between stars of a rendered BSC field, through the pipeline, within 0.1 arcsec."""
    from startrack.rendering import stars_from_catalog
    from startrack.sky import radec_to_vectors, read_bsc5

    shape = (1024, 1024)
    cam = Camera.from_fov(6.0, shape)
    det = Detector(shape, read_noise_e=RN, gain_e_per_adu=16.0, offset_adu=50.0)
    att = (56.75, 24.12, 30.0)  # the Pleiades
    stars = stars_from_catalog(read_bsc5(), cam, att, det, aperture_mm=10.0, margin=8.0)
    stars["flux_e"] = np.full(len(stars), 2e6)  # bright: centroid error ~ 6e-4 px = 0.013 arcsec
    frame, truth = render(stars, PixelGaussian(0.85), det, rng=3, stamp_size=11)
    t = process_frame(frame, estimator="cog_lut", roi=3, sigma_psf=0.85, gain_e_per_adu=16.0, camera=cam,
                      truth=truth)
    m = t["truth_id"] >= 0
    assert np.count_nonzero(m) >= 8
    assert np.all(t[np.flatnonzero(m)]["flags"] & ~int(Flag.UNMATCHED) == 0)
    sel = t[np.flatnonzero(m)]
    u = np.stack([sel["ux"], sel["uy"], sel["uz"]], axis=1)
    cat = {int(i): k for k, i in enumerate(truth["id"])}
    k = np.array([cat[int(i)] for i in sel["truth_id"]])
    v = radec_to_vectors(np.asarray(truth["ra"])[k], np.asarray(truth["dec"])[k])
    i, j = np.triu_indices(len(sel), 1)
    meas = np.arctan2(np.linalg.norm(np.cross(u[i], u[j]), axis=1), np.sum(u[i] * u[j], axis=1))
    true = np.arctan2(np.linalg.norm(np.cross(v[i], v[j]), axis=1), np.sum(v[i] * v[j], axis=1))
    diff_arcsec = np.degrees(np.abs(meas - true)) * 3600
    assert np.degrees(true.max()) > 2.0  # pairs across the field
    assert diff_arcsec.max() < 0.1, diff_arcsec.max()
    # the unit vectors and angles agree with each other
    assert np.allclose(np.arctan(sel["ux"] / sel["uz"]), sel["phi_x"], atol=1e-12)
    assert np.allclose(np.arctan(sel["uy"] / sel["uz"]), sel["phi_y"], atol=1e-12)


# -- behaviour on small frames ---------------------------------------------------------------
def _small(dtype=np.uint16, n=12, seed=5, shape=(128, 160), flux=(3e3, 3e4), sigma=0.8, bg=0.0):
    rng = np.random.default_rng(seed)
    det = Detector(shape, read_noise_e=5.0, offset_adu=20.0, background_e=bg, bit_depth=8 if dtype == np.uint8 else 16,
                   gain_e_per_adu=1.0 if dtype != np.uint8 else 200.0)
    stars = random_stars(n, shape, flux, rng=rng, margin=6, min_separation=12)
    frame, truth = render(stars, PixelGaussian(sigma), det, rng=rng)
    return frame, truth


def test_table_columns_order_and_meta():
    frame, truth = _small()
    cam = Camera.from_fov(5.0, frame.shape)
    t = process_frame(frame, estimator="cog_lut", sigma_psf=0.8, camera=cam, truth=truth)
    for c in ("x", "y", "flux_e", "peak", "snr", "roi_x", "roi_y", "flags", "phi_x", "phi_y", "ux", "uy", "uz",
              "truth_id", "err_x", "err_y", "err_arcsec", "roi_offset"):
        assert c in t
    assert np.all(np.diff(t["flux_e"]) <= 0)  # brightest first
    assert len(t) == 12 and t.meta["completeness"] == 1.0
    for k in ("background", "search", "rois", "centroid", "angles", "total"):
        assert t.meta["timings_ms"][k] >= 0
    assert t.meta["background_adu"] == pytest.approx(20.0, abs=0.2)
    assert t.meta["noise_e"] == pytest.approx(np.sqrt(25 + 1 / 12), rel=0.05)
    # flux: total electrons (ROI sum corrected for the light outside the ROI) within 3 sigma of shot+read noise
    f = t["truth_flux_e"]
    sig = np.sqrt(f + 9 * 25.0)
    assert np.all(np.abs(t["flux_e"] - f) < 4 * sig / PixelGaussian(0.8).box_fraction(3)[0])
    assert np.allclose(t["snr"], t["roi_sum_e"] / np.sqrt(9 * t.meta["noise_e"] ** 2 + t["roi_sum_e"]))
    # angles from the camera
    assert np.allclose(np.stack([t["phi_x"], t["phi_y"]], 1), cam.pixels_to_angles(t.xy()))
    # err_arcsec is the angle between the measured and the true direction
    a = cam.angle_between(t.xy(), np.stack([t["truth_x"], t["truth_y"]], 1))
    assert np.allclose(t["err_arcsec"], np.degrees(a) * 3600)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32, np.float64])
def test_frame_dtypes(dtype):
    frame, truth = _small(np.uint8 if dtype == np.uint8 else np.uint16)
    frame = frame.astype(dtype)
    t = process_frame(frame, estimator="cog", truth=truth, gain_e_per_adu=200.0 if dtype == np.uint8 else 1.0)
    assert t.meta["completeness"] == 1.0
    assert len(t) == len(truth)
    a = accuracy(t)
    assert a["rms_x"] < (0.25 if dtype == np.uint8 else 0.1)


def test_same_result_for_integer_and_float_frames():
    frame, truth = _small()
    a = process_frame(frame, estimator="cog_lut", sigma_psf=0.8)
    b = process_frame(frame.astype(np.float32), estimator="cog_lut", sigma_psf=0.8)
    assert np.allclose(a.xy(), b.xy(), atol=1e-9)


def test_rgb_and_rgba_become_grey_by_the_mean_rule():
    frame, truth = _small()
    grey = process_frame(frame.astype(np.float64), estimator="cog")
    rgb = np.stack([frame, frame, frame], axis=2)
    t = process_frame(rgb, estimator="cog")
    assert np.allclose(t.xy(), grey.xy())
    rgba = np.concatenate([rgb, np.full(frame.shape + (1,), 7, frame.dtype)], axis=2)
    t = process_frame(rgba, estimator="cog")
    assert np.allclose(t.xy(), grey.xy())
    # colour channels: the mean of R, G, B (not luma weights)
    r, g = frame.astype(float), np.zeros(frame.shape)
    t = process_frame(np.stack([3 * r, g, g], axis=2), estimator="cog")
    assert np.allclose(t.xy(), grey.xy())


@pytest.mark.parametrize("shape", [(5,), (4, 4, 2), (2, 3, 4, 5), ()])
def test_not_a_2d_frame(shape):
    with pytest.raises(FrameError, match="`frame`"):
        process_frame(np.zeros(shape), estimator="cog")


def test_nan_and_inf_pixels_are_masked_and_flagged():
    frame, truth = _small()
    f = frame.astype(np.float64)
    cx, cy = int(round(truth["x"][0])), int(round(truth["y"][0]))
    f[cy, cx + 1] = np.nan
    f[10, 10] = np.inf
    f[100, 3] = -np.inf
    f[60:62, 90:92] = np.nan
    t = process_frame(f, estimator="cog", truth=truth)
    assert t.meta["completeness"] == 1.0 and len(t) == len(truth)
    row = np.flatnonzero(t["truth_id"] == truth["id"][0])[0]
    assert t["flags"][row] & Flag.MASKED
    assert np.isfinite(t["x"][row])
    others = np.delete(np.arange(len(t)), row)
    assert not np.any(t["flags"][others] & Flag.MASKED)
    assert t.meta["n_bad_pixels"] == 7
    assert np.isnan(f[cy, cx + 1])  # input untouched


def test_all_nan_constant_and_empty_frames_give_empty_tables():
    for f in (np.full((64, 64), np.nan), np.full((64, 64), 500, np.uint16), np.zeros((0, 0)), np.zeros((0, 50)),
              np.full((40, 30), 3.25)):
        t = process_frame(f, estimator="cog", camera=None)
        assert len(t) == 0
        assert "x" in t and "flags" in t
    cam = Camera.from_fov(5.0, (64, 64))
    truth = Table({"x": [10.0], "y": [20.0]})
    t = process_frame(np.full((64, 64), 7, np.uint8), estimator="cog", camera=cam, truth=truth)
    assert len(t) == 0 and "phi_x" in t and "err_x" in t
    assert t.meta["n_truth"] == 1 and t.meta["completeness"] == 0.0


def test_frame_smaller_than_roi():
    with pytest.raises(FrameError, match="smaller than the 5x5 ROI"):
        process_frame(np.ones((4, 9)), estimator="cog", roi=5)
    with pytest.raises(FrameError, match="`roi`"):
        process_frame(np.ones((2, 2), np.uint16), estimator="cog")


def test_truth_with_missing_columns():
    frame, truth = _small()
    with pytest.raises(ParameterError, match=r"\['y'\]"):
        process_frame(frame, estimator="cog", truth=Table({"x": [1.0], "flux_e": [2.0]}))
    with pytest.raises(ParameterError, match=r"\['x', 'y'\]"):
        process_frame(frame, estimator="cog", truth=Table({"id": [1]}))


def test_bad_parameters_name_themselves():
    frame, _ = _small()
    cases = [
        (dict(mode="track"), "`mode`"),
        (dict(background="median"), "`background`"),
        (dict(roi=4), "`roi`"),
        (dict(threshold=-1), "`threshold`"),
        (dict(gain_e_per_adu=0), "`gain_e_per_adu`"),
        (dict(mode="tracking"), "`predicted`"),
        (dict(sigma_psf="fit"), "`sigma_psf`"),
        (dict(estimator="nope"), "known estimators"),
        (dict(mask=np.zeros((3, 3), bool)), "`mask`"),
    ]
    for kw, msg in cases:
        kw.setdefault("estimator", "cog")
        with pytest.raises(ParameterError, match=msg):
            process_frame(frame, **kw)
    with pytest.raises(ShapeError, match="`predicted`"):
        process_frame(frame, estimator="cog", mode="tracking", predicted=np.zeros((3, 3)))


def test_stars_on_the_border_are_flagged_edge():
    shape = (64, 64)
    det = Detector(shape, read_noise_e=5.0, offset_adu=20.0)
    stars = Table({"x": [0.2, 63.0, 30.0, 20.0], "y": [30.0, 40.3, 0.0, 20.4], "flux_e": [2e4, 2e4, 2e4, 2e4]})
    frame, truth = render(stars, PixelGaussian(0.8), det, rng=1)
    t = process_frame(frame, estimator="cog", truth=truth, roi=5)
    assert len(t) == 4 and t.meta["completeness"] == 1.0
    edge = (t["flags"] & Flag.EDGE) != 0
    assert np.array_equal(np.sort(t["truth_id"][edge]), [0, 1, 2])
    assert np.all(np.isfinite(t.xy()))
    assert np.all(t["flags"][~edge] & (Flag.EDGE | Flag.MASKED) == 0)
    # an edge margin drops them instead
    t = process_frame(frame, estimator="cog", roi=5, edge_margin=2)
    assert len(t) == 1


def test_saturated_stars_are_flagged():
    shape = (64, 64)
    det = Detector(shape, read_noise_e=5.0, offset_adu=20.0, bit_depth=12)
    stars = Table({"x": [20.3, 40.0], "y": [20.0, 41.2], "flux_e": [1e5, 5e3]})
    frame, truth = render(stars, PixelGaussian(1.0), det, rng=2)
    assert frame.max() == 4095
    t = process_frame(frame, estimator="cog", truth=truth, roi=5, saturation=det.saturation_adu)
    sat = (t["flags"] & Flag.SATURATED) != 0
    assert np.array_equal(t["truth_id"][sat], [0])
    assert len(t) == 2  # the saturated plateau is one star
    # default level: the dtype maximum (uint16 -> 65535): nothing saturated
    t = process_frame(frame, estimator="cog", roi=5)
    assert not np.any(t["flags"] & Flag.SATURATED)


def test_local_background_on_a_gradient():
    shape = (256, 256)
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
    grad = 200.0 + 2.0 * xx + 1.0 * yy  # e-: 200 to 960 across the frame
    det = Detector(shape, read_noise_e=5.0, offset_adu=20.0, background_e=grad)
    rng = np.random.default_rng(4)
    stars = random_stars(30, shape, (2e3, 2e4), rng=rng, margin=6, min_separation=12)
    frame, truth = render(stars, PixelGaussian(0.8), det, rng=rng)
    loc = process_frame(frame, estimator="cog_lut", sigma_psf=0.8, truth=truth, background="local",
                        background_options={"block_size": 32})
    assert loc.meta["completeness"] == 1.0 and len(loc) == 30
    assert np.all(np.abs(loc["flux_e"] - loc["truth_flux_e"]) < 5 * np.sqrt(loc["truth_flux_e"] + 9 * 1000.0))
    # the local noise is the pixel noise, not the spread of the gradient
    assert loc.meta["noise_e"] == pytest.approx(np.sqrt(25 + np.median(grad)), rel=0.1)
    glob = process_frame(frame, estimator="cog_lut", sigma_psf=0.8, truth=truth)
    assert glob.meta["noise_e"] > 3 * loc.meta["noise_e"]


def test_process_frames_and_inputs_untouched(tmp_path):
    frame, truth = _small()
    keep = frame.copy()
    from startrack.io import write_frame

    p = tmp_path / "f.png"
    write_frame(p, frame)
    out = process_frames([frame, p], truths=[truth, truth], estimator="cog")
    assert len(out) == 2 and np.allclose(out[0].xy(), out[1].xy())
    assert np.array_equal(frame, keep)
    with pytest.raises(ParameterError, match="`truths`"):
        process_frames([frame], truths=[truth, truth], estimator="cog")


def test_callable_estimator_and_settings():
    frame, truth = _small()
    est = _estimator("cog_lut")
    a = process_frame(frame, estimator=est)
    b = process_frame(frame, estimator="cog_lut", sigma_psf=SIGMA)
    assert np.allclose(a.xy(), b.xy())
    c = process_frame(frame, estimator=lambda rois, mask=None: np.zeros((len(rois), 2)))
    assert np.array_equal(c["x"], c["roi_x"])
    with pytest.raises(ParameterError, match="`lut`"):
        process_frame(frame, estimator="cog", lut=object())


def test_tracking_predictions_off_the_frame_and_user_mask():
    f = np.random.default_rng(0).normal(100, 5, (64, 64))
    f[20:23, 30:33] += 1000 * np.outer([0.2, 0.6, 0.2], [0.2, 0.6, 0.2])
    t = process_frame(f, estimator="cog", mode="tracking", predicted=[[31.2, 21.1], [-5.0, 3.0], [100.0, 100.0]])
    assert t["pred_index"].tolist() == [0, 1, 2]
    assert t["x"][0] == pytest.approx(31.0, abs=0.05) and t["flags"][0] == 0
    for i in (1, 2):
        assert np.isnan(t["x"][i]) and t["flags"][i] & Flag.ALL_MASKED and t["flags"][i] & Flag.EDGE
    t = process_frame(f, estimator="cog", mode="tracking", predicted=np.zeros((0, 2)))
    assert len(t) == 0 and "pred_index" in t
    m = np.zeros(f.shape, bool)
    m[21, 32] = True
    t = process_frame(f, estimator="cog", mask=m)
    assert len(t) == 1 and t["flags"][0] == Flag.MASKED
    # the masked pixel is left out of the CoG: the brute-force CoG of the other 8 pixels
    roi = f[20:23, 30:33] - t.meta["background_adu"]
    w = np.ones((3, 3))
    w[1, 2] = 0
    xs = np.array([-1.0, 0.0, 1.0])
    assert t["x"][0] == pytest.approx(31 + (roi * w * xs[None, :]).sum() / (roi * w).sum(), abs=1e-9)


def test_sigma_psf_auto():
    frame, truth = _small(n=20, sigma=0.8, flux=(1e4, 5e4))
    t = process_frame(frame, estimator="cog_lut", sigma_psf="auto", truth=truth)
    assert t.meta["sigma_psf"] == pytest.approx(0.8, rel=0.03)
    assert t.meta["sigma_psf_fit"]["n_fit"] >= 3
    assert t.meta["completeness"] == 1.0 and accuracy(t)["rms_x"] < 0.03
    # nothing to fit on a constant frame: an empty table, not an error
    assert len(process_frame(np.full((50, 50), 9, np.uint16), sigma_psf="auto")) == 0


def test_noise_free_frame_is_exact():
    """No noise: the pipeline's positions and fluxes are exact, and the CoG's error is the paper's Eq. 24."""
    from startrack.theory import systematic_error

    shape = (256, 256)
    stars = random_stars(40, shape, (1e3, 1e5), rng=1, margin=6, min_separation=10)
    frame, truth = render(stars, PixelGaussian(0.7), Detector(shape), noise=False, stamp_size=11)
    for name in ("cog_lut", "mle"):
        t = process_frame(frame, estimator=name, sigma_psf=0.7, read_noise_e=10.0, truth=truth)
        assert t.meta["completeness"] == 1.0 and len(t) == 40
        assert np.abs(t["err_x"]).max() < 1e-5 and np.abs(t["err_y"]).max() < 1e-5
        assert np.allclose(t["flux_e"], t["truth_flux_e"], rtol=1e-5)
    t = process_frame(frame, estimator="cog", sigma_psf=0.7, truth=truth)
    assert np.all(t["roi_offset"] == 0)
    ref_x = systematic_error(t["truth_x"] - t["roi_x"], 0.7, 3)
    ref_y = systematic_error(t["truth_y"] - t["roi_y"], 0.7, 3)
    # the light beyond the 11 x 11 render stamp (< 1e-12) is the only difference
    assert np.allclose(t["err_x"], ref_x, atol=1e-9) and np.allclose(t["err_y"], ref_y, atol=1e-9)
    assert np.abs(t["err_x"]).max() > 0.05  # the CoG's systematic error is really there


def test_hot_pixel_is_flagged_and_stars_unaffected():
    frame, truth = _small()
    f = frame.copy()
    f[70, 9] = 3000  # a lone spike far from the stars
    t = process_frame(f, estimator="cog", truth=truth)
    hot = (t["flags"] & Flag.HOT_PIXEL) != 0
    assert hot.sum() == 1 and t["roi_x"][hot][0] == 9 and t["roi_y"][hot][0] == 70
    assert t["truth_id"][hot][0] == -1 and t.meta["completeness"] == 1.0
    assert not np.any(t["flags"][~hot] & Flag.HOT_PIXEL)
    ref = process_frame(frame, estimator="cog", truth=truth)
    order = np.argsort(t["truth_id"][~hot])
    assert np.allclose(t.xy()[~hot][order], ref.xy()[np.argsort(ref["truth_id"])])


@pytest.mark.parametrize("dtype", [np.int16, np.int32, np.uint32])
def test_other_integer_dtypes(dtype):
    frame, truth = _small()
    f = frame.astype(dtype)
    if dtype == np.int16:
        f = f - 20  # bias-subtracted frames go negative
    t = process_frame(f, estimator="cog_lut", sigma_psf=0.8, truth=truth)
    ref = process_frame(frame, estimator="cog_lut", sigma_psf=0.8, truth=truth)
    assert t.meta["completeness"] == 1.0
    assert np.allclose(t.xy(), ref.xy(), atol=1e-9)


def test_local_background_with_masked_regions():
    frame, truth = _small()
    g = frame.astype(float)
    g[:40, :40] = np.nan  # whole blocks without a usable pixel
    g[100, 100] = np.inf
    t = process_frame(g, estimator="cog", truth=truth, background="local", background_options={"block_size": 32})
    inside = (truth["x"] < 40.5) & (truth["y"] < 40.5)  # stars under the NaN square cannot be found
    assert t.meta["n_matched"] == int(np.count_nonzero(~inside)) and t.meta["n_bad_pixels"] == 1601
    assert t.meta["noise_e"] == pytest.approx(np.sqrt(25 + 1 / 12), rel=0.05)
