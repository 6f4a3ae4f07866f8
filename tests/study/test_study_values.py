"""Study results against independent references: the paper, the theory, raw errors, minima."""

from __future__ import annotations

import numpy as np
import pytest
from study_util import small_cfg

from startrack import theory
from startrack.errors import StudyError
from startrack.study import StudyConfig, find_minima, grid, run_study, simulate_errors
from startrack.table import Table


def test_tracking_matches_analytic_eq38_40():
    # 3x3, sigma 0.6, Np = 2e4: Eqs. 38 / 40 agree with MC to ~1% at Np >= 1e4 (Fig. 4)
    cfg = StudyConfig(scenario="tracking", sigma_psf=[0.6], n_photons=[2e4], roi=[3], estimators=["cog", "cog_lut"],
                      n_trials=20000, block_size=10000, seed=11)
    t = run_study(cfg).table
    for lab, corr in (("cog", "none"), ("cog_lut", "full")):
        i = np.flatnonzero(t["estimator"] == lab)[0]
        ref = theory.centroid_error(2e4, 0.6, 3, 10.0, correction=corr)
        assert t["theory_error"][i] == pytest.approx(ref)
        # 3% covers the analytic approximation (~1%) plus 3 Monte Carlo SE (~0.5% each)
        assert t["rms_x"][i] == pytest.approx(ref, rel=0.03)
        assert t["crlb"][i] == pytest.approx(theory.crlb(2e4, 0.6, 10.0))


def test_acquisition_paper_table2_cog_3x3():
    # Table 2: CoG, 3x3, Np = 1e3: sigma_n = 0.074 at sigma 0.48 (acquisition);
    # 20000 trials give SE ~0.0004, the paper rounds to 0.001 -> tolerance 0.002
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[0.48], n_photons=[1000.0], roi=[3], estimators=["cog"],
                      n_trials=20000, block_size=10000, seed=5)
    t = run_study(cfg).table
    assert abs(t["sigma_n"][0] - 0.074) < 0.002
    assert t["sigma_n_se"][0] < 0.0006


def test_acquisition_roi_offsets_fig6d():
    # Fig. 6d: at Np = 1e3 the 2-px ROI offsets appear near sigma 1.4, not at 1.0
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[1.0, 1.45], n_photons=[1000.0], roi=[7],
                      estimators=["cog"], n_trials=20000, block_size=10000, seed=6)
    t = run_study(cfg).table
    f2 = dict(zip(t["sigma_psf"], t["frac_offset_2"]))
    assert f2[1.0] < 5e-4
    assert 1e-3 < f2[1.45] < 2e-2
    f1 = dict(zip(t["sigma_psf"], t["frac_offset_1"]))
    assert 0.1 < f1[1.0] < f1[1.45] < 0.9


def test_acquisition_bright_spot_is_systematic_error():
    # At Np = 1e6 the noise is negligible: the CoG error is the systematic error of Eq. 25
    # whichever ROI was picked (delta_tot is continuous across the pixel border)
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[0.6], n_photons=[1e6], roi=[3], estimators=["cog"],
                      n_trials=5000, block_size=5000, seed=2)
    t = run_study(cfg).table
    assert t["rms_x"][0] == pytest.approx(theory.sigma_sys(0.6, 3), rel=0.03)
    assert t["frac_offset_2"][0] == 0


def test_table_matches_raw_errors_and_se_matches_bootstrap():
    # One block of n trials: the table comes from the same stream as simulate_errors
    n = 4000
    cfg = StudyConfig(scenario="acquisition", sigma_psf=[0.7], n_photons=[2000.0], roi=[5],
                      estimators=["cog", "cog_lut"], n_trials=n, block_size=n, seed=9)
    t = run_study(cfg).table
    raw = simulate_errors("acquisition", 0.7, 2000.0, 5, ["cog", "cog_lut"], n_trials=n, seed=9)
    for lab in ("cog", "cog_lut"):
        i = np.flatnonzero(t["estimator"] == lab)[0]
        e = raw[lab]
        assert t["rms_x"][i] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
        assert t["bias_x"][i] == pytest.approx(np.mean(e), abs=1e-12)
        rng = np.random.default_rng(0)
        boot = [np.sqrt(np.mean(e[rng.integers(0, n, n)] ** 2)) for _ in range(300)]
        # delta-method SE vs bootstrap SE: 300 resamples know the SE to ~4%
        assert t["rms_x_se"][i] == pytest.approx(np.std(boot), rel=0.15)
    off = raw["_offset"]
    assert t["frac_offset_1"][0] == pytest.approx(np.mean(off == 1))
    assert np.isnan(t["theory_error"][np.flatnonzero(t["estimator"] == "cog")[0]]) == False  # noqa: E712


def test_theory_columns_only_for_cog_family():
    t = run_study(small_cfg(estimators=["cog", {"name": "iwcog", "label": "iw"}], n_trials=200, block_size=200)).table
    assert np.all(np.isfinite(t["theory_error"][t["estimator"] == "cog"]))
    assert np.all(np.isnan(t["theory_error"][t["estimator"] == "iw"]))
    assert np.all(np.isfinite(t["crlb"]))


def test_find_minima_parabola():
    s = np.array(grid(0.4, 1.2, 0.02))
    y = 0.05 + 2.0 * (s - 0.733) ** 2
    t = Table({"scenario": ["acquisition"] * len(s), "estimator": ["e"] * len(s), "roi": [3] * len(s),
               "n_photons": [1e3] * len(s), "read_noise_e": [10.0] * len(s), "sigma_psf": s, "sigma_n": y,
               "sigma_n_se": np.full(len(s), 1e-3), "crlb_n": 0.04 + (s - 0.5) ** 2})
    m = find_minima(t)
    i = np.flatnonzero(m["estimator"] == "e")[0]
    assert m["sigma_at_min"][i] == pytest.approx(0.74)  # raw grid minimum, as the paper
    assert m["sigma_at_min_fit"][i] == pytest.approx(0.733, abs=1e-9)
    assert m["sigma_n_min_fit"][i] == pytest.approx(0.05, abs=1e-12)
    j = np.flatnonzero(m["estimator"] == "CRLB")[0]
    assert m["sigma_at_min"][j] == pytest.approx(0.5)


def test_frame_scenario_through_pipeline():
    # whole frames through process_frame: bright isolated stars are all found and the
    # 3x3 errors follow Eq. 38 / Eq. 40 (tracking theory; acquisition changes little at
    # sigma 0.6). 128 stars know the RMS to ~7% (1 SE), hence the 25% tolerance.
    cfg = StudyConfig(scenario="frame", sigma_psf=[0.6], n_photons=[1e4], roi=[3], estimators=["cog", "cog_lut"],
                      n_trials=128, block_size=64, seed=1, frame_stars=16, frame_shape=(96, 96))
    t = run_study(cfg).table
    assert np.all(t["n_failed"] == 0) and np.all(t["n_trials"] == 128)
    for lab, corr in (("cog", "none"), ("cog_lut", "full")):
        i = np.flatnonzero(t["estimator"] == lab)[0]
        assert t["rms_x"][i] == pytest.approx(theory.centroid_error(1e4, 0.6, 3, 10.0, correction=corr), rel=0.25)
    with pytest.raises(StudyError, match="`frame_shape`"):
        StudyConfig(scenario="frame", frame_shape=(8,))
