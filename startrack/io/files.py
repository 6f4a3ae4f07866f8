"""Truth tables and JSON sidecars beside frame files."""

from __future__ import annotations

__all__ = ['sidecar_paths', 'write_sidecar', 'read_sidecar', 'write_truth', 'read_truth']

import json
from pathlib import Path

from startrack.errors import FrameError, ParameterError
from startrack.table import Table, atomic_write_text, to_jsonable


def sidecar_paths(frame_path):
    """(truth CSV path, JSON sidecar path) beside a frame: ``x.png`` -> ``x.truth.csv``, ``x.json``."""
    p = Path(frame_path)
    return p.with_suffix(".truth.csv"), p.with_suffix(".json")


def write_sidecar(path, settings: dict) -> Path:
    """Write `settings` (plain types, numpy scalars and arrays allowed) as JSON, atomically.

    Non-finite floats are stored as the strings ``"inf"``, ``"-inf"``, ``"nan"``.
    """
    if not isinstance(settings, dict):
        raise ParameterError(f"`settings` must be a dict, got {type(settings).__name__}")
    atomic_write_text(path, json.dumps(to_jsonable(settings), indent=2, sort_keys=False) + "\n")
    return Path(path)


def read_sidecar(path) -> dict:
    """Read a JSON sidecar written by :func:`write_sidecar`."""
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError) as exc:
        raise FrameError(f"cannot read sidecar `path`={str(path)!r}: {exc}") from exc


def write_truth(path, truth: Table) -> Path:
    """Write a truth table as CSV, atomically."""
    truth.to_csv(path)
    return Path(path)


def read_truth(path, *, required=("x", "y")) -> Table:
    """Read a truth table CSV; ParameterError names any `required` column that is missing."""
    return Table.from_csv(path, required=required)
