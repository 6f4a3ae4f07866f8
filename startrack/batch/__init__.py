"""Many frames at once: process or solve a list of files in parallel, resumably."""

from __future__ import annotations

__all__: list[str] = []
