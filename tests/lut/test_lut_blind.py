"""The blind LUT (no truth) and its statistics, at ROI level.

Also measured and blind LUTs for a PSF that is not the assumed Gaussian.
"""

from __future__ import annotations

import numpy as np
import pytest
from lut_util import PSF06, acquisition_offsets, rms

from startrack.errors import CalibrationError, ParameterError
from startrack.lut import blind_lut, blind_lut_rms_theory, blind_stars_needed, measured_lut, model_lut
from startrack.lut.blind import bridge_msq_quantile
from startrack.psf import Airy, PixelGaussian


def test_blind_lut_reproduces_model_roi_level(model06, acq06):
    meas, _ = acq06  # no truth used
    lut = blind_lut(meas, estimator="cog", roi=3, rng=1)
    e = lut.error_against(model06)
    assert rms(e) < 0.003
    unc = lut.meta["uncertainty"]
    # the reported uncertainty is the right size: bootstrap ~ theory; the actual error within 3x of it
    assert unc["bootstrap_rms_px"] == pytest.approx(unc["theory_rms_px"], rel=0.5)
    assert rms(e) < 3 * unc["bootstrap_rms_px"]
    assert unc["dkw_sup_px"] > np.max(np.abs(e))


def test_blind_lut_error_matches_brownian_bridge_theory(model06):
    # noise-free phases: the LUT error is the empirical-CDF error alone; its mean square over the
    # centre pixel is 1/(24 n) (symmetrised) or 1/(6 n) (not). 150 repetitions: +-12% (2 sigma)
    g = np.random.default_rng(9)
    n, reps = 2000, 150
    for symmetric, lim in ((True, 1 / 24), (False, 1 / 6)):
        ms = []
        for _ in range(reps):
            z = model06.forward(g.uniform(-0.5, 0.5, n))
            e = blind_lut(z, symmetric=symmetric, bootstrap=0, n_nodes=101).error_against(model06, (-0.49, 0.49))
            ms.append(np.mean(e**2))
        assert np.mean(ms) * n == pytest.approx(lim, rel=0.15)
        assert blind_lut_rms_theory(n, symmetric=symmetric) == pytest.approx(np.sqrt(lim / n))
        if symmetric:  # the 95% point of n * MSE from the repetitions vs the bridge's (0.115); +-25% from 150 reps
            assert np.quantile(ms, 0.95) * n == pytest.approx(bridge_msq_quantile(0.95, True), rel=0.25)


def test_blind_stars_needed():
    assert blind_stars_needed(0.003) == 2315  # 1 / (24 * 0.003^2) / 2
    assert blind_stars_needed(0.001, symmetric=False) == 83334
    assert blind_stars_needed(0.01, kind="sup", alpha=0.05) == int(np.ceil(np.log(40) / (2e-4) / 2))
    # 95% quantile of the squared RMS error: the Karhunen-Loeve sum, checked against the blind LUT itself below
    assert blind_stars_needed(0.003, kind="quantile", alpha=0.05) == pytest.approx(6420, rel=0.01)
    with pytest.raises(ParameterError, match="`kind`"):
        blind_stars_needed(0.01, kind="max")


def test_blind_lut_noise_broadening_sits_at_the_pixel_edges(model06):
    # Noise convolved into the measured distribution biases the blind LUT where the density of the
    # measured offsets steps: at the pixel edges. Np = 1e3 (sigma_x = 0.034 px): with 2e5 stars the bias
    # is 0.0038 px RMS over the pixel, 0.0003 px for |x0| <= 0.4 (the table in blind_lut's Notes); 40000 stars
    # (sampling error 0.0007 px) resolve it.
    meas, _ = acquisition_offsets(40000, PSF06, 3, 1e3, rng=12)
    e = blind_lut(meas, bootstrap=0).error_against(model06)
    x = np.linspace(-0.5, 0.5, e.size)
    assert rms(e[np.abs(x) <= 0.4]) < 0.0015
    assert 0.002 < rms(e) < 0.006
    assert np.abs(e[np.abs(x) > 0.45]).max() > 0.01  # the edge bias, about 0.6 sigma_x at |x0| = 1/2
    # given the per-axis noise (here measured against truth, 0.034 px), the deconvolution removes much of it
    meas_c, true_c = acquisition_offsets(20000, PSF06, 3, 1e3, rng=15)
    inside = np.all(np.abs(true_c) <= 0.5, axis=1)
    noise = rms(meas_c[inside] - model06.forward(true_c[inside]))
    assert 0.03 < noise < 0.04
    e_dec = blind_lut(meas, bootstrap=0, noise_px=noise).error_against(model06)
    assert rms(e_dec) < 0.6 * rms(e)
    with pytest.raises(ParameterError, match="`noise_px`"):
        blind_lut(meas, bootstrap=0, noise_px=-1.0)


def test_blind_lut_bad_input(acq06):
    meas, _ = acq06
    with pytest.raises(CalibrationError, match=r"need at least 1010 usable offsets \(505 stars"):
        blind_lut(meas[:400], n_nodes=101)
    m = meas.copy()
    m[:25, 1] = np.nan
    m[25:30, 0] = 3.0  # not a star in the centre pixel
    lut = blind_lut(m, bootstrap=0)
    assert lut.meta["n_dropped_nan"] == 25 and lut.meta["n_dropped_far"] == 5
    flat = np.round(meas, 1)  # quantised offsets: atoms in the distribution
    with pytest.raises(CalibrationError, match="atom"):
        blind_lut(flat, bootstrap=0)


@pytest.mark.parametrize(
    "psf, label",
    [
        (PixelGaussian(0.72), "gaussian sigma +20%"),
        (Airy(wavelength_um=0.55, f_number=5.0, pixel_pitch_um=2.0), "airy"),
    ],
)
def test_wrong_psf_model_lut_leaves_error_measured_and_blind_remove_it(psf, label, model06):
    truth_lut = model_lut("cog", psf, 3)  # the S-curve of the real PSF (noise free)
    meas, true = acquisition_offsets(4000, psf, 3, 2e4, rng=13)
    sys_assumed = rms(model06.error_against(truth_lut))
    m = measured_lut(meas, true)
    b = blind_lut(meas, rng=2)
    assert sys_assumed > 0.02  # assumed-Gaussian LUT: 0.040 px (sigma +20%), 0.022 px (Airy)
    assert rms(m.error_against(truth_lut)) < 0.001
    assert rms(b.error_against(truth_lut)) < 0.004
    # and on the noisy stars themselves (stars inside the centre pixel)
    inside = np.all(np.abs(true) <= 0.5, axis=1)
    err = {n: rms(lut.apply(meas[inside]) - true[inside]) for n, lut in (("a", model06), ("m", m), ("b", b))}
    assert err["m"] < 0.4 * err["a"] and err["b"] < 0.4 * err["a"]
