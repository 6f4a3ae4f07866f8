"""A small column table: the star tables and truth tables of startrack.

A :class:`Table` is an ordered mapping of column name -> 1-D numpy array, all
of one length. It is deliberately tiny (no pandas dependency): build it from
columns, read columns by name, take rows by index or mask, sort, and read and
write CSV. Positions are (x, y) columns in pixels (0-based, integer values at
pixel centres).

It converts to and from the tables of the ecosystem: ``astropy.table.Table``
/ ``QTable`` (:meth:`Table.to_astropy`, :meth:`Table.from_astropy`), pandas
``DataFrame`` (:meth:`Table.to_pandas`, :meth:`Table.from_pandas`), ECSV and
FITS binary tables (:meth:`Table.write`, :meth:`Table.read`). Units come from
the column names (:func:`column_unit`): ``x``, ``y`` and ``*_px`` are pixels,
``*_e`` electrons, ``*_deg``, ``*_arcsec``, ``*_rad`` angles, ...; a unit in
``meta["units"]`` overrides the name. astropy and pandas are imported only
by the functions that use them (the ``[fits]`` and ``[pandas]`` extras).
"""

from __future__ import annotations

__all__ = ["Table", "to_jsonable", "atomic_write_bytes", "atomic_write_text", "column_unit", "UNIT_SUFFIXES",
           "UNIT_NAMES", "TABLE_FORMATS"]

import csv
import io as _io
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from startrack.errors import ParameterError, ShapeError

#: unit (astropy's generic string) of a column from its name's suffix, longest suffix first
UNIT_SUFFIXES = (
    ("_e_per_adu", "electron / adu"), ("_arcsec", "arcsec"), ("_deg", "deg"), ("_rad", "rad"), ("_px", "pix"),
    ("_adu", "adu"), ("_kms", "km / s"), ("_mm", "mm"), ("_um", "um"), ("_ms", "ms"), ("_s", "s"), ("_e", "electron"),
)
#: unit of the columns known by name (the star, truth, match and catalogue tables)
UNIT_NAMES = {
    "x": "pix", "y": "pix", "roi_x": "pix", "roi_y": "pix", "x_pred": "pix", "y_pred": "pix", "truth_x": "pix",
    "truth_y": "pix", "err_x": "pix", "err_y": "pix", "sigma_x": "pix", "sigma_y": "pix", "peak": "electron",
    "phi_x": "rad", "phi_y": "rad", "ra": "rad", "dec": "rad", "pm_ra": "rad / yr", "pm_dec": "rad / yr",
    "mag": "mag", "cat_mag": "mag", "ux": "", "uy": "", "uz": "", "snr": "",
}
#: file formats of :meth:`Table.write` / :meth:`Table.read` (by suffix when not given)
TABLE_FORMATS = {"csv": (".csv",), "ecsv": (".ecsv",), "fits": (".fits", ".fit", ".fts"), "json": (".json",)}


