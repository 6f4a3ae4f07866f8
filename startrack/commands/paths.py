"""Checks of the files a command reads and writes, made before any work starts.

A command names its inputs and outputs; these functions refuse, as a
:class:`~startrack.errors.ParameterError` naming the option, the path and
what is allowed:

- an input that does not exist or is a folder (:func:`check_input`);
- an output that is a folder, lies under a file, has a file name too long for
  the file system, sits in a folder that cannot be written, is one of the
  command's inputs, is written twice by the same command, or would overwrite a
  file of another kind (:func:`check_output`, :func:`check_outputs`);
- an output folder that is a file (:func:`check_out_dir`).

"Another kind" is decided from the file's content, not its name
(:func:`file_kind`): a frame, a figure, a LUT table or its JSON, a render
sidecar, a truth table, a star table; a text output never replaces a binary
file, nor a binary output a text file. Overwriting a file of the kind the
output writes (a previous output of the same command) stays allowed, and is
atomic (:func:`startrack.table.atomic_write_bytes`).
"""

from __future__ import annotations

__all__ = [
    "KINDS",
    "file_kind",
    "check_input",
    "check_output",
    "check_outputs",
    "check_out_dir",
    "check_distinct_inputs",
    "lut_inputs",
    "read_table_input",
]

import csv
import errno
import hashlib
import json
import os
import stat
from pathlib import Path

import numpy as np

from startrack.errors import ParameterError, StartrackError
from startrack.lut.files import FORMAT_TAG, file_stem
from startrack.table import Table

#: what :func:`file_kind` recognises as startrack's own files (or frames)
KINDS = ("frame", "figure", "lut-table", "lut-json", "render-sidecar", "truth", "stars-csv", "stars-json",
         "solve-json")

#: output kinds that are text files (the others are binary)
_TEXT_KINDS = ("lut-json", "render-sidecar", "truth", "stars-csv", "stars-json", "solve-json", "json", "text")

#: characters the atomic writer adds to a file name for its temporary file
#: (``.NAME.XXXXXXXX.tmp``)
_TMP_EXTRA = 14

_HEAD = 1 << 16


def _json_kind(path: Path) -> str:
    try:
        if path.stat().st_size > 50 * 2**20:
            return "json"
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return "text"
    if not isinstance(d, dict):
        return "json"
    if d.get("format") == FORMAT_TAG:
        return "lut-json"
    if "startrack_version" in d and "detector" in d and "psf" in d:
        return "render-sidecar"
    if "n_stars" in d and "stars" in d:
        return "stars-json"
    if ("solved" in d and "settings" in d) or isinstance(d.get("results"), list):
        return "solve-json"
    return "json"


