"""Fixed-pattern maps of a sensor: PRNU, DSNU, hot, dead and low-response pixels and columns.

Every map is drawn from its own stream, ``default_rng(SeedSequence([seed,
tag]))``, so one sensor (one seed) has the same maps in every frame, and
turning one effect on does not change another's map. Statistics (per pixel,
independent):

* PRNU: response ``1 + prnu z``, z ~ N(0, 1), clipped at 0 (mean 1, standard
  deviation `prnu` for prnu <~ 0.3).
* DSNU: dark current ``max(0, D + dsnu_e_s z)`` e-/s, z ~ N(0, 1), D the
  detector's dark current (mean D, standard deviation `dsnu_e_s` when
  D >~ 3 dsnu_e_s).
* Hot pixels: each pixel is hot with probability `hot_pixels` (the count is
  Binomial(H W, hot_pixels), the pixels drawn without replacement); its
  extra dark current is log-normal, median `hot_dark_e_s`, ln-sigma
  `hot_dark_sigma`. A fraction `telegraphic` of them (each independently)
  are random-telegraph pixels: in each frame they are in the high state
  (the full rate) with probability `telegraph_duty`, else in the low state
  (`telegraph_low` times the rate).
* Dead pixels (response 0) and low-response pixels (response
  `low_response`): probabilities `dead_pixels`, `low_pixels`, drawn like the
  hot pixels but from their own streams (a pixel may be both hot and dead).
* Dead and low columns: `dead_columns`, `low_columns` distinct columns drawn
  uniformly (response 0 and `low_response`).
"""

from __future__ import annotations

__all__ = ["DefectMaps", "draw_defect_maps", "map_stream"]

from dataclasses import dataclass

import numpy as np

from startrack.limits import array_bytes, check_memory

#: stream tags of the maps (SeedSequence([seed, tag]))
_TAGS = {"prnu": 1, "dsnu": 2, "hot": 3, "dead": 4, "low": 5, "columns": 6}


def map_stream(seed: int, name: str) -> np.random.Generator:
    """The random stream of one fixed-pattern map: ``default_rng(SeedSequence([seed, tag]))``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), _TAGS[name]]))


def _pick(rng, n_pix, fraction):
    """Flat indices of Binomial(n_pix, fraction) distinct pixels, sorted."""
    if fraction <= 0:
        return np.zeros(0, np.int64)
    m = int(rng.binomial(n_pix, fraction))
    return np.sort(rng.choice(n_pix, size=m, replace=False)).astype(np.int64)


@dataclass(frozen=True, eq=False)
class DefectMaps:
    """The fixed-pattern maps of one sensor on one frame shape (arrays are read-only).

    Attributes
    ----------
    response : ndarray (H, W)
        Photo-response factor: PRNU times the dead / low pixel and column factors.
    dark_e_s : ndarray (H, W) or None
        Dark current per pixel, e-/s, without the hot pixels (None: uniform,
        the detector's).
    hot_index, hot_rate_e_s, hot_telegraphic : ndarray (m,)
        Flat indices of the hot pixels, their extra dark current (high
        state), and whether each is a random-telegraph pixel.
    dead_index, low_index : ndarray
        Flat indices of dead and low-response pixels.
    dead_columns, low_columns : ndarray
        Column indices.
    """

    shape: tuple
    response: np.ndarray
    dark_e_s: object
    hot_index: np.ndarray
    hot_rate_e_s: np.ndarray
    hot_telegraphic: np.ndarray
    dead_index: np.ndarray
    low_index: np.ndarray
    dead_columns: np.ndarray
    low_columns: np.ndarray

    def defect_mask(self) -> np.ndarray:
        """Bool (H, W): hot, dead or low pixels and columns (computed once, read-only)."""
        cached = self.__dict__.get("_mask")
        if cached is not None:
            return cached
        h, w = self.shape
        m = np.zeros(h * w, bool)
        for idx in (self.hot_index, self.dead_index, self.low_index):
            m[idx] = True
        m = m.reshape(h, w)
        m[:, self.dead_columns] = True
        m[:, self.low_columns] = True
        m.setflags(write=False)
        object.__setattr__(self, "_mask", m)
        return m


def draw_defect_maps(sensor, shape, dark_current_e_s: float = 0.0) -> DefectMaps:
    """The fixed-pattern maps of `sensor` (a :class:`~startrack.sensor.Sensor`) on a frame of `shape`.

    Parameters
    ----------
    sensor : Sensor
    shape : (int, int)
        Frame shape (H, W).
    dark_current_e_s : float
        The detector's mean dark current, e-/s (the DSNU is around it).
    """
    h, w = shape
    n = h * w
    check_memory(f"sensor maps of a frame of shape {tuple(shape)}", array_bytes(h, w, itemsize=32),
                 hint="use a smaller frame")
    resp = np.ones(n)
    if sensor.prnu > 0:
        resp = np.maximum(1.0 + sensor.prnu * map_stream(sensor.seed, "prnu").standard_normal(n), 0.0)
    dark = None
    if sensor.dsnu_e_s > 0:
        dark = np.maximum(dark_current_e_s + sensor.dsnu_e_s * map_stream(sensor.seed, "dsnu").standard_normal(n),
                          0.0).reshape(h, w)
        dark.setflags(write=False)
    rng = map_stream(sensor.seed, "hot")
    hot = _pick(rng, n, sensor.hot_pixels)
    rate = sensor.hot_dark_e_s * np.exp(sensor.hot_dark_sigma * rng.standard_normal(hot.size))
    rts = rng.random(hot.size) < sensor.telegraphic
    dead = _pick(map_stream(sensor.seed, "dead"), n, sensor.dead_pixels)
    low = _pick(map_stream(sensor.seed, "low"), n, sensor.low_pixels)
    resp[low] *= sensor.low_response
    resp[dead] = 0.0
    resp = resp.reshape(h, w)
    n_col = sensor.dead_columns + sensor.low_columns
    cols = map_stream(sensor.seed, "columns").choice(w, size=min(n_col, w), replace=False).astype(np.int64)
    dead_c, low_c = np.sort(cols[:sensor.dead_columns]), np.sort(cols[sensor.dead_columns:])
    resp[:, low_c] *= sensor.low_response
    resp[:, dead_c] = 0.0
    for a in (resp, hot, rate, rts, dead, low, dead_c, low_c):
        a.setflags(write=False)
    return DefectMaps((h, w), resp, dark, hot, rate, rts, dead, low, dead_c, low_c)
