"""The output folder of a batch: one result file per frame, the settings, resuming.

A batch folder holds

- ``batch.json``: the job's settings (:meth:`ProcessJob.config`); a folder
  holding results of other settings is refused;
- ``<stem>.<kind>.json`` per frame (``f001.process.json``,
  ``f001.solve.json``): the frame's result, written atomically (a temporary
  file and a rename) as soon as it is known, with a ``source`` entry (the
  frame's size and modification time);
- ``<stem>.error.json`` for a frame that failed: the error's class and
  message (``kind`` "input" for bad input, "system" for a failure of the
  operating system, "internal" otherwise);
- ``summary.csv``: one row per frame of the last run.

A frame counts as done when its result file can be read and its ``source``
matches the frame file as it is now; a frame that failed, or changed since,
runs again.
"""

from __future__ import annotations

__all__ = ["BATCH_FILE", "SUMMARY_FILE", "result_names", "frame_source", "error_record", "BatchFolder"]

import json
import os
from pathlib import Path

from startrack.errors import ParameterError, StartrackError
from startrack.table import atomic_write_text

#: the settings file of a batch folder
BATCH_FILE = "batch.json"
#: the per-frame summary of the last run
SUMMARY_FILE = "summary.csv"
#: version of the folder layout
FORMAT_VERSION = 1


def result_names(frames) -> list:
    """The stem each frame's files are named by (the file name without its last suffix).

    Raises
    ------
    ParameterError
        Two frames with the same stem (``a/f.png`` and ``b/f.png``, or
        ``f.png`` and ``f.tiff``): their results would share a file.
    """
    names, seen = [], {}
    for f in frames:
        stem = Path(f).stem
        if not stem or stem.startswith("."):
            raise ParameterError(f"`frames`: {str(f)!r} has no file name to name its result by")
        if stem in seen:
            raise ParameterError(f"`frames` {str(seen[stem])!r} and {str(f)!r} would write the same result file "
                                 f"({stem}.*.json); give frames with distinct file names, or run them into "
                                 "separate folders")
        seen[stem] = f
        names.append(stem)
    return names


def frame_source(path) -> dict:
    """What identifies a frame file's content cheaply: its size, bytes, and modification time, ns."""
    try:
        st = os.stat(path)
    except OSError:
        return {"size": None, "mtime_ns": None}
    return {"size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


class BatchFolder:
    """One batch output folder for a job of `kind` with `config` (see the module's description).

    Parameters
    ----------
    path : path
        The folder; created if needed.
    kind : str
        ``"process"`` or ``"solve"``: names the result files.
    config : dict
        The job's settings (plain JSON types).

    Raises
    ------
    ParameterError
        `path` is a file, or holds a batch of other settings or another kind.
    OSError
        The folder cannot be created or written.
    """

    def __init__(self, path, kind: str, config: dict):
        self.path, self.kind, self.config = Path(path), kind, config
        if self.path.exists() and not self.path.is_dir():
            raise ParameterError(f"`out` {str(self.path)!r} is a file; give a folder (it is created if needed)")
        self.path.mkdir(parents=True, exist_ok=True)
        cpath = self.path / BATCH_FILE
        want = {"format": FORMAT_VERSION, "config": config}
        if cpath.exists():
            try:
                old = json.loads(cpath.read_text())
            except (OSError, ValueError) as exc:
                raise ParameterError(f"`out` {str(self.path)!r} has an unreadable {BATCH_FILE} ({exc}); "
                                     "use a new folder") from None
            if not isinstance(old, dict) or old.get("config") != config:
                what = old.get("config", {}).get("kind") if isinstance(old, dict) and isinstance(
                    old.get("config"), dict) else None
                raise ParameterError(
                    f"`out` {str(self.path)!r} holds the results of a {what or 'different'} batch with other "
                    f"settings ({BATCH_FILE}); use another folder, or the same settings to resume")
        else:
            atomic_write_text(cpath, json.dumps(want, indent=1, sort_keys=True) + "\n")

    def result_path(self, name: str) -> Path:
        """The result file of the frame named `name`."""
        return self.path / f"{name}.{self.kind}.json"

    def error_path(self, name: str) -> Path:
        """The error record of the frame named `name`."""
        return self.path / f"{name}.error.json"

    def read_result(self, name: str):
        """The stored result of `name` (a dict), or None when there is none or it cannot be read."""
        try:
            rec = json.loads(self.result_path(name).read_text())
        except (OSError, ValueError):
            return None
        return rec if isinstance(rec, dict) else None

    def is_done(self, name: str, source: dict) -> bool:
        """Whether `name` has a readable result made from the frame file as it is now (`source`)."""
        rec = self.read_result(name)
        return rec is not None and rec.get("source") == source and source.get("size") is not None

    def write_result(self, name: str, record: dict) -> Path:
        """Write a frame's result atomically; remove an error record left by an earlier run."""
        p = self.result_path(name)
        atomic_write_text(p, json.dumps(record) + "\n")  # one line: the fast encoder (an indent is 5x slower)
        _remove(self.error_path(name))
        return p

    def write_error(self, name: str, record: dict) -> Path:
        """Write a frame's error record atomically (a result of an earlier run stays until it is replaced)."""
        p = self.error_path(name)
        atomic_write_text(p, json.dumps(record, indent=1) + "\n")
        return p


def error_record(path, exc: BaseException) -> dict:
    """The error record of a frame: its path, the error's class, message and kind (input, system, internal)."""
    kind = "input" if isinstance(exc, StartrackError) else "system" if isinstance(exc, OSError) else "internal"
    return {"frame": str(path), "error": type(exc).__name__, "message": str(exc) or type(exc).__name__,
            "kind": kind}


def _remove(p: Path) -> None:
    try:
        p.unlink()
    except FileNotFoundError:
        pass
