"""The frame pipeline: a detector frame in, a star table (pixels, flux, flags, angles) out; solving frames."""

from __future__ import annotations

from .compare import DEMO_ESTIMATORS, compare_estimators
from .core import STAR_COLUMNS, accuracy, match_to_truth, process_frame, process_frames, table_records
from .luts import blind_lut_from_frames, frame_offsets, frames_offsets, measured_lut_from_frames
from .sigma import estimate_sigma
from .solve import solve_frame, solve_stars

__all__ = ['process_frame', 'process_frames', 'match_to_truth', 'accuracy', 'table_records', 'STAR_COLUMNS', 'estimate_sigma', 'frame_offsets', 'frames_offsets', 'measured_lut_from_frames', 'blind_lut_from_frames', 'solve_stars', 'solve_frame', 'compare_estimators', 'DEMO_ESTIMATORS']
