"""Elliptical (axis-aligned) pixel-integrated Gaussian: sigma_psf = (sigma_x, sigma_y) in mle, lsq, ilsqf, cog_lut."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.centroid import get_centroider
from startrack.errors import ParameterError
from startrack.psf import pixel_integrated_gaussian

SX, SY = 0.50, 0.70  # clearly elongated in y (the tetra3 frames: 0.54 x 0.64)


def elliptical_stamps(x0, y0, k, sx, sy, flux=1.0, background=0.0):
    """Reference stamps (n, k, k), rows = y: F f(x_i; x0, sx) f(y_j; y0, sy) + b (paper Eq. 4 per axis).

    Built from ``psf.pixel_integrated_gaussian`` (erf form), independent of the estimators' profile code.
    """
    x0 = np.atleast_1d(np.asarray(x0, float))
    y0 = np.atleast_1d(np.asarray(y0, float))
    xi = np.arange(k) - k // 2
    fx = pixel_integrated_gaussian(xi[None, :], x0[:, None], sx)
    fy = pixel_integrated_gaussian(xi[None, :], y0[:, None], sy)
    return flux * fy[:, :, None] * fx[:, None, :] + background


def grid(n_side=7, half=0.5):
    g = np.linspace(-half, half, n_side)
    X, Y = np.meshgrid(g, g)
    return X.ravel(), Y.ravel()


@pytest.mark.parametrize("name,k,extra", [
    ("mle", 7, {}), ("mle", 5, {"background": 0.0}), ("lsq", 5, {}), ("lsq", 7, {"background": "free"}),
])
def test_noise_free_elliptical_spots_recovered(name, k, extra):
    X, Y = grid()
    rois = elliptical_stamps(X, Y, k, SX, SY, flux=1e4)
    xy = get_centroider(name, sigma_psf=(SX, SY), **extra)(rois)
    np.testing.assert_allclose(xy[:, 0], X, atol=1e-6, rtol=0)
    np.testing.assert_allclose(xy[:, 1], Y, atol=1e-6, rtol=0)
    # the round model with the mean sigma does not recover them (the pair matters)
    xy1 = get_centroider(name, sigma_psf=float(np.sqrt(SX * SY)), **extra)(rois)
    assert np.max(np.abs(xy1 - np.column_stack([X, Y]))) > 1e-3


def test_ilsqf_with_a_pair():
    X, Y = grid(3, 0.4)
    rois = elliptical_stamps(X, Y, 5, SX, SY, flux=1e4)
    xy = get_centroider("ilsqf", sigma_psf=(SX, SY))(rois)
    np.testing.assert_allclose(xy, np.column_stack([X, Y]), atol=1e-5, rtol=0)


@pytest.mark.parametrize("k", [3, 5])
def test_cog_lut_pair_recovers_elliptical_spots(k):
    X, Y = grid(9)
    rois = elliptical_stamps(X, Y, k, SX, SY, flux=1e4)
    est = get_centroider("cog_lut", sigma_psf=(SX, SY), roi=k)
    xy = est(rois)
    np.testing.assert_allclose(xy[:, 0], X, atol=1e-6, rtol=0)
    np.testing.assert_allclose(xy[:, 1], Y, atol=1e-6, rtol=0)
    # each axis uses the single-sigma table of its own width (the CoG of a separable spot is separable)
    lx, ly = est.lut_for(k)
    cogxy = get_centroider("cog")(rois)
    np.testing.assert_allclose(xy[:, 0], get_centroider("cog_lut", sigma_psf=SX, roi=k).lut_for(k).invert(cogxy[:, 0]),
                               atol=1e-12)
    assert lx.psf["sigma"] == SX and ly.psf["sigma"] == SY
    if k == 3:  # one round table leaves a visible error on the elongated spot
        xy1 = get_centroider("cog_lut", sigma_psf=float(np.sqrt(SX * SY)), roi=k)(rois)
        assert np.max(np.abs(xy1 - np.column_stack([X, Y]))) > 5e-3


def test_cog_lut_pair_flags_extrapolation():
    rois = elliptical_stamps([0.0, 0.0, 1.8], [1.4, 1.8, 0.0], 3, SX, SY, flux=1e4)
    xy, flags = get_centroider("cog_lut", sigma_psf=(SX, SY), roi=3).with_flags(rois)
    assert flags[0] == 0 and flags[1] != 0 and flags[2] != 0  # beyond the tables' range of +-1.5 px


@pytest.mark.parametrize("name,extra", [("mle", {}), ("lsq", {}), ("cog_lut", {"roi": 3}), ("ilsqf", {})])
def test_equal_pair_equals_float(name, extra):
    rng = np.random.default_rng(3)
    k = extra.get("roi", 5)
    x0, y0 = rng.uniform(-0.5, 0.5, (2, 40 if name != "ilsqf" else 4))
    mean = elliptical_stamps(x0, y0, k, 0.6, 0.6, flux=3e3)
    rois = rng.poisson(mean) + rng.normal(0, 10.0, mean.shape)
    a = get_centroider(name, sigma_psf=0.6, **extra)(rois)
    b = get_centroider(name, sigma_psf=(0.6, 0.6), **extra)(rois)
    np.testing.assert_allclose(b, a, atol=1e-12, rtol=0, equal_nan=True)


def numeric_crlb(x0, y0, k, sx, sy, F, b, s):
    """Per-star CRLB (var_x, var_y) of (x, y, F, b) by central differences of the reference model (Winick)."""
    h = 1e-5
    mu = elliptical_stamps(x0, y0, k, sx, sy, F, b)
    d = [
        (elliptical_stamps(x0 + h, y0, k, sx, sy, F, b) - elliptical_stamps(x0 - h, y0, k, sx, sy, F, b)) / (2 * h),
        (elliptical_stamps(x0, y0 + h, k, sx, sy, F, b) - elliptical_stamps(x0, y0 - h, k, sx, sy, F, b)) / (2 * h),
        (mu - b) / F,
        np.ones_like(mu),
    ]
    w = 1.0 / (mu + s * s)
    J = np.stack([np.stack([(w * da * db).sum(axis=(1, 2)) for db in d], -1) for da in d], -2)
    cov = np.linalg.inv(J)
    return cov[:, 0, 0], cov[:, 1, 1], J


def test_fisher_matrix_pair_matches_numeric_sum():
    rng = np.random.default_rng(1)
    x0, y0 = rng.uniform(-0.5, 0.5, (2, 30))
    _, _, Jn = numeric_crlb(x0, y0, 7, SX, SY, 1e4, 5.0, 10.0)
    est = get_centroider("mle", sigma_psf=(SX, SY), read_noise_e=10.0)
    J = est.fisher_information(np.column_stack([x0, y0]), np.full(30, 1e4), 5.0, roi=7)
    np.testing.assert_allclose(J, Jn, rtol=1e-6, atol=1e-9)


def test_mle_with_the_pair_reaches_the_elliptical_crlb():
    n, Np, s, k = 20000, 1e4, 10.0, 7
    rng = np.random.default_rng(12)
    x0, y0 = rng.uniform(-0.5, 0.5, (2, n))
    mean = elliptical_stamps(x0, y0, k, SX, SY, Np)
    rois = rng.poisson(mean) + rng.normal(0.0, s, mean.shape)
    vx, vy, _ = numeric_crlb(x0, y0, k, SX, SY, Np, 0.0, s)
    bound = np.sqrt([vx.mean(), vy.mean()])  # RMS bound over the uniform sub-pixel positions
    truth = np.column_stack([x0, y0])
    err = get_centroider("mle", sigma_psf=(SX, SY), read_noise_e=s)(rois) - truth
    assert np.isfinite(err).all()
    rms = np.sqrt(np.mean(err**2, axis=0))
    np.testing.assert_allclose(rms, bound, rtol=0.05)
    assert np.all(np.abs(err.mean(axis=0)) < 3 * bound / np.sqrt(n))  # no bias
    # the round model with the geometric-mean sigma: a phase-dependent bias, and worse than the pair
    err1 = get_centroider("mle", sigma_psf=float(np.sqrt(SX * SY)), read_noise_e=s)(rois) - truth
    rms1 = np.sqrt(np.mean(err1**2, axis=0))
    assert rms1[1] > 1.05 * rms[1] and np.sum(rms1**2) > 1.1 * np.sum(rms**2)
    # the excess is the noise-free (systematic) error of the round model, added in quadrature
    bias = get_centroider("mle", sigma_psf=float(np.sqrt(SX * SY)), read_noise_e=s)(mean[:2000]) - truth[:2000]
    b_rms = np.sqrt(np.mean(bias**2, axis=0))
    assert b_rms[1] > 2e-3  # y: model too narrow, ~0.0034 px RMS over the sub-pixel phases
    np.testing.assert_allclose(rms1[1], np.hypot(rms[1], b_rms[1]), rtol=0.03)


@pytest.mark.parametrize("name", ["mle", "lsq", "ilsqf", "cog_lut"])
@pytest.mark.parametrize("bad", [(0.5,), (0.5, 0.6, 0.7), (0.5, 0.0), (-0.5, 0.6), (0.5, np.nan), (np.inf, 0.6),
                                 [[0.5, 0.6], [0.5, 0.6]], ("a", "b")])
def test_bad_pairs_rejected(name, bad):
    with pytest.raises(ParameterError, match="`sigma_psf`"):
        get_centroider(name, sigma_psf=bad)


def test_cog_lut_pair_below_invertibility_threshold_rejected():
    with pytest.raises(ParameterError, match="`sigma_psf`"):
        get_centroider("cog_lut", sigma_psf=(0.6, 0.3), roi=3)


def _elliptical_frame(n_side=4, flux=1e6, noise=1.0, rng=0):
    """A float frame with n_side^2 elliptical stars (SX, SY) on a grid, Gaussian pixel noise; truth (x, y)."""
    rng = np.random.default_rng(rng)
    size, step = 20 + 24 * n_side, 24
    frame = 50.0 + rng.normal(0.0, noise, (size, size))
    c = 20 + step * np.arange(n_side)
    cx, cy = (a.ravel() for a in np.meshgrid(c, c))
    dx, dy = rng.uniform(-0.5, 0.5, (2, cx.size))
    st = elliptical_stamps(dx, dy, 9, SX, SY, flux)
    for i in range(cx.size):  # a few stamps: a plain loop is clearest
        frame[cy[i] - 4:cy[i] + 5, cx[i] - 4:cx[i] + 5] += st[i]
    return frame, np.column_stack([cx + dx, cy + dy])


def _errors(table, truth):
    xy = np.column_stack([table["x"], table["y"]])
    d = np.linalg.norm(xy[:, None, :] - truth[None, :, :], axis=2)
    j = d.argmin(axis=1)
    assert len(table) == len(truth) and len(set(j)) == len(truth)
    return xy - truth[j]


def test_pipeline_passes_the_pair():
    from startrack.pipeline import process_frame
    from startrack.pipeline.estimators import make_estimator as _make_estimator

    frame, truth = _elliptical_frame()
    pair = process_frame(frame, estimator="mle", roi=5, sigma_psf=(SX, SY))
    assert pair.meta["sigma_psf"] == (SX, SY)
    round_ = process_frame(frame, estimator="mle", roi=5, sigma_psf=float(np.sqrt(SX * SY)))
    e_pair, e_round = _errors(pair, truth), _errors(round_, truth)
    rms_pair, rms_round = np.sqrt(np.mean(e_pair**2, axis=0)), np.sqrt(np.mean(e_round**2, axis=0))
    assert rms_pair.max() < 1e-3 and rms_round[1] > 2 * rms_pair[1]
    # "auto" + elliptical_psf: the fitted pair reaches the estimator
    auto = process_frame(frame, estimator="mle", roi=5, sigma_psf="auto", elliptical_psf=True)
    sx, sy = auto.meta["sigma_psf"]
    assert sx == pytest.approx(SX, rel=0.05) and sy == pytest.approx(SY, rel=0.05)
    assert process_frame(frame, estimator="mle", roi=5, sigma_psf="auto").meta["sigma_psf"] == pytest.approx(
        np.sqrt(sx * sy), rel=1e-9)
    # estimators without an elliptical model get the geometric mean
    mle = _make_estimator("mle", sigma_psf=(SX, SY), roi=5, read_noise_e=1.0, lut=None, extra=None)
    assert mle.sigma_psf == (SX, SY)
    lin = _make_estimator("cog_linear", sigma_psf=(SX, SY), roi=3, read_noise_e=1.0, lut=None, extra=None)
    assert lin.sigma_psf == pytest.approx(np.sqrt(SX * SY))
    with pytest.raises(ParameterError, match="`sigma_psf`"):
        process_frame(frame, estimator="mle", sigma_psf=(SX, -1.0))


def test_solve_cli_parses_a_pair():
    from startrack.commands.solve import SIGMA_PSF

    parse = SIGMA_PSF.parse
    assert parse("0.54,0.64") == (0.54, 0.64) and parse("0.6") == 0.6 and parse("auto") == "auto"
    for bad in ("0.5,0.6,0.7", "a,b", ""):
        with pytest.raises(ParameterError, match="`--sigma-psf`"):
            parse(bad)
