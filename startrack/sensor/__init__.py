"""Real-sensor effects: pixel response, defects, non-uniformity, stray light and cosmic rays."""

from __future__ import annotations

__all__: list[str] = []
