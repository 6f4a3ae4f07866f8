"""The Sensor: every non-ideal effect of a real image sensor, in one immutable, seeded description.

The default ``Sensor()`` is ideal (no effect at all); the renderer then
makes exactly the frames it makes without a sensor. With effects, the mean
electrons of a pixel are

    mu = R * (V * (K * stars + sky) + stray + limb) + t * (D + hot) + cosmic

with K * the pixel response (crosstalk after collection; intra-pixel
sensitivity and diffusion enter the star stamps, :mod:`.response`), V the
vignetting, stray and limb the additive smooth fields
(:mod:`.illumination`), R the photo-response map (PRNU, dead and low pixels
and columns), D the dark-current map (the detector's dark current with DSNU),
hot the hot pixels' extra dark current (random-telegraph pixels in this
frame's state) (:mod:`.defects`), t the exposure, and cosmic the charge of
this frame's cosmic-ray hits (:mod:`.cosmic`), added to the mean so that
the recorded hit also carries its shot noise. The detector then records mu
(shot noise, full well, read noise, gain, ADC).

The maps depend only on the sensor's `seed` and the frame shape (the same
sensor gives the same maps frame after frame); the telegraph states and the
cosmic-ray hits are drawn per frame from the render's `rng`.
"""

from __future__ import annotations

__all__ = ["Sensor", "SensorFrame"]

from dataclasses import dataclass, field, fields

import numpy as np

from startrack._validate import check_choice, check_count, check_finite, check_nonnegative, check_positive
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.sensor.cosmic import CosmicHits, draw_cosmic_hits
from startrack.sensor.defects import DefectMaps, draw_defect_maps
from startrack.sensor.illumination import VIGNETTING_MODELS, limb_glow_map, stray_light_map, vignetting_map
from startrack.sensor.response import PixelResponse, ResponseGaussian
from startrack.table import Table

_FRACTIONS = ("hot_pixels", "telegraphic", "telegraph_duty", "telegraph_low", "dead_pixels", "low_pixels",
              "low_response")
_NONNEG = ("hot_dark_e_s", "hot_dark_sigma", "dsnu_e_s", "prnu", "stray_light_e", "limb_glow_e", "cosmic_rate")
_POSITIVE = ("limb_scale_px", "pixel_pitch_um", "cosmic_depth_um", "cosmic_e_per_um", "cosmic_width_e_per_um")
_ANGLES = ("stray_light_angle_deg", "limb_angle_deg")
_RESPONSE = ("crosstalk", "crosstalk_kernel", "allow_charge_loss", "intrapixel", "intrapixel_map",
             "intrapixel_subpixels", "diffusion_px")


