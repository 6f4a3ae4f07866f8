"""Estimators of a study: names, settings, settings expressions (startrack.study.engine)."""

from __future__ import annotations

import numpy as np
import pytest
from study_util import small_cfg

from startrack.errors import StudyError
from startrack.study import run_study
from startrack.study.engine import eval_setting


def test_unknown_estimator_lists_known():
    with pytest.raises(StudyError, match="no_such_est.*cog"):
        run_study(small_cfg(estimators=["no_such_est"]))


def test_settings_refused_everywhere():
    # cog_lut is not invertible below sigma ~0.425 (paper Sec. 2.3): every cell refuses
    with pytest.raises(StudyError, match="cog_lut.*every cell.*sigma_psf"):
        run_study(small_cfg(sigma_psf=[0.3, 0.35], estimators=["cog_lut"]))
    with pytest.raises(StudyError, match="every cell.*bogus"):
        run_study(small_cfg(estimators=[{"name": "cog_threshold", "settings": {"bogus": 1}}]))


def test_settings_refused_in_some_cells_give_nan_with_reason():
    res = run_study(small_cfg(sigma_psf=[0.3, 0.6], roi=[3], estimators=["cog", "cog_lut"]))
    t = res.table
    bad = (t["estimator"] == "cog_lut") & (t["sigma_psf"] == 0.3)
    assert bad.sum() == 1
    assert np.isnan(t["rms_x"][bad][0]) and t["n_failed"][bad][0] == 1200
    assert "sigma_psf" in t["reason"][bad][0]
    assert np.all(np.isfinite(t["rms_x"][~bad]))


def test_settings_expression():
    cell = {"sigma_psf": 0.8, "n_photons": 1e3, "roi": 7, "read_noise_e": 10.0}
    assert eval_setting("=sqrt(2)*sigma_psf", cell) == pytest.approx(0.8 * 2 ** 0.5)
    with pytest.raises(StudyError, match="settings expression"):
        eval_setting("=__import__('os')", cell)
