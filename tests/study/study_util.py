"""Shared helpers of the study tests."""

from __future__ import annotations

import numpy as np

from startrack.study import StudyConfig
from startrack.table import Table

NUMERIC = ["n_trials", "n_failed", "rms_x", "rms_x_se", "sigma_n", "sigma_n_se", "bias_x", "frac_offset_1",
           "frac_offset_2", "frac_offset_gt2", "theory_error", "crlb"]


def small_cfg(**kw):
    d = dict(scenario="acquisition", sigma_psf=[0.5, 0.9], n_photons=[1000.0], roi=[3, 5],
             estimators=["cog", "cog_lut"], n_trials=1200, block_size=400, seed=3)
    d.update(kw)
    return StudyConfig(**d)


def assert_tables_equal(a: Table, b: Table):
    assert a.colnames == b.colnames
    for c in a.colnames:
        if a[c].dtype.kind in "fc":
            np.testing.assert_array_equal(a[c], b[c], err_msg=c)
        else:
            assert list(a[c]) == list(b[c]), c