def file_kind(path) -> str:
    """What the file at `path` holds, from its content.

    Returns
    -------
    str
        "missing", "directory", "empty", "other" (not a regular file), one of
        :data:`KINDS`, or "json", "text", "binary" (not recognised).
        Frames are PNG, TIFF, FITS or JPEG images not written by
        matplotlib; figures are PNG, TIFF, JPEG, PDF, SVG or PostScript files
        written by matplotlib (:func:`startrack.plots.save_figure`); a
        LUT table is an ``.npz`` (zip) file; a LUT JSON has ``"format":
        "startrack-lut"``; a render sidecar has ``startrack_version``,
        ``psf`` and ``detector``; a truth table is a CSV whose header has
        ``id``, ``x``, ``y``, ``flux_e``; a star table one with ``x``, ``y``,
        ``roi_x``, ``roi_y``, ``flags``; a "stars-json" the JSON of
        ``startrack process`` (``n_stars``, ``stars``), a "solve-json" that
        of ``startrack solve`` (``solved`` and ``settings``, or ``results``).
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:  # no such file, a name too long, a file on the way
        return "missing" if exc.errno in (errno.ENOENT, errno.ENAMETOOLONG, errno.ENOTDIR) else "other"
    if stat.S_ISDIR(st.st_mode):
        return "directory"
    if not stat.S_ISREG(st.st_mode):
        return "other"
    try:
        with open(p, "rb") as fh:
            head = fh.read(_HEAD)
    except OSError:
        return "other"
    if not head:
        return "empty"
    if head.startswith(b"\x89PNG"):
        return "figure" if b"Matplotlib" in head[:4096] else "frame"
    if head.startswith((b"II*\x00", b"MM\x00*", b"SIMPLE  =", b"\xff\xd8\xff")):
        return "figure" if b"matplotlib" in head[:4096].lower() else "frame"
    if head.startswith(b"%PDF"):
        return "figure"
    if head.startswith(b"%!PS"):
        return "figure" if b"matplotlib" in head[:4096].lower() else "text"
    if head.startswith(b"PK\x03\x04"):
        return "lut-table"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not just a character cut at the end of the head
            return "binary"
        text = head[:exc.start].decode("utf-8")
    if "\x00" in text:
        return "binary"
    s = text.lstrip()
    if s.startswith(("<?xml", "<svg")):
        return "figure" if "matplotlib" in s[:4096].lower() else "text"
    if s.startswith(("{", "[")):
        return _json_kind(p)
    header = {c.strip() for c in s.split("\n", 1)[0].split(",")}
    if {"id", "x", "y", "flux_e"} <= header and "roi_x" not in header:
        return "truth"
    if {"x", "y", "roi_x", "roi_y", "flags"} <= header:
        return "stars-csv"
    return "text"


_DESCRIBE = {
    "frame": "an image (frame)", "figure": "a figure", "lut-table": "a LUT table (.npz)",
    "lut-json": "a LUT's JSON file", "render-sidecar": "a render sidecar (settings of a rendered frame)",
    "truth": "a truth table", "stars-csv": "a star table", "stars-json": "a star table (JSON of process)",
    "solve-json": "an attitude solution (JSON of solve)", "json": "a JSON file", "text": "a text file",
    "binary": "a binary file",
}


def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.abspath(a) == os.path.abspath(b)


def _name_max(folder: Path) -> int:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        return 255


def check_input(path, option: str, *, what: str = "file") -> Path:
    """`path` as a Path; ParameterError unless it is an existing file (not a folder).

    Parameters
    ----------
    path : str or Path
    option : str
        The option or argument named in the message (``--truth``, ``FRAME``).
    what : str
        What the file should be, for the message ("truth CSV", "frame").
    """
    p = Path(path)
    if p.is_dir():
        raise ParameterError(f"`{option}` {str(path)!r} is a folder; give a {what}")
    if not p.exists():
        raise ParameterError(f"`{option}` {str(path)!r}: no such {what}")
    return p


def _check_writable_place(p: Path, option: str, *, folder: bool = False) -> None:
    """ParameterError when `p` cannot be created: a name too long, a file on its way, a read-only folder."""
    limit = _name_max(Path("."))
    for part in (p.parts if folder else p.parent.parts):
        n = len(part.encode("utf-8", "surrogateescape"))
        if n > limit:
            raise ParameterError(f"`{option}` {str(p)[:60]!r}...: a folder name of {n} bytes; at most {limit} allowed")
    if not folder:
        n = len(p.name.encode("utf-8", "surrogateescape"))
        if n > limit - _TMP_EXTRA:
            raise ParameterError(f"`{option}` {str(p)[:60]!r}...: a file name of {n} bytes; at most "
                                 f"{limit - _TMP_EXTRA} allowed here")
    anc = p.parent if not folder else p
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise ParameterError(f"`{option}` {str(p)!r}: {str(anc)!r} is a file, not a folder")
    if anc.exists() and not os.access(anc, os.W_OK | os.X_OK):
        raise ParameterError(f"`{option}` {str(p)!r}: folder {str(anc)!r} is not writable")


def check_output(path, option: str, kind: str, *, inputs=(), stdout: bool = False, given=None) -> None:
    """ParameterError unless `path` can be written as a file of `kind` without destroying anything.

    Parameters
    ----------
    path : str or Path
        The output file (``-`` = stdout, accepted when `stdout` is true).
    option : str
        The option named in the message (``--csv``).
    kind : str
        What the command writes there: one of :data:`KINDS` or "json" (a
        JSON result other than a LUT or sidecar).
    inputs : iterable of path
        The files the command reads: an output may not be one of them.
    stdout : bool
        Whether ``-`` means stdout for this option.
    given : str, optional
        The option's value when `path` is a file derived from it (the
        sidecar ``x.json`` of ``--out x.png``); named in the message.

    Raises
    ------
    ParameterError
        `path` is a folder, lies under a file, has a too long name, sits in a
        folder that is not writable, is an input, or holds a file of another
        kind than `kind` (see :func:`file_kind`).
    """
    if stdout and str(path) == "-":
        return
    if str(path) == "":
        raise ParameterError(f"`{option}` must be a file name, got ''")
    p = Path(path)
    what = f"`{option}` {str(path)!r}" if given is None else f"`{option}` {str(given)!r} writes {str(path)!r}, which"
    for inp in inputs:
        if inp is not None and str(inp) != "-" and _same(p, Path(inp)):
            raise ParameterError(f"{what} is one of the command's inputs; give another file name")
    have = file_kind(p)
    if have == "directory":
        raise ParameterError(f"{what} is a folder; give a file name")
    if have == "other":
        hint = "; use '-' for stdout" if stdout else ""
        raise ParameterError(f"{what} is not a regular file (a device, a pipe or a socket){hint}")
    _check_writable_place(p, option)
    if have in ("missing", "empty", kind):
        return
    text_out = kind in _TEXT_KINDS
    other_form = have == "binary" if text_out else have in ("json", "text")
    if have in KINDS or other_form:
        raise ParameterError(f"{what} exists and is {_DESCRIBE[have]}, not {_DESCRIBE.get(kind, kind)}: "
                             "refusing to overwrite it; give another file name")


def check_outputs(outputs, *, inputs=()) -> None:
    """:func:`check_output` of each output plus: no two outputs are the same file, at most one goes to stdout.

    Parameters
    ----------
    outputs : iterable of (label, path or None, kind, stdout allowed)
        None = not written. The label is the option (``--csv``), or
        ``OPTION:VALUE`` for a file derived from an option's value
        (``--out:x.png`` for the sidecar ``x.json``).
    inputs : iterable of path
    """
    given = [(opt, p, kind, std) for opt, p, kind, std in outputs if p is not None]
    to_stdout = [opt for opt, p, _, std in given if std and str(p) == "-"]
    if len(to_stdout) > 1:
        raise ParameterError(f"{' and '.join(f'`{o}`' for o in to_stdout)} are all '-' (stdout): "
                             "at most one output may go to stdout")
    files = [(opt, Path(p)) for opt, p, _, std in given if not (std and str(p) == "-")]
    for i, (oa, pa) in enumerate(files):
        for ob, pb in files[i + 1:]:
            if _same(pa, pb):
                na, nb = oa.partition(":")[0], ob.partition(":")[0]
                raise ParameterError(f"`{na}` and `{nb}` would both write {str(pa)!r}; give two file names")
    for opt, p, kind, std in given:
        name, _, value = opt.partition(":")
        check_output(p, name, kind, inputs=inputs, stdout=std, given=value or None)


def check_out_dir(path, option: str = "--out", *, inputs=()) -> None:
    """ParameterError unless `path` is a folder or can be made one (not a file, not an input)."""
    if str(path) == "":
        raise ParameterError(f"`{option}` must be a folder name, got ''")
    p = Path(path)
    for inp in inputs:
        if inp is not None and _same(p, Path(inp)):
            raise ParameterError(f"`{option}` {str(path)!r} is one of the command's inputs; give a folder")
    if p.exists() and not p.is_dir():
        raise ParameterError(f"`{option}` {str(path)!r} is a file; give a folder (it is created if needed)")
    _check_writable_place(p, option, folder=True)


def check_distinct_inputs(paths, option: str, *, content: bool = False) -> None:
    """ParameterError when the same file is given twice in `paths` (by path, or also by content).

    With `content`, two files with the same bytes (a copy) count as the same.
    """
    paths = [Path(p) for p in paths]
    keys = {}
    for p in paths:
        try:
            st = p.stat()
            key = (st.st_dev, st.st_ino)
        except OSError:
            key = os.path.abspath(p)
        if key in keys:
            raise ParameterError(f"`{option}` {str(keys[key])!r} and {str(p)!r} are the same file; "
                                 "give each one once")
        keys[key] = p
    if content and len(paths) > 1:
        seen = {}
        for p in paths:
            try:
                size = p.stat().st_size
            except OSError:
                continue
            seen.setdefault(size, []).append(p)
        for group in seen.values():
            if len(group) < 2:
                continue
            digests = {}
            for p in group:
                try:
                    h = hashlib.sha256()
                    with open(p, "rb") as fh:
                        for chunk in iter(lambda: fh.read(1 << 20), b""):
                            h.update(chunk)
                except OSError:
                    continue
                d = h.digest()
                if d in digests:
                    raise ParameterError(f"`{option}` {str(digests[d])!r} and {str(p)!r} have the same content "
                                         "(the same file twice); give each one once")
                digests[d] = p


def lut_inputs(lut) -> list:
    """The files a ``--lut NAME`` option reads (``NAME.npz``, ``NAME.json``), when they exist."""
    if lut is None:
        return []
    stem = file_stem(lut)
    out = [stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")]
    return [p for p in out if p.exists()]


def read_table_input(path, option: str, *, required=("x", "y"), what: str = "CSV table") -> Table:
    """Read the CSV table of option `option`; ParameterError for anything but a CSV with numeric `required` columns.

    Parameters
    ----------
    path : str or Path
    option : str
        Named in the message (``--truth``).
    required : tuple of str
        Columns that must be present and numeric (finite or NaN).
    what : str
        What the file is, for the message.

    Raises
    ------
    ParameterError
        A missing file or a folder, a file that is not UTF-8 text (a binary
        file), not a CSV, without a `required` column, or with a
        non-numeric value in one.
    """
    p = check_input(path, option, what=what)
    try:
        t = Table.from_csv(p, required=required)
    except StartrackError as exc:
        raise ParameterError(f"`{option}` {str(path)!r}: {exc}") from None
    except UnicodeDecodeError:
        raise ParameterError(f"`{option}` {str(path)!r} is not a text file; give a {what} "
                             f"(columns {', '.join(required)})") from None
    except (ValueError, csv.Error) as exc:
        raise ParameterError(f"`{option}` {str(path)!r} is not a {what}: {exc}") from None
    for c in required:
        col = np.asarray(t[c])
        if not (np.issubdtype(col.dtype, np.number) and not np.issubdtype(col.dtype, np.complexfloating)):
            bad = next((v for v in col if not _is_number(v)), col[0] if len(col) else "")
            raise ParameterError(f"`{option}` {str(path)!r}: column {c!r} must hold numbers, got {str(bad)!r}")
    return t


def _is_number(v) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True
