"""The memory guard: requests whose arrays would not fit are refused before anything is allocated.

Functions that allocate in proportion to their arguments (a frame of
``shape``, ``n`` random stars, a study's trials, a LUT's nodes, the grid of
the Cramer-Rao bound) first estimate the bytes they would hold at their peak
and call :func:`check_memory`, which raises :class:`~startrack.errors.ParameterError`
naming the request, the estimate and the limit when the estimate is larger.

The limit is, in this order:

1. the value given to :func:`set_memory_limit` in this process;
2. the environment variable ``STARTRACK_MAX_MEMORY_GB`` (decimal gigabytes,
   1 GB = 1e9 bytes; e.g. ``STARTRACK_MAX_MEMORY_GB=32``);
3. :data:`DEFAULT_MAX_MEMORY_GB`, 4 GB.

The estimates are rough upper bounds (within a factor of about 2 of the real
peak), good enough to refuse a request that is off by orders of magnitude in
well under a second, not to fill the machine to the last byte.

Examples
--------
>>> check_memory("a test array", 8 * 1000)
8000.0
>>> previous = set_memory_limit(1e-6)
>>> check_memory("a test array of 8000 bytes", 8 * 1000)
Traceback (most recent call last):
...
startrack.errors.ParameterError: a test array of 8000 bytes would need about 8 kB of memory; the limit is 1 kB \
(set by startrack.limits.set_memory_limit; change it with the environment variable STARTRACK_MAX_MEMORY_GB or \
startrack.limits.set_memory_limit(gb))
>>> _ = set_memory_limit(previous)
"""

from __future__ import annotations

__all__ = [
    "DEFAULT_MAX_MEMORY_GB",
    "MEMORY_ENV_VAR",
    "memory_limit_bytes",
    "set_memory_limit",
    "check_memory",
    "format_bytes",
    "array_bytes",
]

import math
import os

from startrack.errors import ParameterError

#: the default memory limit of a single request, decimal GB (1 GB = 1e9 bytes)
DEFAULT_MAX_MEMORY_GB = 4.0
#: environment variable that overrides the default limit, decimal GB
MEMORY_ENV_VAR = "STARTRACK_MAX_MEMORY_GB"

#: the process-wide limit set by set_memory_limit, GB (None: use the environment or the default)
_override = {"gb": None}


def _as_gb(name: str, value) -> float:
    """`value` as a float number of GB > 0 (inf allowed), or ParameterError naming `name`."""
    try:
        gb = float(value)
        ok = not isinstance(value, bool) and gb > 0  # NaN fails the comparison
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"{name} must be a number of GB > 0 (inf for no limit), got {value!r}")
    return gb


def _limit():
    """(limit in bytes, where it comes from)."""
    if _override["gb"] is not None:
        return _override["gb"] * 1e9, "set by startrack.limits.set_memory_limit"
    text = os.environ.get(MEMORY_ENV_VAR, "").strip()
    if text:
        gb = _as_gb(f"the environment variable {MEMORY_ENV_VAR}", text)
        return gb * 1e9, f"from {MEMORY_ENV_VAR}={text}"
    return DEFAULT_MAX_MEMORY_GB * 1e9, "the default"


def memory_limit_bytes() -> float:
    """The current limit of one request, bytes (may be ``inf``); see the module docstring for its source.

    Raises
    ------
    ParameterError
        ``STARTRACK_MAX_MEMORY_GB`` is set to something that is not a number > 0.
    """
    return _limit()[0]


def set_memory_limit(gb):
    """Set the memory limit of one request for this process, in decimal GB; return the previous setting.

    Parameters
    ----------
    gb : float or None
        The limit, GB (> 0; ``float("inf")`` turns the guard off). None goes
        back to ``STARTRACK_MAX_MEMORY_GB`` or the default.

    Returns
    -------
    float or None
        The previous value given to this function (None if there was none),
        so that ``set_memory_limit(previous)`` restores it.
    """
    previous = _override["gb"]
    _override["gb"] = None if gb is None else _as_gb("`gb`", gb)
    return previous


def format_bytes(n: float) -> str:
    """A byte count in decimal units: ``'8 kB'``, ``'57.6 GB'``, ``'3.7e+04 PB'``."""
    if not math.isfinite(n):
        return "unlimited" if n > 0 else str(n)
    for unit, scale in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            v = n / scale
            return f"{v:.3g} {unit}" if v < 1e4 else f"{v:.2g} {unit}"
    return f"{n:.0f} bytes"


def array_bytes(*dims, itemsize: int = 8) -> int:
    """Bytes of an array with dimensions `dims` and `itemsize` bytes per element (exact Python int, no overflow).

    >>> array_bytes(40000, 40000)
    12800000000
    """
    return math.prod(int(d) for d in dims) * int(itemsize)


def check_memory(what: str, n_bytes, *, hint: str = ""):
    """Raise ParameterError when a request would need more than the memory limit; else return `n_bytes`.

    Parameters
    ----------
    what : str
        The request, naming the parameters and values that set its size,
        e.g. ``"render of `shape`=(40000, 40000)"``.
    n_bytes : int or float
        Estimated peak bytes of the request.
    hint : str, optional
        What the user can change instead, appended to the message.

    Returns
    -------
    float
        `n_bytes`, as a float.

    Raises
    ------
    ParameterError
        "<what> would need about <n> of memory; the limit is <limit> (...); <hint>".
    """
    limit, source = _limit()
    try:
        n_bytes = float(n_bytes)
    except OverflowError:  # a Python int beyond the float range
        n_bytes = math.inf
    if not n_bytes <= limit:  # also refuses a NaN estimate
        extra = f"; {hint}" if hint else ""
        need = f"about {format_bytes(n_bytes)}" if math.isfinite(n_bytes) else "more than 1e308 bytes"
        raise ParameterError(
            f"{what} would need {need} of memory; the limit is {format_bytes(limit)} "
            f"({source}; change it with the environment variable {MEMORY_ENV_VAR} or "
            f"startrack.limits.set_memory_limit(gb)){extra}"
        )
    return n_bytes
