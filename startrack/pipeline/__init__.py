"""The frame pipeline: a detector frame in, a star table (pixels, flux, flags, angles) out; solving frames."""

from __future__ import annotations

from .core import process_frame, process_frames, match_to_truth, accuracy, table_records, STAR_COLUMNS  # noqa: F401
from .sigma import estimate_sigma  # noqa: F401
from .luts import frame_offsets, frames_offsets, measured_lut_from_frames, blind_lut_from_frames  # noqa: F401
from .solve import solve_stars, solve_frame  # noqa: F401
from .compare import compare_estimators, DEMO_ESTIMATORS  # noqa: F401

__all__ = ['process_frame', 'process_frames', 'match_to_truth', 'accuracy', 'table_records', 'STAR_COLUMNS', 'estimate_sigma', 'frame_offsets', 'frames_offsets', 'measured_lut_from_frames', 'blind_lut_from_frames', 'solve_stars', 'solve_frame', 'compare_estimators', 'DEMO_ESTIMATORS']
