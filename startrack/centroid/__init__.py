"""Centroid estimators behind one registry.

Every estimator takes a batch of ROIs ``(n, k, k)`` (k odd) and an optional
boolean ``mask`` of the same shape and returns an ``(n, 2)`` array of (x, y)
offsets from the ROI centre pixel, in pixels; a row it cannot estimate is NaN.

>>> from startrack.centroid import get_centroider
>>> est = get_centroider("cog")
"""

from __future__ import annotations

from ._registry import CENTROIDERS, get_centroider, register_centroider, estimate_with_flags  # noqa: F401
from .cog import cog  # noqa: F401

__all__ = ["CENTROIDERS", "get_centroider", "register_centroider", "estimate_with_flags", "cog"]

register_centroider("cog", cog)
