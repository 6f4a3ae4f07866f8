"""Star identification (lost in space, tracking), attitude (Wahba's problem) and camera fits."""

from __future__ import annotations

from .core import (
    CameraCalibration,
    Lens,
    ReferenceStars,
    SolveResult,
    calibrate_camera,
    false_match_probability,
    fit_camera,
    identify,
    match_stars,
    predict_catalogue,
    reference_stars,
    solve_attitude,
    track,
    wahba,
)
from .starid import PairTable, pair_table, triangle_candidates

__all__ = ['PairTable', 'pair_table', 'triangle_candidates', 'wahba', 'solve_attitude', 'ReferenceStars', 'reference_stars', 'Lens', 'SolveResult', 'identify', 'track', 'fit_camera', 'calibrate_camera', 'CameraCalibration', 'match_stars', 'predict_catalogue', 'false_match_probability']
