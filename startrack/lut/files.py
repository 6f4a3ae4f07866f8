"""The LUT file format: a ``<name>.npz`` table beside a ``<name>.json`` header, checksummed and written atomically.

A LUT (or a family of LUTs) is stored as two files with a common stem: the
``.npz`` holds the float64 arrays, the ``.json`` the header (format tag,
format version, kind ``"lut"`` or ``"family"``, estimator, ROI size,
metadata) and a SHA-256 checksum over the arrays and the rest of the header.
Each file is written through a temporary file and a rename, so a failure
never leaves a half-written file, and a pair from two different saves (a
crash between the two renames) fails the checksum.

This module reads and writes the pair; turning a header into a
:class:`~startrack.lut.Lut` or :class:`~startrack.lut.LutFamily` is
:func:`startrack.lut.load_lut`'s job.
"""

from __future__ import annotations

__all__ = [
    "LUT_FORMAT_VERSION",
    "KNOWN_FORMAT_VERSIONS",
    "FORMAT_TAG",
    "file_stem",
    "pair_exists",
    "checksum",
    "save_pair",
    "read_pair",
]

import hashlib
import io
import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from startrack.errors import CalibrationError
from startrack.table import atomic_write_bytes, atomic_write_text

#: version of the LUT file format written by :meth:`Lut.save`; :func:`load_lut` reads these
LUT_FORMAT_VERSION = 1
#: format versions this startrack reads
KNOWN_FORMAT_VERSIONS = (1,)
#: the ``format`` entry of every LUT header
FORMAT_TAG = "startrack-lut"

#: the arrays each kind of file must hold (they are what the checksum covers)
_ARRAYS = {"lut": ("true", "measured"), "family": ("true", "measured", "sigma")}


def file_stem(path) -> Path:
    """`path` without a ``.npz``/``.json`` suffix (the common stem of the pair)."""
    p = Path(path)
    return p.with_suffix("") if p.suffix in (".npz", ".json") else p


def _pair(stem: Path):
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def pair_exists(path) -> bool:
    """True when either file of the pair with the stem of `path` exists."""
    try:
        npz_path, json_path = _pair(file_stem(path))
        return json_path.exists() or npz_path.exists()
    except (OSError, ValueError):  # an empty name ("/", "."), a name too long for the file system, a NUL byte
        return False


