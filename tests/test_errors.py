"""The exception classes and the argument checks of startrack.errors."""

from __future__ import annotations

import numpy as np
import pytest

from startrack import _validate, errors
from startrack.errors import ParameterError, StartrackError


def test_hierarchy():
    assert issubclass(ParameterError, StartrackError) and issubclass(ParameterError, ValueError)
    assert issubclass(errors.ShapeError, ParameterError)
    assert issubclass(errors.StudyError, RuntimeError) and issubclass(errors.SolveError, RuntimeError)
    for name in ("CalibrationError", "FrameError", "CatalogError"):
        assert issubclass(getattr(errors, name), ValueError)


@pytest.mark.parametrize(
    "check, good, bad, allowed, shown",
    [
        (_validate.check_positive, [1.0, 2.0], [1.0, 0.0], "> 0", "0.0"),
        (_validate.check_positive, 3.0, np.nan, "> 0", "nan"),
        (_validate.check_nonnegative, [0.0, 2.0], -1.0, ">= 0", "-1.0"),
        (_validate.check_nonnegative, 0.0, np.nan, ">= 0", "nan"),
        (_validate.check_finite, [-1.0, 2.0], [0.0, np.inf], "finite", "inf"),
    ],
)
def test_numeric_checks(check, good, bad, allowed, shown):
    assert check("par", good) is good
    with pytest.raises(ParameterError) as exc:
        check("par", bad)
    msg = str(exc.value)
    assert "`par`" in msg and allowed in msg
    assert shown in msg  # the offending value is named


def test_check_odd_roi():
    assert _validate.check_odd_roi("roi", 5) == 5
    assert _validate.check_odd_roi("roi", 3.0) == 3
    for bad in (4, 1.5, -3, "x"):
        with pytest.raises(ParameterError, match=r"`roi` must be an odd integer >= 3, got"):
            _validate.check_odd_roi("roi", bad, minimum=3)


def test_check_choice():
    assert _validate.check_choice("mode", "a", ("a", "b")) == "a"
    with pytest.raises(ParameterError, match=r"`mode` must be one of \['a', 'b'\], got 'c'"):
        _validate.check_choice("mode", "c", ("a", "b"))
