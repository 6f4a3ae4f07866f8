"""The frame check shared by the acquisition functions."""

from __future__ import annotations

__all__ = ["check_frame"]

import numpy as np

from startrack.errors import ShapeError


def check_frame(frame, name: str = "frame") -> np.ndarray:
    """`frame` as an array, or ShapeError naming `name` unless it is 2-D (rows, columns)."""
    arr = np.asarray(frame)
    if arr.ndim != 2:
        raise ShapeError(f"`{name}` must be a 2-D array (rows, columns), got {arr.ndim}-D shape {arr.shape}")
    return arr
