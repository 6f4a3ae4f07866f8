"""Exposure timing: when a frame (and, with a rolling shutter, each of its rows) collects light.

An :class:`Exposure` starts at ``start_s`` and lasts ``length_s``. With a
global shutter (``readout_s = 0``) every row collects light during
``[start_s, start_s + length_s]``. With a rolling shutter the rows start one
after the other: ``readout_s`` is the readout time of the whole frame, the
line time is ``readout_s / n_rows``, and row r (0 = top) collects light during

    [start_s + r * readout_s / n_rows,  start_s + r * readout_s / n_rows + length_s].

For a continuous row coordinate y (px, pixel centres at integers) the same
formula with r = y gives the row's mid-exposure time
``start_s + y * readout_s / n_rows + length_s / 2``.
"""

from __future__ import annotations

__all__ = ["Exposure", "frame_times", "frame_exposures"]

import math

import numpy as np

from startrack._validate import as_real, check_count
from startrack.errors import ParameterError


def _scalar(name, value, kind="nonnegative", *, allow_none=False, unit="s"):
    """One finite float; `kind` "positive" (> 0), "nonnegative" (>= 0) or "any"."""
    if value is None and allow_none:
        return None
    arr = as_real(name, value)
    x = float(arr) if arr.ndim == 0 else math.nan
    ok = math.isfinite(x) and (x > 0 if kind == "positive" else x >= 0 if kind == "nonnegative" else True)
    if not ok:
        what = {"positive": " > 0", "nonnegative": " >= 0", "any": ""}[kind]
        raise ParameterError(f"`{name}` must be one finite number{what} ({unit}), got {value!r}")
    return x


class Exposure:
    """When a frame collects light (immutable).

    Parameters
    ----------
    length_s : float
        Exposure of each row, s, > 0.
    start_s : float
        Start of the first row's exposure, s.
    readout_s : float
        Rolling-shutter readout time of the whole frame, s, >= 0 (0: global
        shutter); the line time is ``readout_s / n_rows``.
    frame_interval_s : float, optional
        Time between frames (1 / fps), s; when given, `length_s` and
        `readout_s` must not exceed it.

    Raises
    ------
    ParameterError
        An exposure <= 0, a readout < 0, non-finite values, or an exposure or
        readout longer than the frame interval.
    """

    __slots__ = ("length_s", "start_s", "readout_s", "frame_interval_s")

    def __init__(self, length_s: float, start_s: float = 0.0, readout_s: float = 0.0, frame_interval_s=None):
        length = _scalar("length_s", length_s, "positive")
        start = _scalar("start_s", start_s, "any")
        readout = _scalar("readout_s", readout_s)
        interval = _scalar("frame_interval_s", frame_interval_s, "positive", allow_none=True)
        if interval is not None:
            if length > interval:
                raise ParameterError(
                    f"`length_s` = {length!r} s is longer than the frame interval {interval!r} s "
                    f"(at most 1 / fps = {interval!r} s)")
            if readout > interval:
                raise ParameterError(
                    f"`readout_s` = {readout!r} s is longer than the frame interval {interval!r} s "
                    f"(the rows of one frame must be read before the next frame starts)")
        for k, v in (("length_s", length), ("start_s", start), ("readout_s", readout),
                     ("frame_interval_s", interval)):
            object.__setattr__(self, k, v)

    def __setattr__(self, name, value):
        raise AttributeError("Exposure is immutable")

    def __delattr__(self, name):
        raise AttributeError("Exposure is immutable")

    @property
    def rolling(self) -> bool:
        """True for a rolling shutter (``readout_s > 0``)."""
        return self.readout_s > 0

    @property
    def mid_s(self) -> float:
        """Mid-exposure time of the first row (of every row with a global shutter), s."""
        return self.start_s + 0.5 * self.length_s

    @property
    def end_s(self) -> float:
        """End of the first row's exposure, s."""
        return self.start_s + self.length_s

    def line_time_s(self, n_rows: int) -> float:
        """Delay between the starts of consecutive rows, s: ``readout_s / n_rows``."""
        return self.readout_s / check_count("n_rows", n_rows)

    def row_start_s(self, y, n_rows: int) -> np.ndarray:
        """Start of the exposure of row coordinate(s) `y` (px, may be fractional), s."""
        return self.start_s + np.asarray(y, dtype=float) * self.line_time_s(n_rows)

    def row_mid_s(self, y, n_rows: int) -> np.ndarray:
        """Mid-exposure time of row coordinate(s) `y` (px), s."""
        return self.row_start_s(y, n_rows) + 0.5 * self.length_s

    def last_end_s(self, n_rows: int) -> float:
        """End of the exposure of the last row (n_rows - 1), s."""
        return float(self.row_start_s(n_rows - 1, n_rows)) + self.length_s

    def replace(self, **changes) -> Exposure:
        """A copy with some fields changed (checked again)."""
        d = {k: getattr(self, k) for k in self.__slots__}
        unknown = set(changes) - set(d)
        if unknown:
            raise ParameterError(f"Exposure has no field(s) {sorted(unknown)}; it has {list(d)}")
        d.update(changes)
        return Exposure(**d)

    def describe(self) -> dict:
        """Plain-JSON description (:meth:`from_dict` rebuilds it)."""
        return {"length_s": self.length_s, "start_s": self.start_s, "readout_s": self.readout_s,
                "frame_interval_s": self.frame_interval_s}

    @classmethod
    def from_dict(cls, d: dict) -> Exposure:
        """The exposure of a :meth:`describe` dict."""
        if not isinstance(d, dict) or "length_s" not in d:
            raise ParameterError(f"`d` must be an Exposure.describe() dict with 'length_s', got {d!r:.80}")
        return cls(d["length_s"], d.get("start_s", 0.0), d.get("readout_s", 0.0), d.get("frame_interval_s"))

    def __reduce__(self):
        return (Exposure, (self.length_s, self.start_s, self.readout_s, self.frame_interval_s))

    def __eq__(self, other):
        return isinstance(other, Exposure) and self.describe() == other.describe()

    def __hash__(self):
        return hash(tuple(self.describe().values()))

    def __repr__(self):
        extra = "" if self.frame_interval_s is None else f", frame_interval_s={self.frame_interval_s!r}"
        return (f"Exposure(length_s={self.length_s!r}, start_s={self.start_s!r}, readout_s={self.readout_s!r}"
                f"{extra})")


def frame_times(n_frames: int, fps: float, t0_s: float = 0.0) -> np.ndarray:
    """Start times (n_frames,) of frames taken at `fps` frames per second from `t0_s`, s.

    Examples
    --------
    >>> frame_times(3, 10.0).tolist()
    [0.0, 0.1, 0.2]
    """
    n = check_count("n_frames", n_frames, minimum=0)
    rate = _scalar("fps", fps, "positive", unit="frames/s")
    t0 = _scalar("t0_s", t0_s, "any")
    return t0 + np.arange(n) / rate


def frame_exposures(n_frames: int, fps: float, length_s: float, *, readout_s: float = 0.0,
                    t0_s: float = 0.0) -> list:
    """One :class:`Exposure` per frame at `fps`, each checked against the frame interval 1 / fps.

    Raises
    ------
    ParameterError
        `length_s` or `readout_s` longer than 1 / fps, or any bad value.
    """
    rate = _scalar("fps", fps, "positive", unit="frames/s")
    interval = 1.0 / rate
    first = Exposure(length_s, t0_s, readout_s, interval)  # checks before the list is made
    return [first.replace(start_s=float(t)) for t in frame_times(n_frames, rate, first.start_s)]
