"""Package-level checks: public names, errors, flags and the command line entry points."""

import subprocess
import sys

import numpy as np
import pytest

import startrack
from startrack import _validate, errors
from startrack.cli import main
from startrack.flags import Flag, describe


def test_version_and_all():
    assert startrack.__version__.count(".") == 2
    for name in startrack.__all__:
        assert hasattr(startrack, name), name


def test_errors_derive_from_builtins():
    assert issubclass(errors.ParameterError, ValueError)
    assert issubclass(errors.ShapeError, errors.ParameterError)
    assert issubclass(errors.CalibrationError, ValueError)
    assert issubclass(errors.FrameError, ValueError)
    assert issubclass(errors.StudyError, RuntimeError)
    for cls in (errors.ParameterError, errors.CalibrationError, errors.FrameError, errors.CatalogError):
        assert issubclass(cls, errors.StartrackError)


@pytest.mark.parametrize(
    "check, value, pattern",
    [
        (_validate.check_positive, 0.0, r"`p` must be a finite number > 0, got 0.0"),
        (_validate.check_positive, np.nan, r"`p` must be a finite number > 0, got nan"),
        (_validate.check_nonnegative, -1, r"`p` must be a finite number >= 0, got -1.0"),
        (_validate.check_finite, [1.0, np.inf], r"`p` must be finite \(no NaN or inf\), got inf"),
    ],
)
def test_check_helpers_name_parameter_and_value(check, value, pattern):
    with pytest.raises(errors.ParameterError, match=pattern):
        check("p", value)


@pytest.mark.parametrize("bad", [4, 0, -3, 2.5, "3"])
def test_check_odd_roi(bad):
    with pytest.raises(errors.ParameterError, match=r"`roi` must be an odd integer >= 1, got"):
        _validate.check_odd_roi("roi", bad)
    assert _validate.check_odd_roi("roi", 5) == 5


def test_flags_are_distinct_bits():
    values = [f.value for f in Flag if f.value]
    assert len(values) == len(set(values))
    assert all(v & (v - 1) == 0 for v in values)
    assert describe(int(Flag.EDGE | Flag.SATURATED)) == "EDGE|SATURATED"
    assert describe(0) == "NONE"


def test_cli_help_and_version(capsys):
    assert main([]) == 2
    assert "COMMAND" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert startrack.__version__ in capsys.readouterr().out


def test_python_dash_m():
    out = subprocess.run([sys.executable, "-m", "startrack", "--version"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and startrack.__version__ in out.stdout