@dataclass(frozen=True)
class SensorFrame:
    """What the sensor did to one frame.

    Attributes
    ----------
    mean_e : ndarray (H, W)
        Mean electrons per pixel, everything included (what the detector records).
    events : Table
        One row per defect and hit: ``kind`` (``hot``, ``hot_rts``,
        ``dead``, ``low``, ``dead_column``, ``low_column``, ``cosmic``),
        ``x``, ``y`` (px; a column has y = -1; a hit's entry point),
        ``x_end``, ``y_end`` (a hit's exit point, else x, y), ``value`` (hot:
        dark current in this frame's state, e-/s; dead / low: response;
        cosmic: deposited charge, e-), ``high`` (telegraph state: 1 high, 0
        low, -1 not telegraphic), ``n_pixels`` (pixels a hit touches on the frame).
    defect_mask, hit_mask : ndarray (H, W) of bool
        Pixels of a known defect; pixels with cosmic-ray charge.
    """

    mean_e: np.ndarray
    events: Table
    defect_mask: np.ndarray
    hit_mask: np.ndarray

    def star_flags(self, x, y) -> np.ndarray:
        """``DEFECT`` / ``COSMIC_RAY`` bits (int64) for stars whose 3 x 3 around the centre pixel touches one."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        out = np.zeros(len(x), np.int64)
        if len(x) == 0:
            return out
        h, w = self.defect_mask.shape
        ix = np.floor(x + 0.5).astype(np.int64)
        iy = np.floor(y + 0.5).astype(np.int64)
        off = np.array([-1, 0, 1])
        rows = iy[:, None, None] + off[None, :, None]
        cols = ix[:, None, None] + off[None, None, :]
        inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
        r, c = np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)
        out[(inside & self.defect_mask[r, c]).any(axis=(1, 2))] |= int(Flag.DEFECT)
        out[(inside & self.hit_mask[r, c]).any(axis=(1, 2))] |= int(Flag.COSMIC_RAY)
        return out


@dataclass(frozen=True, eq=False)
class Sensor:
    """A real image sensor's pixel response, defects, non-uniformity, stray light and cosmic rays.

    All parameters are keyword-only in spirit and default to an ideal
    sensor. Fractions are per pixel (probabilities), in [0, 1].

    Parameters
    ----------
    seed : int
        Seed of the fixed-pattern maps (>= 0), default 0.
    crosstalk, crosstalk_kernel, allow_charge_loss, intrapixel, intrapixel_map, intrapixel_subpixels, diffusion_px
        The pixel response (:class:`~startrack.sensor.response.PixelResponse`):
        nearest-neighbour coupling alpha (or (alpha_x, alpha_y)), or an
        explicit 3 x 3 kernel that sums to 1 (less only with
        `allow_charge_loss`); intra-pixel edge-sensitivity loss (depth of
        1 - depth (2u)^2) or an N x N sub-pixel map; charge-diffusion sigma, px.
    hot_pixels : float
        Fraction of hot pixels (realistic: 1e-5 to 1e-3).
    hot_dark_e_s, hot_dark_sigma : float
        Median extra dark current of a hot pixel, e-/s (default 200), and the
        ln-sigma of its log-normal distribution (default 1).
    telegraphic : float
        Fraction of the hot pixels that are random-telegraph pixels (default 0.2).
    telegraph_duty, telegraph_low : float
        Probability of the high state in a frame (default 0.5); low-state
        rate over high-state rate (default 0.1).
    dead_pixels, low_pixels : float
        Fractions of dead (response 0) and low-response pixels.
    low_response : float
        Response of low pixels and columns (default 0.5).
    dead_columns, low_columns : int
        Numbers of dead and low-response columns.
    dsnu_e_s : float
        Dark-signal non-uniformity: RMS of the per-pixel dark current, e-/s.
    prnu : float
        Photo-response non-uniformity: RMS of the per-pixel response (0.01 = 1 %).
    vignetting : float
        Light lost at the frame corners, in [0, 1) (0.2 = 20 %).
    vignetting_model : {"poly", "cos4"}
        1 - v (r / r_corner)^2, or cos^4 with the focal length that loses v at the corner.
    stray_light_e, stray_light_angle_deg : float
        Linear stray-light ramp, e-/pixel at the bright edge (0 at the
        other), and the direction it comes from (deg, 0 = +x, 90 = +y).
    limb_glow_e, limb_angle_deg, limb_scale_px : float
        Limb glow: e-/pixel at the frame edge facing the limb, its direction
        (deg) and its exponential fall-off length (px, default 200).
    cosmic_rate : float
        Cosmic-ray hits per cm^2 per s (LEO outside the SAA: about 1 to 10).
    pixel_pitch_um : float
        Pixel pitch, um (default 5.5): the sensor area for the hit rate and
        the track lengths.
    cosmic_depth_um, cosmic_e_per_um, cosmic_width_e_per_um : float
        Sensitive depth (default 10 um), most probable charge per um of path
        (default 80 e-/um) and the Moyal scale (default 8 e-/um)
        (:mod:`~startrack.sensor.cosmic`).

    Examples
    --------
    >>> Sensor().is_ideal
    True
    >>> Sensor(hot_pixels=1e-4, cosmic_rate=5).is_ideal
    False
    """

    seed: int = 0
    crosstalk: object = 0.0
    crosstalk_kernel: object = None
    allow_charge_loss: bool = False
    intrapixel: float = 0.0
    intrapixel_map: object = None
    intrapixel_subpixels: int = 8
    diffusion_px: float = 0.0
    hot_pixels: float = 0.0
    hot_dark_e_s: float = 200.0
    hot_dark_sigma: float = 1.0
    telegraphic: float = 0.2
    telegraph_duty: float = 0.5
    telegraph_low: float = 0.1
    dead_pixels: float = 0.0
    low_pixels: float = 0.0
    low_response: float = 0.5
    dead_columns: int = 0
    low_columns: int = 0
    dsnu_e_s: float = 0.0
    prnu: float = 0.0
    vignetting: float = 0.0
    vignetting_model: str = "poly"
    stray_light_e: float = 0.0
    stray_light_angle_deg: float = 0.0
    limb_glow_e: float = 0.0
    limb_angle_deg: float = 0.0
    limb_scale_px: float = 200.0
    cosmic_rate: float = 0.0
    pixel_pitch_um: float = 5.5
    cosmic_depth_um: float = 10.0
    cosmic_e_per_um: float = 80.0
    cosmic_width_e_per_um: float = 8.0
    _response: PixelResponse = field(init=False, repr=False, compare=False)
    _cache: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        if isinstance(self.seed, (bool, np.bool_)) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ParameterError(f"`seed` must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        resp = PixelResponse(**{k: getattr(self, k) for k in _RESPONSE})
        object.__setattr__(self, "_response", resp)
        for k in _RESPONSE:
            object.__setattr__(self, k, getattr(resp, k))
        for k in _FRACTIONS:
            v = getattr(self, k)
            check_nonnegative(k, v)
            if float(v) > 1:
                raise ParameterError(f"`{k}` must be a fraction in [0, 1], got {v!r}")
            object.__setattr__(self, k, float(v))
        for k in _NONNEG:
            check_nonnegative(k, getattr(self, k))
            object.__setattr__(self, k, float(getattr(self, k)))
        for k in _POSITIVE:
            check_positive(k, getattr(self, k))
            object.__setattr__(self, k, float(getattr(self, k)))
        for k in _ANGLES:
            check_finite(k, getattr(self, k))
            object.__setattr__(self, k, float(getattr(self, k)))
        for k in ("dead_columns", "low_columns"):
            object.__setattr__(self, k, check_count(k, getattr(self, k), minimum=0))
        check_nonnegative("vignetting", self.vignetting)
        if self.vignetting >= 1:
            raise ParameterError(f"`vignetting` (light lost at the corners) must be in [0, 1), got {self.vignetting!r}")
        object.__setattr__(self, "vignetting", float(self.vignetting))
        check_choice("vignetting_model", self.vignetting_model, VIGNETTING_MODELS)
        if self.prnu > 0.3:
            raise ParameterError(f"`prnu` must be at most 0.3 (the response map is clipped at 0 beyond), "
                                 f"got {self.prnu!r}")
        object.__setattr__(self, "_cache", {})

    # -- parts ---------------------------------------------------------------------
    @property
    def response(self) -> PixelResponse:
        """The pixel response (crosstalk, intra-pixel sensitivity, diffusion)."""
        return self._response

    @property
    def is_ideal(self) -> bool:
        """True when no effect is on: the renderer then ignores the sensor."""
        return self.response.is_ideal and not self.has_maps and not self.has_fields and self.cosmic_rate == 0

    @property
    def has_maps(self) -> bool:
        """True when a fixed-pattern map (PRNU, DSNU, hot, dead, low) is not trivial."""
        return bool(self.prnu or self.dsnu_e_s or self.hot_pixels or self.dead_pixels or self.low_pixels
                    or self.dead_columns or self.low_columns)

    @property
    def has_fields(self) -> bool:
        """True when vignetting, stray light or limb glow is on."""
        return bool(self.vignetting or self.stray_light_e or self.limb_glow_e)

    def check_shape(self, shape) -> None:
        """ParameterError when the sensor's columns do not fit a frame of `shape`."""
        if self.dead_columns + self.low_columns > shape[1]:
            raise ParameterError(f"`dead_columns` + `low_columns` = {self.dead_columns + self.low_columns} exceeds "
                                 f"the frame's {shape[1]} columns")

    def collection_psf(self, sigma) -> ResponseGaussian:
        """Stamps of a Gaussian optical PSF (sigma px, or a pair) with this sensor's diffusion and intra-pixel
        sensitivity, before crosstalk (which :meth:`expose` applies to the whole frame)."""
        r = self.response
        return ResponseGaussian(sigma, PixelResponse(intrapixel=r.intrapixel, intrapixel_map=r.intrapixel_map,
                                                     intrapixel_subpixels=r.intrapixel_subpixels,
                                                     diffusion_px=r.diffusion_px))

    def maps(self, shape, dark_current_e_s: float = 0.0) -> DefectMaps:
        """The fixed-pattern maps on a frame of `shape` (cached; the same for every frame)."""
        shape = (int(shape[0]), int(shape[1]))
        self.check_shape(shape)
        key = ("maps", shape, float(dark_current_e_s))
        if key not in self._cache:
            self._cache.clear()
            self._cache[key] = draw_defect_maps(self, shape, float(dark_current_e_s))
        return self._cache[key]

    def vignetting_map(self, shape) -> np.ndarray:
        """Vignetting factor (H, W) (:func:`~startrack.sensor.illumination.vignetting_map`)."""
        return vignetting_map(shape, self.vignetting, self.vignetting_model)

    def additive_light_e(self, shape) -> np.ndarray:
        """Stray-light ramp plus limb glow (H, W), e-/pixel."""
        return (stray_light_map(shape, self.stray_light_e, self.stray_light_angle_deg)
                + limb_glow_map(shape, self.limb_glow_e, self.limb_angle_deg, self.limb_scale_px))

    def cosmic_hits(self, shape, exposure_s: float, rng) -> CosmicHits:
        """This frame's cosmic-ray hits (:func:`~startrack.sensor.cosmic.draw_cosmic_hits`); `rng` a Generator."""
        return draw_cosmic_hits(self.cosmic_rate, shape, self.pixel_pitch_um, exposure_s, rng,
                                depth_um=self.cosmic_depth_um, e_per_um=self.cosmic_e_per_um,
                                width_e_per_um=self.cosmic_width_e_per_um)

    # -- a frame -------------------------------------------------------------------
    def expose(self, star_e, *, background_e=0.0, dark_current_e_s: float = 0.0, exposure_s: float = 1.0,
               rng=None) -> SensorFrame:
        """The mean electrons of a frame through this sensor (module docstring).

        Parameters
        ----------
        star_e : ndarray (H, W)
            Mean star electrons collected per pixel (intra-pixel sensitivity and
            diffusion already in the stamps), before crosstalk.
        background_e : float or ndarray (H, W)
            Sky background, e-/pixel/exposure (the detector's).
        dark_current_e_s, exposure_s : float
            The detector's dark current (e-/s) and exposure (s).
        rng : numpy Generator or None
            This frame's randomness (telegraph states, cosmic rays). None:
            the expected frame (telegraph pixels at their mean rate, no hits).

        Returns
        -------
        SensorFrame
        """
        star_e = np.asarray(star_e, dtype=float)
        shape = star_e.shape
        maps = self.maps(shape, dark_current_e_s)
        light = self.response.apply_crosstalk(star_e) + background_e
        if self.vignetting:
            light = light * self.vignetting_map(shape)
        if self.stray_light_e or self.limb_glow_e:
            light = light + self.additive_light_e(shape)
        mean = light * maps.response
        dark = maps.dark_e_s if maps.dark_e_s is not None else np.full(shape, float(dark_current_e_s))
        dark = dark * exposure_s
        rts = maps.hot_telegraphic
        if rng is None:
            state = np.full(rts.size, -1, np.int64)
            level = np.where(rts, self.telegraph_duty + (1 - self.telegraph_duty) * self.telegraph_low, 1.0)
        else:
            high = rng.random(rts.size) < self.telegraph_duty
            state = np.where(rts, high.astype(np.int64), -1)
            level = np.where(rts & ~high, self.telegraph_low, 1.0)
        hot_rate = maps.hot_rate_e_s * level
        flat = dark.ravel()
        np.add.at(flat, maps.hot_index, hot_rate * exposure_s)
        mean = mean + flat.reshape(shape)
        hits = None
        hit_mask = np.zeros(shape, bool)
        if rng is not None and self.cosmic_rate > 0:
            hits = self.cosmic_hits(shape, exposure_s, rng)
            mean = mean + hits.image(shape)
            hit_mask.ravel()[hits.pixel_index] = True
        np.maximum(mean, 0.0, out=mean)
        events = self._events(shape, maps, hot_rate, state, hits)
        return SensorFrame(mean, events, maps.defect_mask(), hit_mask)

    def _events(self, shape, maps, hot_rate, state, hits) -> Table:
        h, w = shape
        parts = []

        def add(kind, x, y, value, *, x_end=None, y_end=None, high=None, npix=None):
            n = len(x)
            parts.append({"kind": np.full(n, kind, dtype="<U11"), "x": np.asarray(x, float), "y": np.asarray(y, float),
                          "x_end": np.asarray(x if x_end is None else x_end, float),
                          "y_end": np.asarray(y if y_end is None else y_end, float),
                          "value": np.broadcast_to(np.asarray(value, float), (n,)),
                          "high": np.full(n, -1, np.int64) if high is None else np.asarray(high, np.int64),
                          "n_pixels": np.ones(n, np.int64) if npix is None else np.asarray(npix, np.int64)})

        hi, rts = maps.hot_index, maps.hot_telegraphic
        add("hot", hi[~rts] % w, hi[~rts] // w, hot_rate[~rts])
        add("hot_rts", hi[rts] % w, hi[rts] // w, hot_rate[rts], high=state[rts])
        add("dead", maps.dead_index % w, maps.dead_index // w, 0.0)
        add("low", maps.low_index % w, maps.low_index // w, self.low_response)
        add("dead_column", maps.dead_columns, np.full(len(maps.dead_columns), -1.0), 0.0, npix=np.full(
            len(maps.dead_columns), h))
        add("low_column", maps.low_columns, np.full(len(maps.low_columns), -1.0), self.low_response,
            npix=np.full(len(maps.low_columns), h))
        if hits is not None:
            add("cosmic", hits.x, hits.y, hits.charge_e, x_end=hits.x_end, y_end=hits.y_end, npix=hits.n_pixels)
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        return Table(cols, {"units": {"value": "hot: e-/s; dead/low: response; cosmic: e-"}})

    # -- description ---------------------------------------------------------------
    def describe(self) -> dict:
        """JSON-serialisable settings; :meth:`from_dict` rebuilds the same sensor (the same maps)."""
        d = {"type": "Sensor"}
        for f in fields(self):
            if f.name.startswith("_"):
                continue
            v = getattr(self, f.name)
            if f.name in _RESPONSE:
                v = self.response.describe()[f.name]
            d[f.name] = v
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Sensor:
        """A Sensor from :meth:`describe` output."""
        if not isinstance(d, dict):
            raise ParameterError(f"a sensor description must be a dict, got {type(d).__name__}")
        kw = {k: v for k, v in d.items() if k != "type"}
        names = {f.name for f in fields(cls) if not f.name.startswith("_")}
        unknown = sorted(set(kw) - names)
        if unknown:
            raise ParameterError(f"unknown sensor setting(s) {unknown}; known: {sorted(names)}")
        return cls(**kw)

    def __eq__(self, other):
        return isinstance(other, Sensor) and self.describe() == other.describe()

    def __hash__(self):
        return hash(repr(sorted((k, repr(v)) for k, v in self.describe().items())))
