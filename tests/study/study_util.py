"""Shared helpers of the study tests."""

from __future__ import annotations

from tables_util import NUMERIC, assert_tables_equal  # noqa: F401  (re-exported for the study tests)

from startrack.study import StudyConfig


def small_cfg(**kw):
    d = dict(scenario="acquisition", sigma_psf=[0.5, 0.9], n_photons=[1000.0], roi=[3, 5],
             estimators=["cog", "cog_lut"], n_trials=1200, block_size=400, seed=3)
    d.update(kw)
    return StudyConfig(**d)
