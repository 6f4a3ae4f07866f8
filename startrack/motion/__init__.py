"""Attitude trajectories and exposure timing: a moving spacecraft seen by the camera."""

from __future__ import annotations

__all__: list[str] = []