def column_unit(name: str, meta=None) -> str | None:
    """Unit of column `name` (astropy's generic string, "" dimensionless), or None when the name implies none.

    ``meta["units"][name]`` wins when given; then the known names
    (:data:`UNIT_NAMES`: ``x``, ``y``, ``ra``, ``mag``, ...), then the suffix
    (:data:`UNIT_SUFFIXES`: ``_px``, ``_e``, ``_deg``, ``_arcsec``, ...).

    Examples
    --------
    >>> column_unit("flux_e"), column_unit("x"), column_unit("residual_arcsec"), column_unit("flags")
    ('electron', 'pix', 'arcsec', None)
    """
    units = (meta or {}).get("units") or {}
    if name in units:
        return units[name]
    if name in UNIT_NAMES:
        return UNIT_NAMES[name]
    for suffix, unit in UNIT_SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return unit
    return None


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

    def unit(self, name: str) -> str | None:
        """Unit of column `name` (see :func:`column_unit`)."""
        self[name]
        return column_unit(name, self.meta)

    # -- astropy and pandas ----------------------------------------------
    def to_astropy(self, *, quantity: bool = False):
        """An ``astropy.table.Table`` (``QTable`` with `quantity`) of the columns, with their units.

        Units come from the column names (:meth:`unit`); the ``flags`` column
        (int64 bits of :mod:`startrack.flags`) gets a description. ``meta`` is
        carried along as plain JSON types. Needs astropy.
        """
        at = _astropy_table()
        t = (at.QTable if quantity else at.Table)(meta=_plain_meta(self.meta))
        import astropy.units as u

        for name in self.colnames:
            arr = _out_array(self._cols[name])
            unit = self.unit(name)
            if unit is not None and unit != "" and arr.dtype.kind in "iuf":
                if quantity:
                    t[name] = u.Quantity(arr, u.Unit(unit), dtype=arr.dtype)
                else:
                    t[name] = at.Column(arr, unit=unit)
            else:
                t[name] = arr
            if name == "flags":
                t[name].info.description = "bit flags (startrack.flags)"
        return t

    @classmethod
    def from_astropy(cls, table) -> Table:
        """A Table from an ``astropy.table.Table`` or ``QTable`` (the inverse of :meth:`to_astropy`).

        Quantity columns and columns with a unit are converted to the unit the
        column's name implies (:func:`column_unit`: ``x`` in pixels, ``ra`` in
        radians, ``flux_e`` in electrons, ...); columns without an implied
        unit keep their values and their unit goes to ``meta["units"]``.
        Masked values become NaN (float) or stay as filled (others).

        Raises
        ------
        ParameterError
            A column's unit cannot be converted to the one its name implies
            (e.g. ``x`` in mm), or `table` is not an astropy table.
        """
        if not hasattr(table, "colnames") or not hasattr(table, "columns"):
            raise ParameterError(f"`table` must be an astropy Table or QTable, got {type(table).__name__}")
        import astropy.units as u

        # a FITS table of ours keeps its meta as JSON in STMETA (the header's other keywords are FITS structure)
        meta = json.loads(table.meta["STMETA"]) if "STMETA" in table.meta else dict(table.meta)
        units = dict(meta.get("units") or {})
        meta.pop("units", None)
        cols = {}
        for name in table.colnames:
            col = table[name]
            unit = getattr(col, "unit", None)
            values = col.value if isinstance(col, u.Quantity) else col
            if hasattr(values, "mask") and np.any(getattr(values, "mask", False)):
                kind = np.asarray(values).dtype.kind
                values = values.filled(np.nan) if kind == "f" else values.filled()
            arr = _in_array(np.asarray(values))
            if isinstance(unit, u.UnrecognizedUnit):
                unit = u.Unit(str(unit), parse_strict="silent")
            want = column_unit(name)
            convert = unit is not None and unit != u.dimensionless_unscaled and want not in (None, "")
            if convert and unit != u.Unit(want):
                try:
                    arr = (arr * unit).to_value(u.Unit(want), equivalencies=u.dimensionless_angles())
                except u.UnitConversionError:
                    raise ParameterError(f"column {name!r} is in {unit}, which does not convert to {want} "
                                         "(the unit its name implies)") from None
            elif unit is not None and unit != u.dimensionless_unscaled and want is None:
                units[name] = unit.to_string()
            cols[name] = arr
        if units:
            meta["units"] = units
        return cls(cols, meta)

    def to_pandas(self):
        """A pandas ``DataFrame`` of the columns (dtypes kept); ``attrs["units"]`` holds the units. Needs pandas."""
        pd = _pandas()
        df = pd.DataFrame({name: _out_array(self._cols[name]) for name in self.colnames})
        df.attrs["units"] = {n: u for n in self.colnames if (u := self.unit(n)) is not None}
        df.attrs["meta"] = _plain_meta(self.meta)
        return df

    @classmethod
    def from_pandas(cls, df) -> Table:
        """A Table from a pandas ``DataFrame`` (the inverse of :meth:`to_pandas`; the index is dropped)."""
        if not hasattr(df, "columns") or not hasattr(df, "to_numpy"):
            raise ParameterError(f"`df` must be a pandas DataFrame, got {type(df).__name__}")
        meta = dict(df.attrs.get("meta") or {})
        units = {k: v for k, v in (df.attrs.get("units") or {}).items() if column_unit(k) != v}
        if units:
            meta["units"] = {**(meta.get("units") or {}), **units}
        cols = {}
        for name in df.columns:
            s = df[name]
            arr = s.to_numpy()
            if arr.dtype.kind == "O":
                vals = arr.tolist()
                if all(isinstance(v, str) for v in vals):
                    arr = np.array(vals, dtype=str)
            cols[str(name)] = arr
        return cls(cols, meta)

    # -- files -----------------------------------------------------------
    def write(self, path, *, format: str | None = None) -> None:
        """Write the table as CSV, ECSV, a FITS binary table or JSON (atomically: temporary file and rename).

        Parameters
        ----------
        path : str or Path
        format : {"csv", "ecsv", "fits", "json"}, optional
            Default from the suffix (.csv, .ecsv, .fits/.fit/.fts, .json).

        ECSV and FITS keep every column's dtype and unit and the metadata
        (FITS: as JSON in the ``STMETA`` keyword); both need astropy. JSON is
        ``{"columns": [{"name", "dtype", "unit"}], "rows": [...], "meta"}``
        with NaN as null.
        """
        fmt = _table_format(path, format)
        if Path(path).is_dir():
            raise ParameterError(f"`path` {str(path)!r} is a folder; give a file name")
        if fmt == "fits":
            atomic_write_bytes(path, self._fits_bytes())
        else:
            atomic_write_text(path, self.dumps(fmt))

    def dumps(self, format: str = "csv") -> str:
        """The text of :meth:`write` for a text format ("csv", "json" or "ecsv")."""
        if format == "csv":
            return self.to_csv()
        if format == "json":
            return json.dumps(self._json_doc(), indent=1) + "\n"
        if format == "ecsv":
            buf = _io.StringIO()
            self.to_astropy().write(buf, format="ascii.ecsv")
            return buf.getvalue()
        raise ParameterError(f"`format` must be 'csv', 'json' or 'ecsv' (text), got {format!r}")

    @classmethod
    def read(cls, path, *, format: str | None = None) -> Table:
        """Read a table written by :meth:`write` (or any ECSV / FITS table astropy reads; the first table HDU)."""
        fmt = _table_format(path, format)
        if fmt == "csv":
            return cls.from_csv(path)
        if fmt == "json":
            with open(path, encoding="utf-8") as fh:
                doc = json.load(fh)
            if not isinstance(doc, dict) or "columns" not in doc or "rows" not in doc:
                raise ParameterError(f"JSON file {str(path)!r} is not a table (no 'columns' and 'rows')")
            cols = {}
            for c in doc["columns"]:
                vals = [r.get(c["name"]) for r in doc["rows"]]
                dt = np.dtype(c.get("dtype", "float64"))
                if dt.kind == "f":
                    vals = [np.nan if v is None else v for v in vals]
                cols[c["name"]] = np.array(vals, dtype=dt)
            return cls(cols, doc.get("meta") or {})
        at = _astropy_table()
        import astropy.units as u

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", u.UnitsWarning)  # 'electron' is not a FITS-standard unit string
            t = at.Table.read(path, format="ascii.ecsv" if fmt == "ecsv" else "fits")
        return cls.from_astropy(t)

    def _json_doc(self) -> dict:
        cols = [{"name": n, "dtype": _out_array(self._cols[n]).dtype.str.lstrip("<>=|"), "unit": self.unit(n)}
                for n in self.colnames]
        data = [to_jsonable(_out_array(self._cols[n]), nonfinite="null") for n in self.colnames]
        rows = [dict(zip(self.colnames, vals)) for vals in zip(*data)] if self.colnames else []
        return {"columns": cols, "rows": rows, "meta": to_jsonable(self.meta, nonfinite="null")}

    def _fits_bytes(self) -> bytes:
        _astropy_table()
        from astropy.io import fits

        t = self.to_astropy()
        units = {n: t[n].unit for n in t.colnames}
        for n in t.colnames:
            t[n].unit = None
        meta = dict(t.meta)
        t.meta = {}
        hdu = fits.table_to_hdu(t)
        for n, unit in units.items():
            if unit is not None:
                hdu.columns[n].unit = unit.to_string()
        hdu.header["EXTNAME"] = "TABLE"
        hdu.header["STMETA"] = json.dumps(meta)
        buf = _io.BytesIO()
        fits.HDUList([fits.PrimaryHDU(), hdu]).writeto(buf)
        return buf.getvalue()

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


