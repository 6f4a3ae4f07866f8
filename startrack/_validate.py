"""Argument checks shared by the whole package: each names the parameter, the value and what is allowed."""

from __future__ import annotations

__all__ = [
    'as_real', 'check_positive', 'check_nonnegative', 'check_finite', 'check_odd_roi', 'check_choice',
    'check_frame_shape', 'check_points', 'check_sigma_psf', 'check_count',
]

import numpy as np

from startrack.errors import ParameterError, ShapeError


def _fmt(value):
    if isinstance(value, np.ndarray):
        if value.size == 1:
            return repr(value.item())
        bad = value.ravel()[:5]
        return f"array with values such as {bad.tolist()}"
    return repr(value)


def as_real(name: str, value, *, copy: bool = False) -> np.ndarray:
    """`value` as a float array; ParameterError naming `name` for strings, None, objects, complex or ragged input."""
    try:
        arr = np.asarray(value)
        ok = arr.dtype.kind in "biuf"
    except (TypeError, ValueError):
        ok = False
    if not ok:
        text = repr(value)
        raise ParameterError(
            f"`{name}` must be a number or numbers, got {text if len(text) <= 60 else text[:57] + '...'} "
            f"({type(value).__name__})"
        )
    return arr.astype(float, copy=copy)


def check_positive(name: str, value, *, allow_inf: bool = False):
    """Raise ParameterError unless every element of `value` is finite and > 0."""
    arr = as_real(name, value)
    ok = arr > 0
    if not allow_inf:
        ok &= np.isfinite(arr)
    if not np.all(ok):
        bad = arr[~ok] if arr.ndim else arr
        raise ParameterError(f"`{name}` must be a finite number > 0, got {_fmt(bad)}")
    return value


def check_nonnegative(name: str, value):
    """Raise ParameterError unless every element of `value` is finite and >= 0."""
    arr = as_real(name, value)
    ok = np.isfinite(arr) & (arr >= 0)
    if not np.all(ok):
        bad = arr[~ok] if arr.ndim else arr
        raise ParameterError(f"`{name}` must be a finite number >= 0, got {_fmt(bad)}")
    return value


def check_finite(name: str, value):
    """Raise ParameterError unless every element of `value` is finite (no NaN or inf)."""
    arr = as_real(name, value)
    ok = np.isfinite(arr)
    if not np.all(ok):
        bad = arr[~ok] if arr.ndim else arr
        raise ParameterError(f"`{name}` must be finite (no NaN or inf), got {_fmt(bad)}")
    return value


def check_odd_roi(name: str, value, *, minimum: int = 1) -> int:
    """Return `value` as int, or raise unless it is an odd integer >= `minimum`."""
    try:
        ival = int(value)
        is_int = bool(ival == value)
    except (TypeError, ValueError, OverflowError):
        is_int = False
    if not is_int or ival < minimum or ival % 2 == 0:
        raise ParameterError(f"`{name}` must be an odd integer >= {minimum}, got {value!r}")
    return ival


def check_choice(name: str, value, allowed):
    """Raise ParameterError unless `value` is one of `allowed` (a value that cannot be compared is not)."""
    try:
        ok = bool(value in allowed)
    except (TypeError, ValueError):  # unhashable, or an array whose truth is ambiguous
        ok = False
    if not ok:
        raise ParameterError(f"`{name}` must be one of {sorted(map(str, allowed))}, got {value!r}")
    return value


def check_frame_shape(name: str, shape) -> tuple:
    """Return `shape` as ``(H, W)`` ints, or raise unless it is two positive integers."""
    try:
        h, w = (int(s) for s in shape)
        ok = (h, w) == tuple(shape) and h > 0 and w > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`{name}` must be two positive integers (H, W), got {shape!r}")
    return h, w


def check_points(name: str, points, dim: int = 2, *, what: str = "") -> np.ndarray:
    """Return `points` as a float (n, dim) array; a single point of shape (dim,) becomes (1, dim).

    Raises ShapeError naming `name` otherwise. `what` describes the columns in the message,
    e.g. ``"(x, y) columns"``.
    """
    a = np.asarray(points, dtype=float)
    if a.ndim == 1 and a.shape[0] == dim:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != dim:
        cols = f" with {what}" if what else ""
        raise ShapeError(f"`{name}` must have shape (n, {dim}){cols}, got {a.shape}")
    return a


def check_sigma_psf(name: str, value):
    """A PSF radius, px: a float (round PSF) or a pair (sigma_x, sigma_y) (elliptical, axis-aligned).

    A number must be finite and > 0 and is returned as a float; a pair must
    have length 2 with both finite and > 0 and is returned as a tuple of
    floats. Anything else raises ParameterError naming `name`.
    """
    if np.ndim(value) == 0:
        check_positive(name, value)
        return float(value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (2,) or not np.all(np.isfinite(arr) & (arr > 0)):
        raise ParameterError(
            f"`{name}` must be a finite number > 0 or a pair (sigma_x, sigma_y) of finite numbers > 0, got {value!r}"
        )
    return (float(arr[0]), float(arr[1]))


def check_count(name: str, value, *, minimum: int = 1) -> int:
    """An integer >= `minimum` (an iteration limit, a number of items); floats equal to an integer are accepted."""
    try:
        ok = int(value) == value and value >= minimum
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(f"`{name}` must be an integer >= {minimum}, got {_fmt(value)}")
    return int(value)
