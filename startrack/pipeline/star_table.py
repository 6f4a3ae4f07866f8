"""The star table's layout: its columns, the empty table, and rows as plain JSON records."""

from __future__ import annotations

__all__ = ["STAR_COLUMNS", "CAMERA_COLUMNS", "star_table", "empty_star_table", "table_records", "json_null"]

import numpy as np

from startrack.pipeline.truth import TRUTH_COLUMNS, truth_in_frame
from startrack.table import Table, to_jsonable

#: columns of every star table, in order (camera and truth columns follow when present)
STAR_COLUMNS = ("x", "y", "flux_e", "peak", "snr", "roi_sum_e", "roi_x", "roi_y", "flags")
#: the columns a camera adds: angles (rad) and unit vectors
CAMERA_COLUMNS = ("phi_x", "phi_y", "ux", "uy", "uz")


def star_table(columns: dict, meta: dict) -> Table:
    """The star table of a frame from its columns: sorted by ``flux_e``, brightest first (NaN last)."""
    return Table(columns, meta).sorted("flux_e", descending=True)


def empty_star_table(settings, truth, meta: dict) -> Table:
    """A star table without rows, with every column the settings and `truth` would give.

    Parameters
    ----------
    settings : PipelineSettings
        Its ``mode`` (tracking adds ``pred_index``) and ``camera`` (the camera
        columns, and ``err_arcsec`` with truth) decide the columns.
    truth : Table or None
        Adds the truth columns, and ``n_truth`` (truth stars on the frame),
        ``n_matched`` 0 and ``completeness`` (0, NaN without truth stars) to
        the meta.
    meta : dict
        The table's meta (``shape`` is used for ``n_truth``).
    """
    cols = {c: np.zeros(0) for c in STAR_COLUMNS}
    for c in ("roi_x", "roi_y", "flags"):
        cols[c] = np.zeros(0, dtype=np.int64)
    if settings.mode == "tracking":
        cols["pred_index"] = np.zeros(0, dtype=np.int64)
    if settings.camera is not None:
        cols.update({c: np.zeros(0) for c in CAMERA_COLUMNS})
    if truth is not None:
        cols.update({c: np.zeros(0) for c in TRUTH_COLUMNS})
        cols["truth_id"] = np.zeros(0, dtype=np.int64)
        cols["roi_offset"] = np.zeros(0, dtype=np.int64)
        if settings.camera is not None:
            cols["err_arcsec"] = np.zeros(0)
    t = Table(cols, meta)
    if truth is not None:
        n_truth = int(np.count_nonzero(truth_in_frame(truth, meta.get("shape"))))
        t.meta.update({"n_truth": n_truth, "n_matched": 0, "completeness": 0.0 if n_truth else float("nan")})
    return t


def json_null(obj):
    """`obj` as plain JSON types, with NaN and inf as None (for star tables read by other tools)."""
    return to_jsonable(obj, nonfinite="null")


def table_records(table) -> list:
    """Rows of a Table as a list of dicts of plain JSON types (NaN -> None)."""
    cols = table.colnames
    data = [json_null(np.asarray(table[c])) for c in cols]
    return [dict(zip(cols, vals)) for vals in zip(*data)] if cols else []