def _astropy_table():
    try:
        import astropy.table as at
    except ImportError as exc:  # pragma: no cover - astropy is in the test extra
        raise ParameterError("astropy tables need astropy: pip install 'startrack[fits]'") from exc
    return at


def _pandas():
    try:
        import pandas as pd
    except ImportError as exc:
        raise ParameterError("pandas tables need pandas: pip install 'startrack[pandas]'") from exc
    return pd


def _table_format(path, format):
    if format is not None:
        if format not in TABLE_FORMATS:
            raise ParameterError(f"`format` must be one of {list(TABLE_FORMATS)}, got {format!r}")
        return format
    suffix = Path(str(path)).suffix.lower()
    for fmt, suffixes in TABLE_FORMATS.items():
        if suffix in suffixes:
            return fmt
    raise ParameterError(f"`path` {str(path)!r}: unknown table suffix {suffix!r}; give `format` "
                         f"({', '.join(TABLE_FORMATS)}) or one of {[s for v in TABLE_FORMATS.values() for s in v]}")


def _out_array(arr: np.ndarray) -> np.ndarray:
    """A column for other tools: object columns of strings become str, others stay."""
    if arr.dtype.kind == "O":
        vals = arr.tolist()
        if all(isinstance(v, str) for v in vals):
            return np.array(vals, dtype=str)
        return np.array([str(v) for v in vals], dtype=str)
    return arr


def _in_array(arr: np.ndarray) -> np.ndarray:
    """A column read from another tool: native byte order, bytes decoded to str."""
    if arr.dtype.kind == "S":
        return np.char.decode(arr, "utf-8")
    if arr.dtype.byteorder not in ("=", "|"):
        return arr.astype(arr.dtype.newbyteorder("="))
    return arr


def _plain_meta(meta: dict) -> dict:
    return to_jsonable(dict(meta), nonfinite="string")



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
