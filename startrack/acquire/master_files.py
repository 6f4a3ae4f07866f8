"""Master darks and flats as files: a float32 frame (TIFF or FITS) and a JSON of its history and defects.

``save_master(NAME, master)`` writes ``NAME.tif`` and ``NAME.json``;
``load_master(NAME, "dark")`` reads them back (or any frame file as a master
of unknown history). Coordinates in the JSON are (x, y) = (column, row).
"""

from __future__ import annotations

__all__ = ["MASTER_FORMAT", "master_paths", "save_master", "load_master"]

import json
from pathlib import Path

import numpy as np

from startrack.acquire.calibration import MasterDark, MasterFlat, check_calibration_frame, hot_pixel_map
from startrack.errors import CalibrationError, ParameterError, ShapeError
from startrack.io import FRAME_SUFFIXES, read_frame, write_frame
from startrack.table import atomic_write_text, to_jsonable

#: the ``format`` tag of a master's JSON metadata
MASTER_FORMAT = "startrack-calibration"


def master_paths(name):
    """(frame path, JSON path) of a master named `name`: ``NAME.tif`` and ``NAME.json``, or the given frame suffix."""
    p = Path(name)
    if p.suffix.lower() in FRAME_SUFFIXES:
        return p, p.with_suffix(".json")
    if p.suffix.lower() == ".json":
        return p.with_suffix(".tif"), p
    return p.with_name(p.name + ".tif"), p.with_name(p.name + ".json")


def save_master(name, master) -> tuple:
    """Write a MasterDark or MasterFlat as a float32 frame and its JSON metadata (atomically).

    The JSON holds ``format`` ("startrack-calibration"), ``kind`` ("dark" or
    "flat"), ``shape``, ``n_frames``, ``info`` and ``defects``, the (x, y)
    pixels of the defect map.

    Returns
    -------
    (Path, Path)
        The frame and JSON paths (:func:`master_paths`).
    """
    if not isinstance(master, (MasterDark, MasterFlat)):
        raise ParameterError(f"`master` must be a MasterDark or MasterFlat, got {type(master).__name__}")
    frame_path, json_path = master_paths(name)
    kind = "dark" if isinstance(master, MasterDark) else "flat"
    data = master.level if kind == "dark" else master.response
    ys, xs = np.nonzero(master.defects)
    meta = {"format": MASTER_FORMAT, "kind": kind, "shape": list(data.shape), "n_frames": int(master.n_frames),
            "info": master.info, "defects": np.stack([xs, ys], axis=1).tolist()}
    write_frame(frame_path, data.astype(np.float32))
    atomic_write_text(json_path, json.dumps(to_jsonable(meta), indent=1) + "\n")
    return frame_path, json_path


def load_master(name, kind: str):
    """A master dark or flat from a file: a :func:`save_master` pair, or any frame file.

    Parameters
    ----------
    name : str or Path
        ``NAME`` (``NAME.tif`` + ``NAME.json``), or a frame file (PNG, TIFF,
        FITS). A frame without the JSON is a master of unknown history: a
        dark gets its hot pixels from :func:`hot_pixel_map`, a flat none.
    kind : {"dark", "flat"}

    Returns
    -------
    MasterDark or MasterFlat

    Raises
    ------
    ParameterError
        No such file; a JSON of another kind (a flat given as a dark).
    CalibrationError
        A JSON whose shape or defects do not fit the frame; a flat with values
        <= 0 or NaN (:func:`check_calibration_frame`).
    """
    if kind not in ("dark", "flat"):
        raise ParameterError(f"`kind` must be 'dark' or 'flat', got {kind!r}")
    frame_path, json_path = master_paths(name)
    if not frame_path.is_file():
        if Path(name).is_file():
            frame_path, json_path = Path(name), None
        else:
            raise ParameterError(f"`{kind}` {str(name)!r}: no such master ({str(frame_path)!r} not found)")
    data = read_frame(frame_path)
    if data.ndim != 2:
        raise ShapeError(f"`{kind}` {str(frame_path)!r} must be a 2-D frame, got shape {data.shape}")
    meta = None
    if json_path is not None and json_path.is_file():
        try:
            meta = json.loads(json_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            meta = None
        if not isinstance(meta, dict) or meta.get("format") != MASTER_FORMAT:
            meta = None
    if meta is not None and meta.get("kind") != kind:
        raise ParameterError(f"`{kind}` {str(name)!r} is a master {meta.get('kind')}, not a {kind}")
    defects = np.zeros(data.shape, bool)
    if meta is not None:
        if list(meta.get("shape", [])) != list(data.shape):
            raise CalibrationError(f"`{kind}` {str(json_path)!r} describes shape {meta.get('shape')}, the frame "
                                   f"{str(frame_path)!r} has {list(data.shape)}")
        xy = np.asarray(meta.get("defects", []), dtype=np.int64).reshape(-1, 2)
        if xy.size and (xy.min() < 0 or np.any(xy.max(axis=0) >= data.shape[::-1])):
            raise CalibrationError(f"`{kind}` {str(json_path)!r} lists defects outside the frame")
        defects[xy[:, 1], xy[:, 0]] = True
        n_frames, info = int(meta.get("n_frames", 0)), dict(meta.get("info", {}))
    else:
        n_frames, info = 0, {"source": str(frame_path)}
    if kind == "dark":
        level = check_calibration_frame("dark", data, data.shape, kind="dark").astype(np.float32)
        if meta is None:
            defects = hot_pixel_map(level)
        return MasterDark(level, defects, n_frames, info)
    resp = check_calibration_frame("flat", data.astype(np.float32) if data.dtype.kind == "f" else data, data.shape,
                                   kind="flat")
    return MasterFlat(resp.astype(np.float32), defects, n_frames, info)

