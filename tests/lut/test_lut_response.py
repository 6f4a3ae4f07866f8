"""The pixel-response fit from phase statistics, its model LUTs, and rendered frames through the fitted response."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.flags import BAD, Flag
from startrack.lut import model_lut
from startrack.lut.model import ResponsePSF
from startrack.lut.response import (
    fit_response,
    fit_widths,
    flux_levels,
    models_noise,
    phase_moments,
    response_correct,
    response_luts,
    response_observables,
)
from startrack.pipeline import process_frame
from startrack.pipeline.sigma import estimate_sigma
from startrack.psf import PixelGaussian, fit_star
from startrack.registry import get_centroider
from startrack.rendering import render_field
from startrack.sensor import PixelResponse, ResponseGaussian, Sensor

#: the response fitted on the four tetra3 frames (scripts/fit_response.py, round fit: one sigma, one alpha)
FITTED_SIGMA, FITTED_ALPHA = 0.285, 0.125


def test_batched_width_fit_equals_fit_star():
    g = ResponseGaussian((0.3, 0.36), PixelResponse(crosstalk=(0.1, 0.13)))
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.5, 0.5, (2, 6))
    st = 1e4 * g.stamp(x, y, 9) + 3.0
    ref = np.array([fit_star(s)[3:5] for s in st])
    np.testing.assert_allclose(fit_widths(st), ref, atol=1e-6)


def test_fit_recovers_a_known_response():
    """Observables drawn from the model itself (random phases, as stars on a frame) give back its parameters."""
    truth = (0.3, 0.34, 0.09, 0.13)
    g = ResponseGaussian(truth[:2], PixelResponse(crosstalk=truth[2:]))
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-0.5, 0.5, (2, 60))
    widths = fit_widths(g.stamp(x, y, 9))
    est = {"cog 3x3": ("cog", 3, {}), "mle 5x5": ("mle", 5, {"sigma_psf": (0.55, 0.6)})}
    x, y = rng.uniform(-0.5, 0.5, (2, 3000))
    st = 1e5 * g.stamp(x, y, 5)
    off = {"cog 3x3": get_centroider("cog")(st[:, 1:4, 1:4]),
           "mle 5x5": get_centroider("mle", sigma_psf=(0.55, 0.6))(st)}
    fit = fit_response(widths, off, est, n_phases=20, n_width_phases=6)
    assert np.all(np.abs(fit.values - truth) < 4 * fit.errors + 0.005), (fit.values, fit.errors)
    assert fit.errors[2] < 0.02 and fit.dof == 2
    np.testing.assert_allclose(fit.predicted, response_observables(fit.values, est, n_phases=20, n_width_phases=6))


def test_model_luts_undo_the_response():
    vals = (0.3, 0.34, 0.1, 0.13)
    lx, ly = response_luts(vals, "cog", 3)
    g = ResponseGaussian(vals[:2], PixelResponse(crosstalk=vals[2:]))
    x0 = np.linspace(-0.45, 0.45, 19)
    m = get_centroider("cog")(g.stamp(x0, -x0 / 2, 3))
    np.testing.assert_allclose(lx.apply(m)[:, 0], x0, atol=2e-3)
    np.testing.assert_allclose(ly.apply(m)[:, 1], -x0 / 2, atol=2e-3)
    # an ideal pixel: the regression table is the paper's model LUT of the PixelGaussian
    ideal, _ = response_luts((0.6, 0.6, 0.0, 0.0), "cog", 3)
    ref = model_lut("cog", PixelGaussian(0.6), 3)
    t = np.linspace(-0.4, 0.4, 9)[:, None] * np.ones((1, 2))
    np.testing.assert_allclose(ideal.apply(t), ref.apply(t), atol=1e-3)
    # noise shrinks the correction where the curve is steep
    noisy, _ = response_luts(vals, "cog", 3, noise_px=0.05)
    assert abs(noisy.apply([[0.05, 0.05]])[0, 0]) < abs(lx.apply([[0.05, 0.05]])[0, 0])


def test_response_psf_and_model_lut_with_response():
    p = ResponsePSF(PixelGaussian(0.35), PixelResponse(crosstalk=0.1, diffusion_px=0.2))
    ref = ResponseGaussian(0.35, PixelResponse(crosstalk=0.1, diffusion_px=0.2)).stamp([0.1], [0.2], 5)
    np.testing.assert_allclose(p.stamp([0.1], [0.2], 5), ref)
    lut = model_lut("cog", PixelGaussian(0.35), 3, response=PixelResponse(crosstalk=0.1))
    assert lut.meta["psf"]["type"] == "ResponsePSF"
    plain = model_lut("cog", PixelGaussian(0.35), 3, response=PixelResponse())
    assert plain.meta["psf"]["type"] == "PixelGaussian"
    with pytest.raises(ParameterError, match="Gaussian"):
        from startrack.psf import Airy

        ResponsePSF(Airy(0.55, 4.0, 5.0), PixelResponse(intrapixel=0.1))


def test_star_noise_and_flux_in_the_observables():
    """A cog C falls by exp(-2 pi^2 s^2) for centroid noise s (checked against noisy Monte Carlo offsets); the mle's
    C depends on the flux against its read noise and is computed per flux level."""
    vals = (0.3, 0.34, 0.1, 0.13)
    est = {"cog 3x3": ("cog", 3, {})}
    base = response_observables(vals, est, n_phases=20, n_width_phases=4)
    s = np.full(50, 0.08)
    att = response_observables(vals, est, n_phases=20, n_width_phases=4, detections={"cog 3x3": {"noise_px": s}})
    np.testing.assert_allclose(att[2:], base[2:] * np.exp(-2 * np.pi**2 * 0.08**2), rtol=1e-12)
    # Monte Carlo reference: noise-free offsets on uniform phases plus N(0, s^2)
    g = ResponseGaussian(vals[:2], PixelResponse(crosstalk=vals[2:]))
    rng = np.random.default_rng(4)
    x, y = rng.uniform(-0.5, 0.5, (2, 40000))
    m = get_centroider("cog")(g.stamp(x, y, 3)) + rng.normal(0, 0.08, (40000, 2))
    np.testing.assert_allclose(np.cos(2 * np.pi * m).mean(axis=0), att[2:], atol=4 * 0.71 / np.sqrt(40000))
    assert models_noise("mle", sigma_psf=0.6) and not models_noise("cog")
    e = {"mle": ("mle", 5, {"sigma_psf": (0.55, 0.6)})}
    c = [response_observables(vals, e, n_phases=16, n_width_phases=4,
                              detections={"mle": {"noise_px": np.zeros(20), "flux_e": np.full(20, f),
                                                  "read_noise_e": np.full(20, 25.0)}})[2] for f in (1e3, 1e6)]
    assert c[0] > c[1] + 0.02, c  # the Poisson weights shift to the wings at high flux: less pull
    idx, lf, ln = flux_levels([1e3, 2e3, 4e3, 8e3] * 10, 20.0, 2)
    assert sorted(set(idx)) == [0, 1] and lf[0] < lf[1] and np.all(ln == 20.0)
    with pytest.raises(ParameterError, match="flux_e"):
        flux_levels([1e3, -1.0], 20.0)


def test_per_star_correction():
    """Noise-free stars come back to their true phases; with noise the correction is the posterior mean,
    checked against a brute-force average of true phases whose noisy measurement lands near the offset."""
    vals = (0.3, 0.34, 0.1, 0.13)
    g = ResponseGaussian(vals[:2], PixelResponse(crosstalk=vals[2:]))
    x0 = np.linspace(-0.4, 0.4, 9)
    m = get_centroider("cog")(g.stamp(x0, -x0 / 2, 3))
    cor = response_correct(vals, "cog", 3, m, noise_px=0.0, n_x=400)
    np.testing.assert_allclose(cor[:, 0], x0, atol=4e-3)
    np.testing.assert_allclose(cor[:, 1], -x0 / 2, atol=4e-3)
    rng = np.random.default_rng(5)
    xt, yt = rng.uniform(-0.5, 0.5, (2, 200000))
    meas = np.asarray(get_centroider("cog")(g.stamp(xt, yt, 3)))[:, 0] + rng.normal(0, 0.05, 200000)
    u = np.array([[0.15, 0.0], [-0.3, 0.0]])
    got = response_correct(vals, "cog", 3, u, noise_px=0.05, n_x=400)[:, 0]
    for k in range(2):
        near = np.abs(meas - u[k, 0]) < 0.005
        assert abs(got[k] - xt[near].mean()) < 4 * xt[near].std() / np.sqrt(near.sum()) + 2e-3
    assert abs(got[0]) < abs(cor[np.argmin(np.abs(m[:, 0] - 0.15)), 0]) + 0.05
    out = response_correct(vals, "mle", 5, np.array([[0.1, 0.2], [np.nan, 0.0]]), noise_px=[0.02, 0.02],
                           flux_e=[2e3, 3e3], read_noise_e=25.0, sigma_psf=(0.55, 0.6))
    assert np.isnan(out[1, 0]) and np.isfinite(out[0]).all() and np.isfinite(out[1, 1])
    with pytest.raises(ParameterError, match="flux_e"):
        response_correct(vals, "mle", 5, u, noise_px=0.02, sigma_psf=0.6)
    with pytest.raises(ParameterError, match="noise_px"):
        response_correct(vals, "cog", 3, u, noise_px=-1.0)
    with pytest.raises(ParameterError, match="offsets"):
        response_correct(vals, "cog", 3, np.zeros(3), noise_px=0.0)


def test_bad_fit_input():
    with pytest.raises(ParameterError, match="widths"):
        fit_response(np.ones((2, 2)), {"a": np.zeros((20, 2))}, {"a": ("cog", 3, {})})
    with pytest.raises(ParameterError, match="estimators"):
        fit_response(np.ones((5, 2)), {"a": np.zeros((20, 2))}, {})
    with pytest.raises(ParameterError, match="at least 10"):
        phase_moments(np.zeros((3, 2)))
    with pytest.raises(ParameterError, match="tie"):
        fit_response(np.ones((5, 2)), {"a": np.zeros((20, 2))}, {"a": ("cog", 3, {})}, tie="x")
    with pytest.raises(ParameterError, match="one value per offset row"):
        fit_response(np.ones((5, 2)), {"a": np.zeros((20, 2))}, {"a": ("cog", 3, {})},
                     detections={"a": {"noise_px": np.zeros(3)}})
    with pytest.raises(ParameterError, match="which `offsets` has not"):
        fit_response(np.ones((5, 2)), {"a": np.zeros((20, 2))}, {"a": ("cog", 3, {})},
                     detections={"b": {"noise_px": np.zeros(20)}})


def test_rendered_frames_show_the_real_frames_pixel_phase_signature():
    """Frames rendered through the fitted crosstalk: phases pile up at pixel centres as on the real frames
    (<cos 2 pi phase> of mle 5x5 (sx, sy): 0.28 / 0.18 +- 0.05 there) and the errors follow a sin(2 pi phase)
    with a < 0 (real frames, against the catalogue: about -0.05 to -0.06 px)."""
    det = Detector((512, 768), read_noise_e=5.0, background_e=300.0)
    frame, truth, _ = render_field((512, 768), 300, PixelGaussian(FITTED_SIGMA), det, 3, flux_range_e=(2e3, 2e5),
                                   min_separation=12.0, sensor=Sensor(crosstalk=FITTED_ALPHA))
    sx, sy, _ = estimate_sigma(frame)
    assert 0.5 < sx < 0.65 and 0.5 < sy < 0.65  # the real frames: 0.54 x 0.64
    st = process_frame(frame, estimator="mle", roi=5, sigma_psf=(sx, sy), background="local", truth=truth)
    ok = ((np.asarray(st["flags"]) & int(BAD | Flag.SATURATED | Flag.EDGE | Flag.BLENDED)) == 0)
    ok &= (np.asarray(st["snr"]) >= 10) & np.isfinite(st["truth_x"])
    assert ok.sum() > 150
    off = np.column_stack([st["x"] - st["roi_x"], st["y"] - st["roi_y"]])[ok]
    c = np.mean(np.cos(2 * np.pi * off), axis=0)
    assert np.all((c > 0.15) & (c < 0.4)), c
    amps = []
    for m, t in ((st["x"], st["truth_x"]), (st["y"], st["truth_y"])):
        ph = 2 * np.pi * (t[ok] - np.round(t[ok]))
        X = np.column_stack([np.sin(ph), np.cos(ph), np.ones_like(ph)])
        amps.append(np.linalg.lstsq(X, (m - t)[ok], rcond=None)[0][0])
    assert np.all((np.array(amps) < -0.04) & (np.array(amps) > -0.12)), amps
    # no selection: the TRUE phases of the selected detections are uniform (<cos> = 0 +- 1/sqrt(2n)), so the
    # pile-up is the estimator's bias, not a detection preference for stars at pixel centres
    tru = np.column_stack([st["truth_x"], st["truth_y"]])[ok]
    assert np.all(np.abs(np.mean(np.cos(2 * np.pi * tru), axis=0)) < 4 / np.sqrt(2 * ok.sum()))
    # without crosstalk (same apparent width) no signature
    frame0, truth0, _ = render_field((512, 768), 300, PixelGaussian(0.57), det, 3, flux_range_e=(2e3, 2e5),
                                     min_separation=12.0)
    st0 = process_frame(frame0, estimator="mle", roi=5, sigma_psf=estimate_sigma(frame0)[:2], background="local",
                        truth=truth0)
    ok0 = (np.asarray(st0["snr"]) >= 10) & np.isfinite(st0["truth_x"]) & (np.asarray(st0["flags"]) & int(BAD) == 0)
    off0 = np.column_stack([st0["x"] - st0["roi_x"], st0["y"] - st0["roi_y"]])[ok0]
    assert np.all(np.abs(np.mean(np.cos(2 * np.pi * off0), axis=0)) < 4 / np.sqrt(2 * ok0.sum()))


def test_fit_on_the_real_frames(real_dir):
    """The four tetra3 frames, no catalogue: crosstalk of 11 and 15 % per neighbour, a 0.27 x 0.31 px optical PSF."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scripts" / "fit_response.py"
    spec = importlib.util.spec_from_file_location("fit_response_script", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    frames = mod.frame_statistics(real_dir)
    fit = mod.fit_frames(frames, n_phases=16, n_width_phases=6)
    sx, sy, ax, ay = fit.values
    assert 0.24 < sx < 0.31 and 0.27 < sy < 0.35
    assert 0.10 < ax < 0.13 and 0.13 < ay < 0.17
    assert np.all(fit.errors > 0) and np.all(fit.errors < [0.03, 0.03, 0.01, 0.01])
    assert fit.chi2 < 3 * fit.dof
