"""LUTs from frames (startrack.pipeline.luts): rendered fields through process_frame, the CLI, and the real frames."""

from __future__ import annotations

import glob

import numpy as np
import pytest

from startrack.detector import Detector
from startrack.flags import BAD
from startrack.lut import blind_lut, load_lut, measured_lut, model_lut, uniformity_chi2
from startrack.pipeline import blind_lut_from_frames, measured_lut_from_frames, pooled_offsets, process_frame
from startrack.plots import save_phase_histograms
from startrack.psf import PixelGaussian
from startrack.rendering import random_stars, render

SHAPE = (512, 512)


def rms(a):
    a = np.asarray(a, dtype=float)
    return float(np.sqrt(np.nanmean(np.square(a))))


def make_frames(psf, n_frames, *, n_stars=200, flux=(1.5e4, 3e4), seed=0):
    """Rendered fields: 200 well-separated stars per 512 x 512 frame, Np 1.5e4-3e4 (median ~2e4), 10 e- read noise."""
    det = Detector(SHAPE, read_noise_e=10.0, offset_adu=100.0)
    frames, truths = [], []
    for i in range(n_frames):
        stars = random_stars(n_stars, SHAPE, flux_range_e=flux, rng=seed + i, margin=6, min_separation=8)
        f, t = render(stars, psf, det, rng=seed + 1000 + i)
        frames.append(f)
        truths.append(t)
    return frames, truths


def pipeline_errors(frames, truths, **kw):
    """Per-axis position errors (px) of the good matched stars of process_frame, pooled over frames, and truth ids."""
    errs, ids = [], []
    for f, t in zip(frames, truths):
        tab = process_frame(f, truth=t, **kw)
        ok = ((np.asarray(tab["flags"]) & int(BAD)) == 0) & (np.asarray(tab["truth_id"]) >= 0)
        errs.append(np.stack([tab["err_x"][ok], tab["err_y"][ok]], axis=1))
        ids.append(np.asarray(tab["truth_id"])[ok] + 100000 * len(ids))
    return np.concatenate(errs), np.concatenate(ids)


PSF06 = PixelGaussian(0.6)


@pytest.fixture(scope="module")
def fields06():
    # the case: 20 frames x 200 stars, Np ~ 2e4, sigma_psf 0.6, 3x3
    frames, truths = make_frames(PSF06, 20, seed=0)
    got = pooled_offsets(frames, truths, estimator="cog", roi=3, sigma_psf=0.6)
    return frames, truths, got


@pytest.fixture(scope="module")
def more_fields06():
    # 40 more frames of the same kind, without truth (offsets only)
    frames, _ = make_frames(PSF06, 40, seed=100)
    return pooled_offsets(frames, None, estimator="cog", roi=3, sigma_psf=0.6)


@pytest.fixture(scope="module")
def model06():
    return model_lut("cog", PSF06, 3)


def test_frame_offsets_are_roi_relative(fields06):
    frames, truths, got = fields06
    m, t = got["measured"], got["true"]
    assert m.shape == t.shape and m.shape[0] > 3900  # nearly every star found and kept
    assert np.all(np.abs(m) < 0.75) and np.mean(np.abs(t) <= 0.5) > 0.99
    # the raw CoG offset follows the model S-curve of the true offset (per-star noise ~0.005 px)
    assert rms(m - model_lut("cog", PSF06, 3).forward(t)) < 0.01


def test_measured_lut_from_frames_reproduces_model(fields06, model06):
    _, _, got = fields06
    lut = measured_lut(got["measured"], got["true"], estimator="cog", roi=3)
    assert rms(lut.error_against(model06)) < 0.001  # over the phase range [-1/2, 1/2]


def test_blind_lut_from_frames_reproduces_model_and_pipeline_error(fields06, more_fields06, model06):
    frames, truths, got = fields06
    lut20 = blind_lut(got["measured"], estimator="cog", roi=3, rng=0)  # no truth used
    assert rms(lut20.error_against(model06)) < 0.003  # 0.0020 px; expected sqrt(1/(24 n)) = 0.0023 px
    # process_frame with a blind LUT vs with the model LUT, same stars. With 4000 stars the blind LUT's own
    # error (0.0023 px expected) adds in quadrature to the 0.0054 px of the model-LUT pipeline: 1.09x on
    # average, a thin margin; the LUT from all 60 frames (12000 stars) gives 1.03x expected.
    lut60 = blind_lut(np.concatenate([got["measured"], more_fields06["measured"]]), estimator="cog", roi=3, rng=0)
    kw = dict(estimator="cog_lut", roi=3, sigma_psf=0.6)
    e_model, id_m = pipeline_errors(frames, truths, **kw)
    common = None
    ratios = {}
    for name, lut in (("20", lut20), ("60", lut60)):
        e_blind, id_b = pipeline_errors(frames, truths, lut=lut, **kw)
        common = np.intersect1d(id_m, id_b)
        assert common.size > 3900
        ratios[name] = rms(e_blind[np.isin(id_b, common)]) / rms(e_model[np.isin(id_m, common)])
    assert ratios["60"] < 1.10 and ratios["20"] < 1.15, ratios


