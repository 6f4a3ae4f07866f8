"""The LUT type: a per-axis table from measured to true offsets, and its one inverse.

A LUT tabulates f_lu(x0) = x0 + delta_tot(x0) (paper Eq. 27): the offset an
estimator measures (per axis) for a star whose true offset from the ROI
centre pixel is x0. Applying it inverts f_lu (Eq. 28) by linear
interpolation between the nodes, with linear extrapolation along the end
segments beyond the table and no clipping (``docs/paper_notes.md``,
"Conventions"). The 2-D Gaussian is separable, so one table serves x and y.

:class:`PiecewiseLinear` is the one evaluation of such a table, used for
both directions (:meth:`Lut.invert`, :meth:`Lut.forward`) and by every user
of a LUT (``cog_lut`` included).
"""

from __future__ import annotations

__all__ = ["Lut", "PiecewiseLinear", "check_table", "first_not_increasing", "pool_axes"]

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from startrack._validate import check_odd_roi
from startrack.errors import CalibrationError, ParameterError
from startrack.flags import Flag
from startrack.lut.files import FORMAT_TAG, LUT_FORMAT_VERSION, save_pair
from startrack.table import to_jsonable


def first_not_increasing(a: np.ndarray):
    """Index i of the first pair a[i] >= a[i+1], or None when `a` is strictly increasing."""
    bad = ~(np.diff(a) > 0)
    return int(np.argmax(bad)) if bad.any() else None


def check_table(true: np.ndarray, measured: np.ndarray, what: str = "LUT"):
    """Validate a 1-D table: equal lengths >= 2, finite, both strictly increasing (else CalibrationError)."""
    if true.ndim != 1 or true.shape != measured.shape or true.size < 2:
        raise CalibrationError(
            f"{what} `true` and `measured` must be 1-D of equal length >= 2, got shapes {true.shape} and "
            f"{measured.shape}"
        )
    for name, a in (("true", true), ("measured", measured)):
        if not np.all(np.isfinite(a)):
            i = int(np.argmax(~np.isfinite(a)))
            raise CalibrationError(f"{what} `{name}` holds non-finite values (first at node {i}: {a[i]!r})")
    for name, a in (("true", true), ("measured", measured)):
        i = first_not_increasing(a)
        if i is not None:
            raise CalibrationError(
                f"{what} `{name}` is not strictly increasing between node {i} and node {i + 1}: "
                f"true offset {true[i]:.6g} -> {true[i + 1]:.6g} px, measured {measured[i]:.6g} -> "
                f"{measured[i + 1]:.6g} px; the table is not invertible there"
            )


def pool_axes(offsets) -> np.ndarray:
    """Pool x and y offsets into one 1-D sample: (n, 2) -> (2n,) as [x..., y...]; (n,) stays.

    The LUT is per axis and the same for x and y (separable PSF), so both
    axes are samples of one S-curve.
    """
    a = np.asarray(offsets, dtype=float)
    if a.ndim == 1:
        return a.copy()
    if a.ndim == 2 and a.shape[1] == 2:
        return np.concatenate([a[:, 0], a[:, 1]])
    raise ParameterError(f"offsets must have shape (n, 2) (x, y) or (n,), got {a.shape}")


