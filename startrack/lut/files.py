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
    npz_path, json_path = _pair(file_stem(path))
    return json_path.exists() or npz_path.exists()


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


def read_pair(stem) -> tuple:
    """Read and verify the LUT file pair at `stem`: ``(header, arrays)``.

    Raises
    ------
    CalibrationError
        A missing file, JSON that does not parse, a file that is not a LUT
        file, an unknown format version or kind, an unreadable or incomplete
        ``.npz``, or a checksum mismatch (table or header edited, or the two
        files from different saves).
    """
    npz_path, json_path = _pair(file_stem(stem))
    for p in (json_path, npz_path):
        if not p.exists():
            raise CalibrationError(f"LUT file {str(p)!r} is missing (a LUT is a .npz table plus a .json metadata file)")
    try:
        header = json.loads(json_path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise CalibrationError(
            f"LUT metadata {str(json_path)!r} is not valid JSON (truncated or edited?): {exc}"
        ) from None
    if not isinstance(header, dict) or header.get("format") != FORMAT_TAG:
        raise CalibrationError(f"{str(json_path)!r} is not a startrack LUT file (no `format: {FORMAT_TAG}`)")
    version = header.get("version")
    if version not in KNOWN_FORMAT_VERSIONS:
        raise CalibrationError(
            f"LUT file {str(json_path)!r} has format `version` {version!r}; this startrack reads versions "
            f"{list(KNOWN_FORMAT_VERSIONS)} (made by a newer startrack?)"
        )
    try:
        raw = npz_path.read_bytes()  # read whole: np.load on a broken file would leave it open
        with np.load(io.BytesIO(raw), allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise CalibrationError(f"LUT table {str(npz_path)!r} cannot be read (truncated or corrupt): {exc}") from None
    kind = header.get("kind")
    needed = _ARRAYS.get(kind)
    if needed is None:
        raise CalibrationError(f"LUT file {str(json_path)!r} has unknown `kind` {kind!r}; expected 'lut' or 'family'")
    missing = [k for k in needed if k not in arrays]
    if missing:
        raise CalibrationError(f"LUT table {str(npz_path)!r} lacks array(s) {missing}")
    stored = (header.get("checksum") or {}).get("value")
    if stored != checksum({k: arrays[k] for k in needed}, header):
        raise CalibrationError(
            f"LUT {str(file_stem(stem))!r}: checksum mismatch: the table or its metadata was edited, or the .npz and "
            ".json come from different saves; re-create the LUT"
        )
    return header, arrays