def checksum(arrays: dict, header: dict) -> str:
    """SHA-256 (hex) of the arrays (little-endian float64, with names and shapes) and the header minus its checksum."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(np.asarray(arrays[name], dtype="<f8"))
        h.update(f"{name}:{a.shape}:".encode())
        h.update(a.tobytes())
    h.update(json.dumps({k: v for k, v in header.items() if k != "checksum"}, sort_keys=True).encode())
    return h.hexdigest()


def save_pair(path, arrays: dict, header: dict):
    """Write ``<stem>.npz`` (the arrays) and ``<stem>.json`` (the header plus its checksum), each atomically.

    Parameters
    ----------
    path : str or Path
        File name with or without the ``.npz``/``.json`` suffix.
    arrays : dict of str -> array_like
        Stored as little-endian float64.
    header : dict
        JSON-serialisable header (``format``, ``version``, ``kind``, ...).

    Returns
    -------
    (npz_path, json_path)
    """
    npz_path, json_path = _pair(file_stem(path))
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v, dtype="<f8") for k, v in arrays.items()})
    header = dict(header)
    header["checksum"] = {"algorithm": "sha256", "value": checksum(arrays, header)}
    text = json.dumps(header, indent=1, sort_keys=True) + "\n"
    # npz first, then json: a crash between the two leaves a pair whose checksum
    # does not match, which read_pair refuses (never a silently mixed pair).
    atomic_write_bytes(npz_path, buf.getvalue())
    atomic_write_text(json_path, text)
    return npz_path, json_path


def _check_file(p: Path):
    """CalibrationError unless `p` is an existing regular file."""
    if not p.exists():
        raise CalibrationError(f"LUT file {str(p)!r} is missing (a LUT is a .npz table plus a .json metadata file)")
    if not p.is_file():
        raise CalibrationError(f"LUT file {str(p)!r} is a directory or special file, not a file")


def _read_header(json_path: Path) -> dict:
    try:
        text = json_path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"LUT metadata {str(json_path)!r} cannot be read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise CalibrationError(
            f"LUT metadata {str(json_path)!r} is not UTF-8 text (binary or corrupt): {exc}"
        ) from None
    try:
        header = json.loads(text)
    except ValueError as exc:
        raise CalibrationError(
            f"LUT metadata {str(json_path)!r} is not valid JSON (truncated or edited?): {exc}"
        ) from None
    if not isinstance(header, dict) or header.get("format") != FORMAT_TAG:
        raise CalibrationError(f"{str(json_path)!r} is not a startrack LUT file (no `format: {FORMAT_TAG}`)")
    return header


def _check_header(header: dict, json_path: Path):
    """CalibrationError naming the entry when a header entry has the wrong type."""
    where = f"LUT metadata {str(json_path)!r}"
    version = header.get("version")
    if isinstance(version, bool) or version not in KNOWN_FORMAT_VERSIONS:
        raise CalibrationError(
            f"LUT file {str(json_path)!r} has format `version` {version!r}; this startrack reads versions "
            f"{list(KNOWN_FORMAT_VERSIONS)} (made by a newer startrack?)"
        )
    kind = header.get("kind")
    if not isinstance(kind, str) or kind not in _ARRAYS:
        raise CalibrationError(f"LUT file {str(json_path)!r} has unknown `kind` {kind!r}; expected 'lut' or 'family'")
    ck = header.get("checksum")
    if not isinstance(ck, dict) or not isinstance(ck.get("value"), str) or ck.get("algorithm", "sha256") != "sha256":
        raise CalibrationError(
            f"{where}: `checksum` must be {{'algorithm': 'sha256', 'value': '<hex>'}}, got {ck!r}"
        )
    meta = header.get("meta")
    if meta is not None and not isinstance(meta, dict):
        raise CalibrationError(f"{where}: `meta` must be a JSON object, got {type(meta).__name__} {meta!r}")
    est = header.get("estimator")
    if est is not None and not isinstance(est, str):
        raise CalibrationError(f"{where}: `estimator` must be a name (string), got {est!r}")
    roi = header.get("roi")
    if isinstance(roi, bool) or not isinstance(roi, int):
        raise CalibrationError(f"{where}: `roi` must be an odd integer >= 3, got {roi!r}")


def _read_arrays(npz_path: Path) -> dict:
    try:
        raw = npz_path.read_bytes()  # read whole: np.load on a broken file would leave it open
    except OSError as exc:
        raise CalibrationError(f"LUT table {str(npz_path)!r} cannot be read: {exc.strerror or exc}") from None
    try:
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("a single .npy array, not a .npz archive")
            arrays = {k: np.array(z[k]) for k in z.files}
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError, NotImplementedError,
            RuntimeError, TypeError, AttributeError) as exc:
        # a flipped byte surfaces as a zlib, zip-header or npy-header error depending on where it landed
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise CalibrationError(f"LUT table {str(npz_path)!r} cannot be read (truncated or corrupt): {msg}") from None
    return arrays


def read_pair(stem) -> tuple:
    """Read and verify the LUT file pair at `stem`: ``(header, arrays)``.

    Raises
    ------
    CalibrationError
        A missing file (or a folder in its place), a file that cannot be
        read, JSON that does not parse, a file that is not a LUT file, an
        unknown format version or kind, a header entry of the wrong type
        (``checksum``, ``meta``, ``estimator``, ``roi``), an unreadable or
        incomplete ``.npz`` (flipped bytes, truncation), arrays that are not
        real numbers, or a checksum mismatch (table or header edited, or the
        two files from different saves). Each message is one line naming the
        file.
    """
    npz_path, json_path = _pair(file_stem(stem))
    for p in (json_path, npz_path):
        _check_file(p)
    header = _read_header(json_path)
    _check_header(header, json_path)
    arrays = _read_arrays(npz_path)
    needed = _ARRAYS[header["kind"]]
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise CalibrationError(f"LUT table {str(npz_path)!r} lacks array(s) {missing}")
    for k in needed:
        if arrays[k].dtype.kind not in "fiu":
            raise CalibrationError(
                f"LUT table {str(npz_path)!r}: array {k!r} must hold real numbers, got dtype {arrays[k].dtype}"
            )
    if header["checksum"]["value"] != checksum({k: arrays[k] for k in needed}, header):
        raise CalibrationError(
            f"LUT {str(file_stem(stem))!r}: checksum mismatch: the table or its metadata was edited, or the .npz and "
            ".json come from different saves; re-create the LUT"
        )
    return header, arrays
