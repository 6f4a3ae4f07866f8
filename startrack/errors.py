"""Exception classes of startrack.

Every error the library raises on purpose is a :class:`StartrackError`, and
each subclass also derives from the matching builtin so that callers who catch
``ValueError`` or ``OSError`` keep working. The project never raises a bare
builtin of its own.
"""

from __future__ import annotations

__all__ = [
    'StartrackError', 'ParameterError', 'ShapeError', 'CalibrationError', 'FrameError', 'CatalogError', 'StudyError',
    'SolveError',
]


class StartrackError(Exception):
    """Base class of every error raised by startrack."""


class ParameterError(StartrackError, ValueError):
    """A parameter has a value outside what is allowed.

    The message names the parameter, the value received and what is allowed.
    """


class ShapeError(ParameterError):
    """An array has the wrong number of dimensions or the wrong shape."""


class CalibrationError(StartrackError, ValueError):
    """A lookup table is invalid, corrupt, or applied to data it was not made for."""


class FrameError(StartrackError, ValueError):
    """A frame cannot be read or processed (wrong dimensions, unreadable file)."""


class CatalogError(StartrackError, ValueError):
    """A star catalogue file is corrupt, truncated or of an unknown format."""


class StudyError(StartrackError, RuntimeError):
    """A Monte Carlo study cannot run or resume (bad grid, mixed outputs, scheduler down)."""


class SolveError(StartrackError, RuntimeError):
    """Star identification or attitude determination cannot be attempted."""
