"""Smooth illumination fields: vignetting, a stray-light gradient and a Moon / Earth-limb glow.

Coordinates are pixel centres (x, y) = (column, row) with the frame centre
c = ((W - 1) / 2, (H - 1) / 2) and the corner distance r_c = |(0, 0) - c|.

* Vignetting (a factor on the light through the optics), loss `v` at the
  corners:

  - ``"poly"``: V(r) = 1 - v (r / r_c)^2;
  - ``"cos4"``: V(r) = cos^4(theta), tan(theta) = r / f_px, with the focal
    length f_px that gives V(r_c) = 1 - v: f_px = r_c / tan(arccos((1 -
    v)^(1/4))).

* Stray-light gradient (additive, e-/pixel): a linear ramp from 0 on the
  dark side to `stray_light_e` on the side the light comes from, along the
  direction at `angle_deg` (0 = +x, 90 = +y, i.e. down the rows).
* Limb glow (additive, e-/pixel): ``L exp(-d / scale_px)``, d the distance
  (px, >= 0) of a pixel from the frame's edge line facing the source at
  `angle_deg` (the support line of the frame perpendicular to that
  direction), L = `limb_glow_e` on that line.
"""

from __future__ import annotations

__all__ = ["vignetting_map", "stray_light_map", "limb_glow_map", "VIGNETTING_MODELS"]

import numpy as np

#: vignetting models
VIGNETTING_MODELS = ("poly", "cos4")


def _grid(shape):
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(float)
    return x - (w - 1) / 2.0, y - (h - 1) / 2.0


def vignetting_map(shape, loss: float, model: str = "poly") -> np.ndarray:
    """Vignetting factor (H, W) in (0, 1], 1 at the centre and ``1 - loss`` at the corners."""
    h, w = shape
    if loss <= 0:
        return np.ones((h, w))
    x, y = _grid(shape)
    r2 = x**2 + y**2
    rc2 = ((w - 1) / 2.0) ** 2 + ((h - 1) / 2.0) ** 2
    if rc2 == 0:
        return np.ones((h, w))
    if model == "poly":
        return 1.0 - loss * r2 / rc2
    f = np.sqrt(rc2) / np.tan(np.arccos((1.0 - loss) ** 0.25))
    return (f**2 / (f**2 + r2)) ** 2  # cos^4 theta = (f^2 / (f^2 + r^2))^2


def _projection(shape, angle_deg):
    x, y = _grid(shape)
    t = np.radians(angle_deg)
    return x * np.cos(t) + y * np.sin(t)


def stray_light_map(shape, level_e: float, angle_deg: float = 0.0) -> np.ndarray:
    """Linear stray-light ramp (H, W), e-/pixel: 0 on the dark side, `level_e` towards `angle_deg`."""
    h, w = shape
    if level_e <= 0:
        return np.zeros((h, w))
    p = _projection(shape, angle_deg)
    span = p.max() - p.min()
    return np.full((h, w), level_e / 2.0) if span == 0 else level_e * (p - p.min()) / span


def limb_glow_map(shape, level_e: float, angle_deg: float = 0.0, scale_px: float = 200.0) -> np.ndarray:
    """Limb glow (H, W), e-/pixel: `level_e` exp(-d / scale_px), d the distance from the edge facing `angle_deg`."""
    h, w = shape
    if level_e <= 0:
        return np.zeros((h, w))
    p = _projection(shape, angle_deg)
    return level_e * np.exp(-(p.max() - p) / scale_px)