def test_wrong_sigma_frames_measured_and_blind_remove_the_bias():
    # frames rendered with sigma 0.72, processed assuming 0.6 (20% off)
    psf = PixelGaussian(0.72)
    frames, truths = make_frames(psf, 10, seed=50)
    lut_m = measured_lut_from_frames(frames, truths, estimator="cog", roi=3, sigma_psf=0.6)
    lut_b, rep = blind_lut_from_frames(frames, estimator="cog", roi=3, sigma_psf=0.6, rng=0)
    kw = dict(estimator="cog_lut", roi=3, sigma_psf=0.6)
    e_assumed, _ = pipeline_errors(frames, truths, **kw)
    e_m, _ = pipeline_errors(frames, truths, lut=lut_m, **kw)
    e_b, _ = pipeline_errors(frames, truths, lut=lut_b, **kw)
    e_true, _ = pipeline_errors(frames, truths, estimator="cog_lut", roi=3, sigma_psf=0.72)
    # assumed-Gaussian LUT: 0.041 px; the right model LUT: 0.006 px; measured and blind reach it
    assert rms(e_assumed) > 0.03
    assert rms(e_m) < 1.05 * rms(e_true)
    assert rms(e_b) < 1.15 * rms(e_true)
    assert rep["before"]["chi2_per_dof"] > 10 and rep["after"]["p_value"] > 0.01


def test_cli_calibrate_model_measured_blind(tmp_path, capsys):
    from startrack.cli import main
    from startrack.io import write_frame, write_truth

    frames, truths = make_frames(PSF06, 3, seed=70)
    fpaths, tpaths = [], []
    for i, (f, t) in enumerate(zip(frames, truths)):
        fpaths.append(str(write_frame(tmp_path / f"f{i}.png", f)))
        tpaths.append(str(write_truth(tmp_path / f"f{i}.csv", t)))
    assert main(["calibrate", "model", "--sigma-psf", "0.6", "--roi", "3", "--out", str(tmp_path / "m")]) == 0
    assert main(["calibrate", "measured", *fpaths, "--truth", *tpaths, "--bins", "20", "--sigma-psf", "0.6",
                 "--out", str(tmp_path / "me")]) == 0
    assert main(["calibrate", "blind", *fpaths, "--out", str(tmp_path / "bl"), "--json",
                 "--histogram", str(tmp_path / "h.png")]) == 0
    out = capsys.readouterr().out
    assert '"method": "blind"' in out and (tmp_path / "h.png").stat().st_size > 1000
    model = model_lut("cog", PSF06, 3)
    assert rms(load_lut(tmp_path / "m").error_against(model)) < 1e-12
    assert rms(load_lut(tmp_path / "me").error_against(model)) < 0.002  # 1200 samples over 20 bins
    assert rms(load_lut(tmp_path / "bl").error_against(model)) < 0.006  # 600 stars: ~0.004 expected
    # process --lut NAME uses the file; a LUT of another ROI size is refused with a clear message
    assert main(["process", fpaths[0], "--roi", "3", "--lut", str(tmp_path / "bl"), "--json", "-"]) == 0
    capsys.readouterr()
    assert main(["process", fpaths[0], "--roi", "5", "--lut", str(tmp_path / "bl")]) == 2
    assert "ROI 3 cannot be applied" in capsys.readouterr().err
    # a thresholded CoG's model LUT needs a flux, y phases, and a range where its S-curve is not flat
    thr = ["calibrate", "model", "--estimator", "cog_threshold", "--set", "threshold=30", "--flux-e", "1000",
           "--sigma-psf", "0.6", "--y-phases", "9", "--out", str(tmp_path / "thr")]
    assert main(thr) == 2 and "`half_range`" in capsys.readouterr().err
    assert main(thr + ["--half-range", "0.5"]) == 0
    assert load_lut(tmp_path / "thr").settings["threshold"] == 30
    # bad input: mismatched truth count
    assert main(["calibrate", "measured", *fpaths, "--truth", tpaths[0], "--out", str(tmp_path / "x")]) == 2
    assert "`--truth` needs one CSV per frame" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# real frames
# ---------------------------------------------------------------------------
@pytest.mark.realdata
def test_blind_lut_on_real_frames_flattens_phases(real_dir, tmp_path):
    paths = sorted(glob.glob(str(real_dir / "tetra3_*.tiff")))
    assert len(paths) == 4
    # the frames have background gradients: the local background finds ~1100 usable stars (global: ~320)
    lut, rep = blind_lut_from_frames(paths, estimator="cog", roi=3, rng=0, process={"background": "local"})
    assert rep["n_stars"] > 900
    before, after, held = rep["before"], rep["after"], rep["after_held_out"]
    # raw CoG phases pile up at the pixel centre (chi2 626 for 19 dof); corrected ones are flat in-sample
    # (chi2 7.8) and on held-out frames (each frame corrected by the LUT of the other three: chi2 10.7, p 0.93)
    assert before["p_value"] < 1e-50
    assert after["p_value"] > 0.05
    assert held["p_value"] > 0.01 and held["chi2_per_dof"] < 0.05 * before["chi2_per_dof"]
    unc = lut.meta["uncertainty"]
    assert 0.002 < unc["bootstrap_rms_px"] < 0.01  # 0.0045 px from ~2200 samples
    png = save_phase_histograms(
        tmp_path / "real.png",
        {"raw": np.concatenate(rep["offsets"]), "held out": np.concatenate(rep["held_out_offsets"])},
    )
    assert png.stat().st_size > 1000
    assert uniformity_chi2(np.concatenate(rep["held_out_offsets"]))["chi2"] == pytest.approx(held["chi2"])
