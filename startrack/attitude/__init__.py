"""Star identification (lost in space, tracking), attitude (Wahba's problem) and camera fits."""

from __future__ import annotations

from .starid import PairTable, pair_table, triangle_candidates, separation  # noqa: F401
from .core import wahba, solve_attitude, ReferenceStars, reference_stars, Lens, SolveResult, identify, track, fit_camera, calibrate_camera, CameraCalibration, match_stars, predict_catalogue, false_match_probability  # noqa: F401

__all__ = ['PairTable', 'pair_table', 'triangle_candidates', 'separation', 'wahba', 'solve_attitude', 'ReferenceStars', 'reference_stars', 'Lens', 'SolveResult', 'identify', 'track', 'fit_camera', 'calibrate_camera', 'CameraCalibration', 'match_stars', 'predict_catalogue', 'false_match_probability']
