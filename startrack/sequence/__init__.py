"""Sequences of frames and the star-tracker loop: lost in space, then tracking."""

from __future__ import annotations

__all__: list[str] = []
