"""Shared by the study and command tests: two result tables equal column by column, to the bit."""

from __future__ import annotations

import numpy as np

from startrack.table import Table

#: the numeric columns of a study's results table
NUMERIC = ["n_trials", "n_failed", "rms_x", "rms_x_se", "sigma_n", "sigma_n_se", "bias_x", "frac_offset_1",
           "frac_offset_2", "frac_offset_gt2", "theory_error", "crlb"]


def assert_tables_equal(a: Table, b: Table):
    assert a.colnames == b.colnames
    for c in a.colnames:
        if a[c].dtype.kind in "fc":
            np.testing.assert_array_equal(a[c], b[c], err_msg=c)
        else:
            assert list(a[c]) == list(b[c]), c
