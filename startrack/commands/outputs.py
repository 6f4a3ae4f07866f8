"""Table outputs shared by the commands: ``--csv``, ``--json``, ``--ecsv``, ``--fits-table``, and FITS files.

A command adds the options it offers with :func:`add_table_outputs`, checks
them with the rest of its files before any work (:func:`table_outputs`, to
give to :func:`startrack.commands.paths.check_outputs`), and writes its table
to each of them with :func:`write_table_outputs`. The formats
(:meth:`startrack.table.Table.write`): CSV (header of column names), JSON
(``columns`` with name, dtype and unit, ``rows``, ``meta``; NaN as null),
ECSV and a FITS binary table (dtypes, units from the column names and the
metadata kept; read back by astropy, TOPCAT, pandas through astropy).

Output safety is :mod:`startrack.commands.paths`: an output may not be an
input nor a folder, and replaces only a file of its own kind (a FITS table
a FITS table, a header-only WCS file a header-only WCS file).
"""

from __future__ import annotations

__all__ = ["TABLE_OPTIONS", "add_table_outputs", "table_outputs", "write_table_outputs", "fits_output",
           "fits_layout"]

import sys

from startrack.commands.paths import check_output
from startrack.errors import ParameterError
from startrack.table import Table

#: format -> (option, destination name in args, whether '-' (stdout) is allowed)
TABLE_OPTIONS = {
    "csv": ("--csv", "csv", True),
    "json": ("--json", "json", True),
    "ecsv": ("--ecsv", "ecsv", True),
    "fits": ("--fits-table", "fits_table", False),
}
_FORMAT_NAMES = {"csv": "CSV", "json": "JSON (columns, rows, meta)", "ecsv": "ECSV (astropy: dtypes, units, meta)",
                 "fits": "a FITS binary table (dtypes, units, meta)"}
_BLOCK = 2880


def add_table_outputs(parser, *, what: str = "the star table", formats=("csv", "json", "ecsv", "fits")) -> None:
    """Add ``--csv``, ``--json``, ``--ecsv`` and ``--fits-table`` (those of `formats`) to `parser`.

    Parameters
    ----------
    parser : argparse parser or argument group
    what : str
        What is written, for the help ("the star table", "the matched stars").
    formats : iterable of {"csv", "json", "ecsv", "fits"}
        The options to add (a command with its own ``--json`` leaves "json" out).
    """
    for fmt in formats:
        if fmt not in TABLE_OPTIONS:
            raise ParameterError(f"`formats` must be among {list(TABLE_OPTIONS)}, got {fmt!r}")
        opt, dest, std = TABLE_OPTIONS[fmt]
        parser.add_argument(opt, dest=dest, default=None, metavar="FILE",
                            help=f"write {what} as {_FORMAT_NAMES[fmt]}" + (" ('-' = stdout)" if std else ""))


def fits_layout(path) -> str | None:
    """What a FITS file holds: "table" (empty primary HDU, then a binary table), "header" (a header without
    data or extensions, as a WCS file), "image" (other FITS), or None (not a FITS file, or missing)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8 * _BLOCK)
    except OSError:
        return None
    if not head.startswith(b"SIMPLE  ="):
        return None
    cards = [head[i:i + 80].decode("ascii", "replace") for i in range(0, len(head), 80)]
    naxis, end = None, None
    for i, c in enumerate(cards):
        if c.startswith("NAXIS   ="):
            try:
                naxis = int(c[10:30].split("/")[0])
            except ValueError:
                return "image"
        if c.startswith("END") and c[3:].strip() == "":
            end = i
            break
    if end is None or naxis != 0:
        return "image"
    nxt = (end // 36 + 1) * 36 * 80
    rest = head[nxt:nxt + 80]
    if not rest:
        return "header"
    return "table" if rest.startswith(b"XTENSION= 'BINTABLE'") else "image"


def fits_output(path, option: str, layout: str) -> tuple:
    """An entry for :func:`startrack.commands.paths.check_outputs`: a FITS file of `layout` ("table", "header"
    or "image") at `path`, which may replace only a FITS file of the same layout (and never an input)."""
    if layout == "image":
        return (option, path, "frame", False)
    # file_kind calls every FITS file a frame: one of this layout is a previous output of the same kind
    return (option, path, "frame" if fits_layout(path) == layout else f"fits-{layout}", False)


def table_outputs(args, *, formats=("csv", "json", "ecsv", "fits"), csv_kind: str = "stars-csv") -> list:
    """The table outputs given on the command line, as entries for :func:`startrack.commands.paths.check_outputs`.

    Parameters
    ----------
    args : argparse.Namespace
        With the attributes :func:`add_table_outputs` added (absent ones are skipped).
    formats : iterable of str
        The formats the command added with :func:`add_table_outputs`.
    csv_kind : str
        The file kind the CSV is (``stars-csv`` for a star table, ``text`` otherwise).
    """
    out = []
    for fmt, (opt, dest, std) in TABLE_OPTIONS.items():
        path = getattr(args, dest, None)
        if path is None or fmt not in formats:
            continue
        if fmt == "fits":
            if str(path) == "-":
                raise ParameterError(f"`{opt}` writes a binary FITS file; give a file name, not '-'")
            out.append(fits_output(path, opt, "table"))
        else:
            out.append((opt, path, {"csv": csv_kind, "json": "json", "ecsv": "text"}[fmt], std))
    return out


def write_table_outputs(args, table: Table, *, formats=("csv", "json", "ecsv", "fits"), inputs=(),
                        csv_kind: str = "stars-csv") -> list:
    """Write `table` to every table output given in `args` (of `formats`); the files written.

    Each output is checked again just before it is written
    (:func:`startrack.commands.paths.check_output`: not an input, not a
    folder, not a file of another kind), then written atomically.
    """
    written = []
    for opt, path, kind, std in table_outputs(args, formats=formats, csv_kind=csv_kind):
        fmt = next(f for f, (o, _, _) in TABLE_OPTIONS.items() if o == opt)
        check_output(path, opt, kind, inputs=inputs, stdout=std)
        if std and str(path) == "-":
            sys.stdout.write(table.dumps(fmt))
            continue
        table.write(path, format=fmt)
        written.append(path)
    return written
