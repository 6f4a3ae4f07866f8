"""What a study computes: grids and bad configurations (startrack.study.config)."""

from __future__ import annotations

import pytest
from study_util import small_cfg

from startrack.errors import StudyError
from startrack.study import grid


def test_grid_inclusive():
    assert grid(0.2, 1.5, 0.01)[-1] == 1.5
    assert len(grid(0.2, 1.5, 0.01)) == 131  # the paper's Sec. 5.3 sweep


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(sigma_psf=[]), "sigma_psf"),
        (dict(sigma_psf={"start": 1.5, "stop": 0.2, "step": 0.1}), "stop"),
        (dict(sigma_psf={"start": 0.2, "stop": 1.5, "step": 0.0}), "step"),
        (dict(n_photons=[]), "n_photons"),
        (dict(n_photons=[-5.0]), "n_photons"),
        (dict(roi=[4]), "roi"),
        (dict(roi=[]), "roi"),
        (dict(read_noise_e=[-1.0]), "read_noise_e"),
        (dict(n_trials=0), "n_trials"),
        (dict(block_size=0), "block_size"),
        (dict(estimators=[]), "estimators"),
        (dict(scenario="lost"), "scenario"),
        (dict(seed=-1), "seed"),
    ],
)
def test_bad_config(kw, name):
    with pytest.raises(StudyError, match=f"`{name}`"):
        small_cfg(**kw)
