"""A small column table: the star tables and truth tables of startrack.

A :class:`Table` is an ordered mapping of column name -> 1-D numpy array, all
of one length. It is deliberately tiny (no pandas dependency): build it from
columns, read columns by name, take rows by index or mask, sort, and read and
write CSV. Positions are (x, y) columns in pixels (0-based, integer values at
pixel centres).
"""

from __future__ import annotations

__all__ = ["Table", "to_jsonable", "atomic_write_bytes", "atomic_write_text"]

import csv
import io as _io
import os
import tempfile
from pathlib import Path

import numpy as np

from startrack.errors import ParameterError, ShapeError


class Table:
    """Ordered columns of equal length.

    Parameters
    ----------
    columns : mapping of str -> array_like, optional
        The columns; each becomes a 1-D ndarray (a copy).
    meta : dict, optional
        Free-form metadata (units, settings) carried along; not written to CSV.

    Examples
    --------
    >>> t = Table({"x": [1.0, 2.0], "y": [3.0, 4.0]})
    >>> len(t), t.colnames
    (2, ['x', 'y'])
    >>> t["x"]
    array([1., 2.])
    """

    def __init__(self, columns=None, meta=None):
        self._cols: dict[str, np.ndarray] = {}
        self.meta = dict(meta or {})
        n = None
        for name, values in (columns or {}).items():
            arr = np.array(values)
            if arr.ndim == 0:
                arr = arr.reshape(1)
            if arr.ndim != 1:
                raise ShapeError(f"column {name!r} must be 1-D, got shape {arr.shape}")
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise ShapeError(f"column {name!r} has length {len(arr)}, expected {n}")
            self._cols[str(name)] = arr

    # -- access ----------------------------------------------------------
    @property
    def colnames(self) -> list:
        return list(self._cols)

    def __len__(self) -> int:
        return len(next(iter(self._cols.values()))) if self._cols else 0

    def __contains__(self, name) -> bool:
        return name in self._cols

    def __getitem__(self, key):
        if isinstance(key, str):
            try:
                return self._cols[key]
            except KeyError:
                raise KeyError(f"no column {key!r}; columns are {self.colnames}") from None
        idx = np.asarray(key)
        if idx.ndim == 0:
            idx = idx.reshape(1)
        return Table({k: v[idx] for k, v in self._cols.items()}, self.meta)

    def __setitem__(self, name: str, values):
        arr = np.array(values)
        if arr.ndim == 0:
            arr = np.full(len(self), arr.item())
        if self._cols and len(arr) != len(self):
            raise ShapeError(f"column {name!r} has length {len(arr)}, expected {len(self)}")
        self._cols[str(name)] = arr

    def columns(self) -> dict:
        """A shallow copy of the column mapping."""
        return dict(self._cols)

    def copy(self) -> Table:
        return Table({k: v.copy() for k, v in self._cols.items()}, self.meta)

    def xy(self) -> np.ndarray:
        """(n, 2) array of the x and y columns, in pixels."""
        return np.stack([self["x"], self["y"]], axis=1).astype(float)

    def sorted(self, by: str, *, descending: bool = False) -> Table:
        """A new table sorted by column `by` (stable; NaN last)."""
        v = self[by]
        order = np.argsort(-v if descending else v, kind="stable")
        if np.issubdtype(v.dtype, np.floating):
            nan = np.isnan(v[order])
            order = np.concatenate([order[~nan], order[nan]])
        return self[order]

    def __repr__(self):
        return f"<Table {len(self)} rows: {', '.join(self.colnames)}>"

    # -- CSV -------------------------------------------------------------
    def to_csv(self, path=None) -> str | None:
        """Write CSV (header row of column names). Without `path`, return the text.

        Writes to a temporary file in the same folder and renames it, so a
        failure never leaves a half-written file.
        """
        buf = _io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.colnames)
        cols = [self._cols[c] for c in self.colnames]
        for i in range(len(self)):
            w.writerow([_fmt_cell(c[i]) for c in cols])
        text = buf.getvalue()
        if path is None:
            return text
        atomic_write_text(path, text)
        return None

    @classmethod
    def from_csv(cls, path, *, required=()) -> Table:
        """Read a CSV written by :meth:`to_csv` (numeric columns become float or int).

        Raises ParameterError naming any `required` column that is missing.
        """
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise ParameterError(f"CSV file {str(path)!r} is empty")
        header, body = rows[0], rows[1:]
        missing = [c for c in required if c not in header]
        if missing:
            raise ParameterError(f"table {str(path)!r} lacks required column(s) {missing}; it has {header}")
        cols = {}
        for j, name in enumerate(header):
            cols[name] = _parse_column([r[j] if j < len(r) else "" for r in body])
        return cls(cols)


def _fmt_cell(v):
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (np.integer,)):
        return str(int(v))
    return str(v)


def _parse_column(values):
    try:
        ints = [int(v) for v in values]
        return np.array(ints, dtype=np.int64)
    except ValueError:
        pass
    try:
        return np.array([float(v) if v != "" else np.nan for v in values], dtype=float)
    except ValueError:
        return np.array(values, dtype=object)


def atomic_write_bytes(path, data: bytes):
    """Write `data` to `path` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        # mkstemp creates 0600; give the file the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def atomic_write_text(path, text: str):
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(obj, *, nonfinite: str = "string"):
    """A copy of `obj` made of plain JSON types (dict, list, str, int, float, bool, None).

    numpy scalars and arrays become Python numbers and lists, paths and other
    objects their ``str``/``repr``. JSON has no NaN or infinity: with
    ``nonfinite="string"`` they become ``"nan"``, ``"inf"``, ``"-inf"`` (what
    sidecars and LUT metadata use, so that settings read back exactly);
    with ``nonfinite="null"`` they become None (star tables for other tools).
    """
    if nonfinite not in ("string", "null"):
        raise ParameterError(f"`nonfinite` must be 'string' or 'null', got {nonfinite!r}")
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, nonfinite=nonfinite) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, nonfinite=nonfinite) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), nonfinite=nonfinite)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        if np.isfinite(v):
            return v
        return None if nonfinite == "null" else repr(v)
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)
