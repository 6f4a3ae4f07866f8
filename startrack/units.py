"""Angle units: the conversion factors used across the package.

Angles inside the library are radians unless a name says ``deg`` or ``arcsec``.
"""

from __future__ import annotations

import math

__all__ = ["ARCSEC_PER_RAD", "RAD_PER_ARCSEC", "DEG_PER_RAD", "RAD_PER_DEG"]

#: arcseconds in one radian (206264.806...)
ARCSEC_PER_RAD = 180.0 / math.pi * 3600.0
#: radians in one arcsecond
RAD_PER_ARCSEC = math.pi / (180.0 * 3600.0)
#: degrees in one radian
DEG_PER_RAD = 180.0 / math.pi
#: radians in one degree
RAD_PER_DEG = math.pi / 180.0
