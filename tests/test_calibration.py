"""Calibration LUTs at ROI level: model, measured, blind; files; validation and bad input.

Frame-level checks (rendered frames through process_frame, and the real
frames) are in tests/test_calibration_frames.py.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from startrack.centroid import cog, get_centroider
from startrack.errors import CalibrationError, ParameterError
from startrack.flags import Flag
from startrack.lut import core as cal
from startrack.lut.core import (
    Lut,
    blind_lut,
    blind_lut_rms_theory,
    blind_stars_needed,
    find_lut,
    isotonic_increasing,
    load_lut,
    load_lut_family,
    measured_lut,
    model_lut,
    shipped_luts,
    uniformity_chi2,
)
from startrack.psf.models import Airy, PixelGaussian


def acquisition_offsets(n, psf, k, n_photons, *, read_noise_e=10.0, rng=0):
    """ROI-level acquisition (NOTES.md): star uniform in a pixel, ROI on the noisy maximum of a (k+4)^2 patch.

    Returns the raw CoG offsets from the ROI centre and the true offsets
    from the same centre, both (n, 2).
    """
    g = np.random.default_rng(rng)
    p = k + 4
    x0, y0 = g.uniform(-0.5, 0.5, n), g.uniform(-0.5, 0.5, n)
    mean = n_photons * psf.stamp(x0, y0, p)
    img = g.poisson(mean) + g.normal(0.0, read_noise_e, mean.shape)
    r, c = np.divmod(img.reshape(n, -1).argmax(axis=1), p)
    h = k // 2
    r, c = np.clip(r, h, p - 1 - h), np.clip(c, h, p - 1 - h)
    d = np.arange(-h, h + 1)
    rois = img[np.arange(n)[:, None, None], r[:, None, None] + d[None, :, None], c[:, None, None] + d[None, None, :]]
    cx, cy = c - p // 2, r - p // 2
    return cog(rois), np.stack([x0 - cx, y0 - cy], axis=1)


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


PSF06 = PixelGaussian(0.6)


@pytest.fixture(scope="module")
def model06():
    return model_lut("cog", PSF06, 3)


@pytest.fixture(scope="module")
def acq06():
    # 4000 stars (the 20 frames x 200 stars), Np = 2e4, sigma 0.6, 3x3
    return acquisition_offsets(4000, PSF06, 3, 2e4, rng=11)


# ---------------------------------------------------------------------------
# model LUT
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("sigma", [0.45, 0.6, 0.85, 1.5])
@pytest.mark.parametrize("k", [3, 5, 7])
def test_model_lut_is_eq24(sigma, k):
    from startrack import theory

    lut = model_lut("cog", PixelGaussian(sigma), k)
    ref = lut.true + theory.systematic_error(lut.true, sigma, k)  # f_lu = x0 + delta_tot (Eq. 27)
    np.testing.assert_allclose(lut.measured, ref, atol=1e-12)
    assert lut.method == "model" and lut.psf == {"type": "PixelGaussian", "sigma": sigma}
    assert lut.true_range == (-k / 2, k / 2)


def test_model_lut_roundtrip_off_nodes(model06):
    # noise-free CoG of spots at random (off-node) phases, corrected: 1e-6 px (linear interpolation of 2001 nodes)
    x0 = np.random.default_rng(3).uniform(-0.5, 0.5, (500, 2))
    z = cog(PSF06.stamp(x0[:, 0], x0[:, 1], 3))
    np.testing.assert_allclose(model06.apply(z), x0, atol=1e-6)


def test_model_lut_iwcog_has_its_own_scurve():
    lut = model_lut("iwcog", PSF06, 5, sigma_psf=0.6)
    cog_lut = model_lut("cog", PSF06, 5)
    x0 = np.random.default_rng(4).uniform(-0.5, 0.5, 300)
    est = get_centroider("iwcog", sigma_psf=0.6)
    z = est(PSF06.stamp(x0, np.zeros_like(x0), 5))[:, 0]
    np.testing.assert_allclose(lut.invert(z), x0, atol=2e-5)  # the estimator's own convergence tolerance
    assert np.max(np.abs(lut.forward(x0) - cog_lut.forward(x0))) > 1e-3  # not the CoG's S-curve
    assert lut.settings["sigma_psf"] == 0.6


def test_model_lut_threshold_needs_flux_and_y_phases():
    kw = dict(threshold=30.0, n_y_phases=9)
    lo = model_lut("cog_threshold", PSF06, 3, flux_e=1e3, half_range=0.5, **kw)
    hi = model_lut("cog_threshold", PSF06, 3, flux_e=1e5, half_range=0.5, **kw)
    x = np.linspace(-0.45, 0.45, 19)
    assert np.max(np.abs(lo.forward(x) - hi.forward(x))) > 1e-3  # the S-curve depends on the flux
    # brute force: mean over the same 9 y0 phases of the estimator at one x0
    est = get_centroider("cog_threshold", threshold=30.0)
    y0 = (np.arange(9) + 0.5) / 9 - 0.5
    x0 = 0.3
    ref = est(1e3 * PSF06.stamp(np.full(9, x0), y0, 3))[:, 0].mean()
    assert abs(lo.forward(x0) - ref) < 1e-5  # node spacing 0.0005 px
    assert lo.settings["flux_e"] == 1e3 and lo.settings["n_y_phases"] == 9
    # separable CoG: averaging over y0 changes nothing
    np.testing.assert_allclose(model_lut("cog", PSF06, 3, n_y_phases=5).measured, model_lut("cog", PSF06, 3).measured,
                               atol=1e-13)


def test_model_lut_not_invertible_says_where():
    # a faint star under a thresholded CoG: far from the centre only one pixel passes, the S-curve is flat
    with pytest.raises(CalibrationError, match=r"not invertible.*between true offsets -1\.5 and -1\.49"):
        model_lut("cog_threshold", PSF06, 3, flux_e=1e3, threshold=30.0)
    # the CoG's own S-curve stays strictly increasing even at sigma 0.25 (slope ~1e-3): no error
    assert np.all(np.diff(model_lut("cog", PixelGaussian(0.25), 3).measured) > 0)


def test_model_lut_bad_input():
    with pytest.raises(CalibrationError, match="`psf`"):
        model_lut("cog", None, 3)
    with pytest.raises(ParameterError, match="`roi`"):
        model_lut("cog", PSF06, 4)
    with pytest.raises(ParameterError, match="unknown estimator"):
        model_lut("nope", PSF06, 3)


# ---------------------------------------------------------------------------
# shipped LUTs and find_lut
# ---------------------------------------------------------------------------
def test_shipped_luts_equal_model_and_are_small():
    names = shipped_luts()
    assert {"cog_roi3", "cog_roi5", "cog_roi7"} <= set(names)
    size = sum(os.path.getsize(cal.CALIB_DIR / f"{n}{ext}") for n in names for ext in (".npz", ".json"))
    assert size < 2e6
    for k in (3, 5, 7):
        fam = load_lut_family(f"cog_roi{k}")
        assert fam.roi == k and fam.sigma[0] == pytest.approx(0.45) and fam.sigma[-1] == pytest.approx(1.5)
        for s in fam.sigma[::5]:
            ref = model_lut("cog", PixelGaussian(float(s)), k)
            np.testing.assert_array_equal(fam.lut(float(s)).measured, ref.measured)
            np.testing.assert_array_equal(fam.lut(float(s)).true, ref.true)


def test_find_lut_uses_shipped_then_model():
    cal._LUT_CACHE.clear()
    a = find_lut("cog", PixelGaussian(0.6), 3)
    assert a.meta.get("family") == "cog_roi3"
    b = find_lut("cog", PixelGaussian(0.62), 3)  # off the 0.05 grid: computed
    assert b.meta.get("family") is None and b.method == "model"
    np.testing.assert_array_equal(b.measured, model_lut("cog", PixelGaussian(0.62), 3).measured)
    assert find_lut("cog", PixelGaussian(0.6), 3) is a  # cached


def test_load_family_member_needs_sigma():
    lut = load_lut("cog_roi5", sigma_psf=0.85)
    assert lut.roi == 5 and lut.psf["sigma"] == 0.85
    with pytest.raises(CalibrationError, match="`sigma_psf`"):
        load_lut("cog_roi5")
    with pytest.raises(CalibrationError, match="not on the grid"):
        load_lut("cog_roi5", sigma_psf=0.86)


# ---------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------
def test_save_load_roundtrip(tmp_path, model06):
    npz, js = model06.save(tmp_path / "m06")
    assert npz.name == "m06.npz" and js.name == "m06.json"
    for p in (tmp_path / "m06", npz, js, str(npz)):
        back = load_lut(p)
        np.testing.assert_array_equal(back.true, model06.true)
        np.testing.assert_array_equal(back.measured, model06.measured)
        assert (back.estimator, back.roi, back.method, back.psf) == ("cog", 3, "model", model06.psf)
        assert back.settings == model06.settings
    hdr = json.loads(js.read_text())
    assert hdr["version"] == cal.LUT_FORMAT_VERSION and hdr["checksum"]["algorithm"] == "sha256"
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_truncated_table_is_refused(tmp_path, model06):
    npz, _ = model06.save(tmp_path / "t")
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    with pytest.raises(CalibrationError, match="truncated or corrupt"):
        load_lut(tmp_path / "t")


def test_truncated_metadata_is_refused(tmp_path, model06):
    _, js = model06.save(tmp_path / "t")
    js.write_text(js.read_text()[:40])
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_lut(tmp_path / "t")


def test_edited_table_is_refused(tmp_path, model06):
    npz, _ = model06.save(tmp_path / "e")
    with np.load(npz) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["measured"][1000] += 1e-4  # still monotonic: only the checksum can tell
    np.savez_compressed(npz, **arrays)
    with pytest.raises(CalibrationError, match="checksum mismatch"):
        load_lut(tmp_path / "e")


def test_edited_metadata_is_refused(tmp_path, model06):
    _, js = model06.save(tmp_path / "e")
    hdr = json.loads(js.read_text())
    hdr["roi"] = 5
    js.write_text(json.dumps(hdr))
    with pytest.raises(CalibrationError, match="checksum mismatch"):
        load_lut(tmp_path / "e")


def test_unknown_version_is_refused(tmp_path, model06):
    _, js = model06.save(tmp_path / "v")
    hdr = json.loads(js.read_text())
    hdr["version"] = 99
    js.write_text(json.dumps(hdr))
    with pytest.raises(CalibrationError, match=r"`version` 99.*reads versions \[1\]"):
        load_lut(tmp_path / "v")


def test_missing_and_foreign_files(tmp_path, model06):
    npz, js = model06.save(tmp_path / "x")
    js.unlink()
    with pytest.raises(CalibrationError, match="missing"):
        load_lut(npz)
    with pytest.raises(CalibrationError, match="neither a LUT file"):
        load_lut(tmp_path / "nothing")
    (tmp_path / "y.json").write_text('{"hello": 1}')
    np.savez(tmp_path / "y.npz", a=np.zeros(2))
    with pytest.raises(CalibrationError, match="not a startrack LUT"):
        load_lut(tmp_path / "y")


def test_non_monotonic_table_in_a_valid_file_is_refused(tmp_path):
    # a file with a correct checksum whose table is not invertible (made by hand)
    true = np.linspace(-1, 1, 5)
    meas = np.array([-1.0, -0.2, -0.3, 0.5, 1.0])
    hdr = {"format": "startrack-lut", "version": 1, "kind": "lut", "estimator": "cog", "roi": 3, "meta": {}}
    cal._save_pair(tmp_path / "nm", {"true": true, "measured": meas}, hdr)
    with pytest.raises(CalibrationError, match=r"not strictly increasing between node 1 and node 2"):
        load_lut(tmp_path / "nm")


def test_save_never_leaves_a_half_written_file(tmp_path, model06, monkeypatch):
    old = Lut(model06.true, model06.measured * 1.0, "cog", 3, {"method": "model"})
    old.save(tmp_path / "a")
    before = {p: (tmp_path / p).read_bytes() for p in ("a.npz", "a.json")}
    import startrack.table as table

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(table.os, "replace", boom)
    new = model_lut("cog", PixelGaussian(0.7), 3)
    with pytest.raises(OSError, match="disk full"):
        new.save(tmp_path / "a")
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["a.json", "a.npz"]  # no temporary files left
    assert {p: (tmp_path / p).read_bytes() for p in before} == before  # the old pair is untouched
    load_lut(tmp_path / "a")


def test_half_replaced_pair_is_detected(tmp_path, model06):
    # a crash between the two renames leaves a new .npz beside the old .json: refused, not mixed
    model06.save(tmp_path / "p")
    old_json = (tmp_path / "p.json").read_bytes()
    model_lut("cog", PixelGaussian(0.7), 3).save(tmp_path / "p")
    (tmp_path / "p.json").write_bytes(old_json)
    with pytest.raises(CalibrationError, match="checksum mismatch"):
        load_lut(tmp_path / "p")


# ---------------------------------------------------------------------------
# validation and compatibility
# ---------------------------------------------------------------------------
def test_lut_validation():
    with pytest.raises(CalibrationError, match="non-finite"):
        Lut([0.0, 1.0], [0.0, np.nan], "cog", 3)
    with pytest.raises(CalibrationError, match="`measured` is not strictly increasing"):
        Lut([0.0, 0.5, 1.0], [0.0, 0.6, 0.6], "cog", 3)
    with pytest.raises(CalibrationError, match="equal length"):
        Lut([0.0, 1.0], [0.0, 0.5, 1.0], "cog", 3)
    with pytest.raises(ParameterError, match="`roi`"):
        Lut([0.0, 1.0], [0.0, 1.0], "cog", 4)
    with pytest.raises(CalibrationError, match="`estimator`"):
        Lut([0.0, 1.0], [0.0, 1.0], "", 3)


def test_lut_applied_to_other_roi_or_estimator(model06):
    with pytest.raises(CalibrationError, match="ROI 3 cannot be applied to estimator 'cog', ROI 5"):
        model06.check_compatible("cog", 5)
    with pytest.raises(CalibrationError, match="estimator 'cog'.*estimator 'iwcog'"):
        model06.check_compatible("iwcog", 3)
    with pytest.raises(CalibrationError):
        get_centroider("cog_lut", lut=model06, roi=5)
    est = get_centroider("cog_lut", lut=model06)
    with pytest.raises(CalibrationError):
        est(np.ones((1, 5, 5)))


def test_apply_vectorised_dtype_and_flags(model06):
    z = np.array([[0.1, -0.2], [0.95, 0.0], [np.nan, 0.3]], dtype=np.float32)
    out, flags = model06.apply_with_flags(z)
    assert out.dtype == np.float32 and out.shape == (3, 2) and np.isnan(out[2, 0])
    np.testing.assert_allclose(out[0], model06.invert(z[0].astype(float)), rtol=1e-6)
    assert flags.tolist() == [0, int(Flag.LUT_EXTRAPOLATED), 0]


# ---------------------------------------------------------------------------
# measured LUT
# ---------------------------------------------------------------------------
def test_isotonic_matches_scipy():
    so = pytest.importorskip("scipy.optimize")
    if not hasattr(so, "isotonic_regression"):
        pytest.skip("scipy < 1.12 has no isotonic_regression")
    g = np.random.default_rng(5)
    y = np.cumsum(g.normal(0.05, 1.0, 200))
    w = g.uniform(0.5, 2.0, 200)
    fit, blocks = isotonic_increasing(y, w)
    ref = so.isotonic_regression(y, weights=w)
    np.testing.assert_allclose(fit, ref.x, atol=1e-12)
    np.testing.assert_array_equal(blocks, ref.blocks)


def test_measured_lut_reproduces_model_roi_level(model06, acq06):
    meas, true = acq06
    lut = measured_lut(meas, true, estimator="cog", roi=3, psf=PSF06)
    e = lut.error_against(model06)  # over the centre pixel [-1/2, 1/2]
    assert rms(e) < 0.001
    assert lut.method == "measured" and lut.n_samples > 7000 and lut.meta["n_dropped_range"] > 0  # wrong-ROI stars


def test_measured_lut_drops_and_counts_nan(acq06):
    meas, true = acq06
    m = meas.copy()
    m[:37, 0] = np.nan
    lut = measured_lut(m, true)
    assert lut.meta["n_dropped_nan"] == 37
    assert not np.isnan(meas).any()  # input not modified


def test_measured_lut_too_few_samples_says_how_many(acq06):
    meas, true = acq06
    with pytest.raises(CalibrationError, match=r"at least 2000 samples.*1000 stars"):
        measured_lut(meas[:300], true[:300], bins=100, min_per_bin=20)


def test_measured_lut_refuses_non_monotonic_with_where():
    # an S-curve z = x0 + 0.3 sin(2 pi x0) falls for |x0| > 0.35 (slope 1 + 0.6 pi cos(2 pi x0) < 0)
    g = np.random.default_rng(8)
    x0 = g.uniform(-0.5, 0.5, 20000)
    z = x0 + 0.3 * np.sin(2 * np.pi * x0) + g.normal(0, 0.005, x0.size)
    with pytest.raises(CalibrationError, match=r"not monotonic.*from -?0\.\d+ px at x0 = -?0\.(3[5-9]|4\d)"):
        measured_lut(z, x0, bins=50)
    # a slightly noisy but monotonic curve passes: small reversals are pooled, not refused
    zz = x0 + 0.05 * np.sin(2 * np.pi * x0) + g.normal(0, 0.05, x0.size)
    lut = measured_lut(zz, x0, bins=100, smoothing="none")
    assert np.all(np.diff(lut.measured) > 0)


def test_measured_lut_smoothing_options(model06, acq06):
    meas, true = acq06
    raw = measured_lut(meas, true, smoothing="none")
    assert raw.true.size <= 50 and rms(raw.error_against(model06)) < 0.002
    with pytest.raises(ParameterError, match="`smoothing`"):
        measured_lut(meas, true, smoothing="cubic")
    with pytest.raises(ParameterError, match="same shape"):
        measured_lut(meas, true[:10])


# ---------------------------------------------------------------------------
# blind LUT
# ---------------------------------------------------------------------------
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
            assert np.quantile(ms, 0.95) * n == pytest.approx(cal._bridge_msq_quantile(0.95, True), rel=0.25)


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
    # is 0.0038 px RMS over the pixel, 0.0003 px for |x0| <= 0.4 (notes/readme_calibration.md); 40000 stars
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


# ---------------------------------------------------------------------------
# a PSF that is not the assumed Gaussian
# ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "psf, label",
    [(PixelGaussian(0.72), "gaussian sigma +20%"), (Airy(wavelength_um=0.55, f_number=5.0, pixel_pitch_um=2.0), "airy")],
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


# ---------------------------------------------------------------------------
# flatness
# ---------------------------------------------------------------------------
def test_uniformity_chi2(model06, acq06):
    g = np.random.default_rng(14)
    flat = uniformity_chi2(g.uniform(-0.5, 0.5, (4000, 2)))
    assert flat["dof"] == 19 and flat["p_value"] > 1e-3 and flat["n"] == 8000
    meas, true = acq06
    raw = uniformity_chi2(meas)
    corrected = uniformity_chi2(model06.apply(meas))
    assert raw["chi2_per_dof"] > 20 and corrected["p_value"] > 1e-3  # the CoG piles phases up (Eq. 26)
