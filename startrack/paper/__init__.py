"""Reproduction of the paper's Table 2 and Figs. 3-7."""

from __future__ import annotations

__all__ = []