class PiecewiseLinear:
    """The piecewise-linear function through nodes (xp, fp), extended linearly along its end segments.

    Between the nodes it equals ``np.interp(x, xp, fp)`` to rounding (each
    value is ``fp[j] + (x - xp[j]) * slope[j]`` on its segment j, so a node
    maps exactly to its value); beyond them it continues the first and last
    segments (no clipping). NaN stays NaN, +-inf maps to +-inf.

    Parameters
    ----------
    xp : array_like of shape (m,)
        Nodes, strictly increasing, m >= 2 (not checked here: a
        :class:`Lut` validates its table).
    fp : array_like of shape (m,)
        Values at the nodes, strictly increasing.
    max_buckets : int
        Size limit of the segment index (below).

    Notes
    -----
    The segment of each value is found by index arithmetic instead of a
    binary search: the node range is cut into buckets no wider than the
    smallest node spacing, so a bucket holds at most one node and one
    comparison finishes the search. A table whose node spacing is so uneven
    that this would take more than `max_buckets` buckets falls back to
    ``np.searchsorted`` (same results, slower).

    Examples
    --------
    >>> f = PiecewiseLinear([0.0, 1.0, 3.0], [0.0, 2.0, 3.0])
    >>> f([0.5, 2.0, 4.0, -1.0]).tolist()     # inside, inside, beyond the last node, before the first
    [1.0, 2.5, 3.5, -2.0]
    """

    def __init__(self, xp, fp, *, max_buckets: int = 200_000):
        x = np.array(xp, dtype=np.float64)
        f = np.array(fp, dtype=np.float64)
        dx = np.diff(x)
        self.x = x
        self.f = f
        self.n_seg = x.size - 1
        slope = np.diff(f) / dx
        # one extra entry: +inf lands on index n_seg and continues the last segment
        self.slope = np.append(slope, slope[-1])
        # per segment, the node where the next one starts; the last segment never advances
        self.x_next = np.append(x[1:-1], np.inf)
        self.x0 = float(x[0])
        h = float(dx.min())
        nb = int(np.floor((x[-1] - x[0]) / h)) + 1
        self.buckets = None
        if nb <= max_buckets:
            starts = self.x0 + np.arange(nb) * h
            self.buckets = np.clip(np.searchsorted(x, starts, side="right") - 1, 0, self.n_seg - 1)
            self.inv_h = 1.0 / h
            self.top = float(nb - 1)

    def segment(self, x: np.ndarray) -> np.ndarray:
        """Segment index of each value of the float64 array `x` (0 below the table, n_seg - 1 above it)."""
        if self.buckets is None:
            j = np.searchsorted(self.x, x, side="right") - 1
            return np.clip(j, 0, self.n_seg - 1, out=j)
        u = x - self.x0
        u *= self.inv_h
        np.minimum(u, self.top, out=u)
        with np.errstate(invalid="ignore"):
            b = u.astype(np.intp)  # negative or NaN: clipped to bucket 0 by take; NaN results stay NaN
        j = self.buckets.take(b, mode="clip")
        j += x >= self.x_next.take(j)
        return j

    def __call__(self, x) -> np.ndarray:
        """The function at `x` (any shape; float64 out, a scalar for a scalar)."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 0:
            return self(x.reshape(1))[0]
        j = self.segment(x)
        out = x - self.x.take(j)
        out *= self.slope.take(j)
        out += self.f.take(j)
        return out

    def outside(self, x) -> np.ndarray:
        """Boolean array: `x` below the first node or above the last (extrapolated); False for NaN."""
        x = np.asarray(x)
        with np.errstate(invalid="ignore"):
            return (x < self.x[0]) | (x > self.x[-1])


@dataclass(frozen=True, eq=False)
class Lut:
    """A per-axis lookup table from measured to true offsets.

    Parameters
    ----------
    true : ndarray of shape (m,)
        True offsets x0 of the table nodes, in pixels from the ROI centre
        pixel, strictly increasing.
    measured : ndarray of shape (m,)
        What the estimator measures at those nodes, f_lu(x0) (Eq. 27), in
        pixels; strictly increasing (the table must be invertible).
    estimator : str
        Registry name of the estimator the table corrects (e.g. ``"cog"``).
    roi : int
        ROI size k the table was made for.
    meta : dict
        Everything else (JSON-serialisable): ``psf`` (description or None
        when unknown), ``method`` ("model", "measured", "blind"),
        ``n_samples``, ``settings`` (creation settings), ``version`` (file
        format), ``created``, and method-specific entries (dropped NaN
        counts, uncertainty of a blind LUT...).

    Notes
    -----
    The same table corrects x and y. ``valid_range`` is the measured range
    the table covers; beyond it :meth:`invert` extrapolates linearly (no
    clipping; ``docs/paper_notes.md``, "Conventions").

    Examples
    --------
    >>> from startrack.lut import model_lut
    >>> from startrack.psf import PixelGaussian
    >>> lut = model_lut("cog", PixelGaussian(0.6), 3)
    >>> z = lut.forward([0.3])          # what the CoG measures at x0 = 0.3 px
    >>> round(float(lut.invert(z)[0]), 6)
    0.3
    """

    true: np.ndarray
    measured: np.ndarray
    estimator: str
    roi: int
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.array(self.true, dtype=float)
        m = np.array(self.measured, dtype=float)
        check_table(t, m)
        t.setflags(write=False)
        m.setflags(write=False)
        object.__setattr__(self, "true", t)
        object.__setattr__(self, "measured", m)
        if not isinstance(self.estimator, str) or not self.estimator:
            raise CalibrationError(f"LUT `estimator` must be a non-empty registry name, got {self.estimator!r}")
        object.__setattr__(self, "roi", check_odd_roi("roi", self.roi, minimum=3))
        meta = dict(self.meta or {})
        meta.setdefault("version", LUT_FORMAT_VERSION)
        object.__setattr__(self, "meta", meta)

    # the two directions of the table, built on first use (cached_property writes the instance
    # __dict__ directly, which a frozen dataclass allows); not pickled
    @cached_property
    def _inverse(self) -> PiecewiseLinear:
        return PiecewiseLinear(self.measured, self.true)

    @cached_property
    def _forward(self) -> PiecewiseLinear:
        return PiecewiseLinear(self.true, self.measured)

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k not in ("_inverse", "_forward")}

    # -- metadata ----------------------------------------------------------
    @property
    def valid_range(self):
        """(min, max) of the measured offsets covered by the table, in pixels."""
        return float(self.measured[0]), float(self.measured[-1])

    @property
    def true_range(self):
        """(min, max) of the true offsets of the table nodes, in pixels."""
        return float(self.true[0]), float(self.true[-1])

    @property
    def method(self) -> str:
        """How the table was made: "model", "measured", "blind" (or "unknown")."""
        return str(self.meta.get("method", "unknown"))

    @property
    def psf(self):
        """PSF description the table was made for (None when unknown, e.g. blind LUTs)."""
        return self.meta.get("psf")

    @property
    def n_samples(self) -> int:
        """Number of samples behind the table (model: phase nodes)."""
        return int(self.meta.get("n_samples", self.true.size))

    @property
    def settings(self) -> dict:
        """Creation settings (estimator settings, bins, smoothing...)."""
        return dict(self.meta.get("settings", {}))

    def __repr__(self):
        return (
            f"Lut(estimator={self.estimator!r}, roi={self.roi}, method={self.method!r}, "
            f"nodes={self.true.size}, valid_range=({self.valid_range[0]:.4f}, {self.valid_range[1]:.4f}))"
        )

    def check_compatible(self, estimator: str, roi: int):
        """Raise CalibrationError unless this LUT was made for `estimator` and `roi`."""
        if estimator != self.estimator or int(roi) != self.roi:
            raise CalibrationError(
                f"LUT made for estimator {self.estimator!r}, ROI {self.roi} cannot be applied to "
                f"estimator {estimator!r}, ROI {roi}"
            )

    # -- use ---------------------------------------------------------------
    def invert(self, measured):
        """True offsets for measured offsets (any shape), per Eq. 28; NaN stays NaN.

        Piecewise-linear between the nodes, linear extrapolation along the end
        segments beyond them (no clipping; ``docs/paper_notes.md``,
        "Conventions"). float64 out.
        """
        return self._inverse(measured)

    def forward(self, true):
        """f_lu: the measured offset for a true offset (linear interpolation, linear extrapolation).

        The exact inverse of :meth:`invert`, also beyond the table.
        """
        return self._forward(true)

    def apply(self, offsets):
        """Correct an (n, 2) array of measured (x, y) offsets; returns a new array.

        float32 input gives float32 output.
        """
        arr = np.asarray(offsets)
        out = self.invert(arr)
        return out.astype(np.float32) if arr.dtype == np.float32 else out

    def extrapolated(self, offsets) -> np.ndarray:
        """Per row of `offsets`, True where some axis lies outside `valid_range` (NaN is not outside).

        A 1-D input gives one value per element.
        """
        outside = self._inverse.outside(offsets)
        return outside.reshape(outside.shape[0], -1).any(axis=1) if outside.ndim > 1 else outside

    def apply_with_flags(self, offsets):
        """:meth:`apply` and a flag per row: ``Flag.LUT_EXTRAPOLATED`` where an axis is outside `valid_range`.

        Returns
        -------
        (corrected (n, 2), flags int64 (n,))
        """
        arr = np.asarray(offsets)
        out = self.apply(arr)
        return out, np.where(self.extrapolated(arr), int(Flag.LUT_EXTRAPOLATED), 0).astype(np.int64)

    def error_against(self, reference: Lut, x_range=(-0.5, 0.5), n: int = 1001) -> np.ndarray:
        """Position error of this LUT where `reference` is right, on a grid of true offsets.

        For true offsets x0 on `n` points of `x_range`, the estimator measures
        ``reference.forward(x0)``; this LUT turns that into ``self.invert(...)``.
        Returns ``self.invert(reference.forward(x0)) - x0`` in pixels (n,).
        """
        x0 = np.linspace(x_range[0], x_range[1], int(n))
        return self.invert(reference.forward(x0)) - x0

    # -- files -------------------------------------------------------------
    def _header(self) -> dict:
        return {
            "format": FORMAT_TAG,
            "version": LUT_FORMAT_VERSION,
            "kind": "lut",
            "estimator": self.estimator,
            "roi": self.roi,
            "n_nodes": int(self.true.size),
            "valid_range": list(self.valid_range),
            "true_range": list(self.true_range),
            "meta": to_jsonable({k: v for k, v in self.meta.items() if k != "version"}),
        }

    def save(self, path) -> tuple:
        """Write ``<path>.npz`` (table) and ``<path>.json`` (metadata, checksum), atomically.

        Parameters
        ----------
        path : str or Path
            File name with or without the ``.npz``/``.json`` suffix.

        Returns
        -------
        (npz_path, json_path)

        Notes
        -----
        Each file is written to a temporary file in the same folder and
        renamed (:func:`startrack.table.atomic_write_bytes`), so a failure
        never leaves a half-written file. The JSON holds a SHA-256 checksum
        of the table arrays and the metadata: a table or metadata edited
        afterwards, or a pair of files from two different saves, is refused
        by :func:`startrack.lut.load_lut`.
        """
        return save_pair(path, {"true": self.true, "measured": self.measured}, self._header())
