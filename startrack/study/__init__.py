"""Monte Carlo studies of centroid accuracy: configuration, engine, schedulers (local, Dask), aggregation."""

from __future__ import annotations

from .core import (
    SCENARIOS,
    EstimatorSpec,
    StudyConfig,
    StudyResult,
    find_minima,
    grid,
    load_config_toml,
    load_study,
    run_study,
    simulate_errors,
)

__all__ = ['SCENARIOS', 'EstimatorSpec', 'StudyConfig', 'StudyResult', 'grid', 'run_study', 'load_study', 'find_minima', 'simulate_errors', 'load_config_toml']
