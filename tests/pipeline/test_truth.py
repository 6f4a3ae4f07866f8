"""Truth matching (startrack.pipeline.match_to_truth, accuracy) on hand-made positions."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.errors import ParameterError
from startrack.pipeline import accuracy, match_to_truth
from startrack.table import Table


def test_match_to_truth_mutual_nearest():
    truth = Table({"x": [10.0, 20.0, 30.0, 500.0], "y": [10.0, 10.0, 10.0, 10.0]})
    xy = np.array([[10.4, 10.0], [10.9, 10.0], [25.0, 10.0], [np.nan, 1.0], [29.0, 11.0]])
    d2t, found, usable = match_to_truth(xy, truth, radius=2.0, shape=(100, 100))
    assert d2t.tolist() == [0, -1, -1, -1, 2]
    assert found.tolist() == [True, False, True, False]
    assert usable.tolist() == [True, True, True, False]


def test_match_to_truth_skips_outside_frame_flags_and_checks_input():
    from startrack.flags import Flag

    truth = Table({"x": [5.0, 15.0], "y": [5.0, 5.0], "flags": [0, int(Flag.OUTSIDE_FRAME)]})
    d2t, found, usable = match_to_truth([[5.2, 5.1], [15.0, 5.0]], truth)
    assert d2t.tolist() == [0, -1] and found.tolist() == [True, False] and usable.tolist() == [True, False]
    with pytest.raises(ParameterError, match=r"\['y'\]"):
        match_to_truth([[1.0, 1.0]], Table({"x": [1.0]}))
    with pytest.raises(ParameterError, match="`radius`"):
        match_to_truth([[1.0, 1.0]], truth, radius=0.0)


def test_accuracy_by_hand():
    from startrack.flags import Flag

    stars = Table(
        {
            "truth_id": [0, 1, 2, -1, 3],
            "flags": [0, 0, int(Flag.SATURATED), int(Flag.UNMATCHED), 0],
            "err_x": [0.1, -0.3, 5.0, np.nan, np.nan],
            "err_y": [0.2, 0.0, 5.0, np.nan, 0.1],
            "roi_offset": [0, 1, 0, -1, 0],
            "truth_flux_e": [1e3, 1e4, 1e4, np.nan, 1e3],
        },
        {"completeness": 0.8},
    )
    a = accuracy(stars)  # the saturated star and the one without a finite error are left out
    assert a["n"] == 2
    assert a["rms_x"] == pytest.approx(np.sqrt((0.1**2 + 0.3**2) / 2))
    assert a["rms_y"] == pytest.approx(np.sqrt(0.2**2 / 2))
    assert a["wrong_roi"] == 0.5 and a["completeness"] == 0.8 and "rms_arcsec" not in a
    b = accuracy(stars, flux_range=(5e3, 2e4))
    assert b["n"] == 1 and b["rms_x"] == pytest.approx(0.3)
    c = accuracy(stars, exclude_flags=0)
    assert c["n"] == 3
    with pytest.raises(ParameterError, match="truth columns"):
        accuracy(Table({"x": [1.0]}))
