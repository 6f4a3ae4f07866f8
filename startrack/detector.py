"""Detector model: from a mean-electron image to the frame a sensor records.

:class:`Detector` applies, per pixel and in this order (all counts in
electrons until the last two steps):

1. mean electrons mu = signal + background_e + dark_current_e_s * exposure_s;
2. shot noise: N ~ Poisson(mu);
3. full-well saturation: N <- min(N, full_well_e);
4. read noise: N + Normal(0, read_noise_e);
5. gain and offset: ADU = N / gain_e_per_adu + offset_adu;
6. rounding to the nearest integer and clipping to [0, 2^bit_depth - 1].

The per-pixel variance before quantisation is therefore mu + read_noise_e^2
(electrons^2); quantisation adds gain^2 / 12. The default bias offset
(:func:`default_offset_adu`) keeps a frame without stars well inside the ADC
range, so step 6 clips nothing; when a recorded frame has more than
:data:`ADC_CLIP_WARN_FRACTION` of its pixels at 0 ADU or at full scale,
:meth:`Detector.record` logs a warning (the noise, or the stars, are cut).
"""

from __future__ import annotations

__all__ = ["Detector", "default_offset_adu", "DEFAULT_OFFSET_ADU", "ADC_CLIP_WARN_FRACTION"]

import logging
from dataclasses import dataclass, field

import numpy as np

from startrack._validate import check_finite, check_frame_shape, check_nonnegative, check_positive
from startrack.errors import ParameterError, ShapeError

log = logging.getLogger(__name__)

#: fraction of a frame's pixels at 0 ADU (or at full scale) above which :meth:`Detector.record` warns
ADC_CLIP_WARN_FRACTION = 1e-3

#: the default bias offset, ADU, before the read-noise and ADC-range rules of :func:`default_offset_adu`
DEFAULT_OFFSET_ADU = 100.0


def default_offset_adu(read_noise_e: float = 10.0, gain_e_per_adu: float = 1.0, bit_depth: int = 16) -> float:
    """The bias offset a :class:`Detector` gets by default, ADU.

    100 ADU, raised to 10 read-noise widths (``10 read_noise_e / gain``)
    when that is more, and lowered to 1/8 of the ADC range
    (``2^bit_depth // 8``) when that is less: a frame without stars keeps
    its read-noise distribution whole (nothing below 0 ADU) and 7/8 of the
    range for the stars. 100 ADU for the default 16-bit, gain 1, 10 e-
    detector; 32 ADU for an 8-bit ADC.

    Examples
    --------
    >>> default_offset_adu(), default_offset_adu(50.0), default_offset_adu(bit_depth=8)
    (100.0, 500.0, 32.0)
    """
    want = max(DEFAULT_OFFSET_ADU, 10.0 * float(read_noise_e) / float(gain_e_per_adu))
    return float(min(round(want), (1 << int(bit_depth)) // 8))


@dataclass(frozen=True, eq=False)
class Detector:
    """An image sensor with shot noise, read noise, dark current, gain, offset, ADC and full well.

    Parameters
    ----------
    shape : (int, int)
        Frame shape (H, W), pixels.
    read_noise_e : float
        Read noise, electrons RMS per pixel; default 10 (the paper's value).
    dark_current_e_s : float
        Dark current, electrons / s / pixel; default 0.
    exposure_s : float
        Exposure time, s (scales the dark current; star and background
        electrons are given per exposure); default 1.
    background_e : float or ndarray (H, W)
        Mean sky/stray-light background, electrons / pixel / exposure; a map
        of the frame shape gives a gradient. Default 0.
    gain_e_per_adu : float
        Electrons per ADU; default 1.
    offset_adu : float, optional
        Bias level added to every pixel, ADU. Default
        :func:`default_offset_adu`: 100 ADU for the default 16-bit, gain 1,
        10 e- detector (at least 10 read-noise widths, at most 1/8 of the
        ADC range). Pixels whose value falls below 0 ADU are clipped to 0,
        which cuts the noise distribution: with ``offset_adu=0`` and no
        background half the pixels are clipped, and :meth:`record` warns.
    bit_depth : int
        ADC bits, 1 to 32. Frames are uint8 up to 8 bits, uint16 up to 16 and
        uint32 above. Default 16.
    full_well_e : float
        Full-well capacity, electrons; default inf (saturation then only
        comes from the ADC range, 2^bit_depth - 1).
    qe : float
        Quantum efficiency in (0, 1], used by :meth:`photons_to_electrons`
        (and by the sky renderer through it); :meth:`expose` takes electrons.

    Examples
    --------
    >>> det = Detector((4, 4), read_noise_e=0, bit_depth=8)
    >>> det.expose(np.full((4, 4), 10.0), rng=1).dtype
    dtype('uint8')
    """

    shape: tuple
    read_noise_e: float = 10.0
    dark_current_e_s: float = 0.0
    exposure_s: float = 1.0
    background_e: object = 0.0
    gain_e_per_adu: float = 1.0
    offset_adu: float | None = None
    bit_depth: int = 16
    full_well_e: float = float("inf")
    qe: float = 1.0
    _bg: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "shape", check_frame_shape("shape", self.shape))
        check_nonnegative("read_noise_e", self.read_noise_e)
        check_nonnegative("dark_current_e_s", self.dark_current_e_s)
        check_positive("exposure_s", self.exposure_s)
        check_positive("gain_e_per_adu", self.gain_e_per_adu)
        if self.offset_adu is not None:
            check_finite("offset_adu", self.offset_adu)
        check_positive("full_well_e", self.full_well_e, allow_inf=True)
        check_positive("qe", self.qe)
        if self.qe > 1:
            raise ParameterError(f"`qe` must be in (0, 1], got {self.qe!r}")
        try:
            bits = int(self.bit_depth)
            ok = bits == self.bit_depth and 1 <= bits <= 32
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ParameterError(f"`bit_depth` must be an integer from 1 to 32, got {self.bit_depth!r}")
        for name in ("read_noise_e", "dark_current_e_s", "exposure_s", "gain_e_per_adu", "full_well_e", "qe"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if self.offset_adu is not None:
            object.__setattr__(self, "offset_adu", float(self.offset_adu))
        object.__setattr__(self, "bit_depth", bits)
        if self.offset_adu is None:
            object.__setattr__(self, "offset_adu", default_offset_adu(self.read_noise_e, self.gain_e_per_adu, bits))
        bg = np.asarray(self.background_e, dtype=float)
        check_nonnegative("background_e", bg)
        if bg.ndim == 0:
            object.__setattr__(self, "background_e", float(bg))
        elif bg.shape != self.shape:
            raise ShapeError(f"`background_e` must be a number or an array of shape {self.shape}, got {bg.shape}")
        else:
            bg = bg.copy()
            bg.setflags(write=False)
            object.__setattr__(self, "background_e", bg)
        object.__setattr__(self, "_bg", bg)

    # -- derived ------------------------------------------------------------
    @property
    def dtype(self):
        """Frame dtype: uint8 (<= 8 bits), uint16 (<= 16) or uint32."""
        return np.uint8 if self.bit_depth <= 8 else np.uint16 if self.bit_depth <= 16 else np.uint32

    @property
    def max_adu(self) -> int:
        """Largest ADC value, 2^bit_depth - 1."""
        return (1 << self.bit_depth) - 1

    @property
    def saturation_adu(self) -> float:
        """Level at and above which a pixel counts as saturated (full well or ADC), ADU.

        min(2^bits - 1, round((full_well_e - 3 read_noise_e) / gain + offset)):
        a pixel at full well reads out with read noise on top (step 4), so the
        full-well level is lowered by three read-noise widths; with
        ``full_well_e=inf`` it is the ADC's top code. Pipelines flag pixels
        >= this value.
        """
        fw = (self.full_well_e - 3.0 * self.read_noise_e) / self.gain_e_per_adu + self.offset_adu
        return float(min(self.max_adu, np.floor(fw + 0.5) if np.isfinite(fw) else np.inf))

    @property
    def dark_e(self) -> float:
        """Mean dark electrons per pixel per exposure."""
        return self.dark_current_e_s * self.exposure_s

    def mean_background_e(self):
        """Mean electrons per pixel without stars: background + dark (scalar or (H, W) array)."""
        return self._bg + self.dark_e

    def pixel_variance_e(self, mean_signal_e=0.0):
        """Model variance of a pixel, electrons^2: signal + background + dark + read_noise^2 (no clipping)."""
        return np.asarray(mean_signal_e, dtype=float) + self.mean_background_e() + self.read_noise_e**2

    def photons_to_electrons(self, photons):
        """Mean photoelectrons of `photons`: qe * photons."""
        return self.qe * np.asarray(photons, dtype=float)

    def adu_to_electrons(self, adu, *, subtract_background: bool = False) -> np.ndarray:
        """Electrons (float64) of ADU values: (adu - offset) * gain, optionally minus background + dark."""
        e = (np.asarray(adu, dtype=float) - self.offset_adu) * self.gain_e_per_adu
        if subtract_background:
            e = e - self.mean_background_e()
        return e

    def electrons_to_adu(self, electrons) -> np.ndarray:
        """Mean ADU (float64, unrounded, unclipped) of electrons: e / gain + offset."""
        return np.asarray(electrons, dtype=float) / self.gain_e_per_adu + self.offset_adu

    # -- frames ---------------------------------------------------------------
    def mean_image_e(self, mean_signal_e) -> np.ndarray:
        """Mean electrons per pixel (float64): signal + background + dark."""
        return self._check_signal(mean_signal_e) + self.mean_background_e()

    def _check_signal(self, s):
        s = np.asarray(s, dtype=float)
        if s.shape != self.shape:
            raise ShapeError(f"`mean_signal_e` must have the detector shape {self.shape}, got {s.shape}")
        if not np.all(np.isfinite(s)) or s.min(initial=0.0) < 0 or s.max(initial=0.0) > 1e15:
            raise ParameterError("`mean_signal_e` must be finite, >= 0 and <= 1e15 e- everywhere")
        return s

    def expose(self, mean_signal_e, rng=None) -> np.ndarray:
        """Record a frame from the mean star signal.

        Parameters
        ----------
        mean_signal_e : ndarray of shape (H, W)
            Mean star electrons per pixel (>= 0), background excluded.
        rng : int, Generator or None
            Random source; ``np.random.default_rng(rng)``.

        Returns
        -------
        ndarray of shape (H, W), dtype :attr:`dtype`
            The ADU frame (steps 1-6 of the module docstring).
        """
        mu = self.mean_image_e(mean_signal_e)
        return self.record(mu, rng)

    def noise_frame(self, rng=None) -> np.ndarray:
        """A frame with no stars: background, dark, read noise, gain, offset, ADC."""
        mu = np.broadcast_to(self.mean_background_e(), self.shape).astype(float)
        return self.record(mu, rng)

    def record(self, mean_image_e, rng=None) -> np.ndarray:
        """Record a frame from the full mean-electron image (steps 2-6 of the module docstring).

        Unlike :meth:`expose`, the image already holds background and dark
        (it is what :meth:`mean_image_e` returns) and is not checked again:
        the renderer, which builds it valid by construction, calls this
        directly.

        Parameters
        ----------
        mean_image_e : ndarray of shape (H, W)
            Mean electrons per pixel including background and dark; finite,
            >= 0 and <= 1e15 (not checked).
        rng : int, Generator or None
            Random source; ``np.random.default_rng(rng)``.

        Returns
        -------
        ndarray of shape (H, W), dtype :attr:`dtype`
            The ADU frame.
        """
        rng = np.random.default_rng(rng)
        e = rng.poisson(mean_image_e).astype(float)
        if np.isfinite(self.full_well_e):
            np.minimum(e, self.full_well_e, out=e)
        if self.read_noise_e > 0:
            e += rng.normal(0.0, self.read_noise_e, size=self.shape)
        if self.gain_e_per_adu != 1.0:
            e /= self.gain_e_per_adu
        if self.offset_adu != 0.0:
            e += self.offset_adu
        np.rint(e, out=e)
        np.clip(e, 0, self.max_adu, out=e)
        frame = e.astype(self.dtype)
        self.warn_if_clipped(frame)
        return frame

    def adc_clipping(self, frame) -> dict:
        """Fractions of the pixels of a recorded frame at the ADC limits.

        Parameters
        ----------
        frame : ndarray
            A frame this detector recorded (ADU).

        Returns
        -------
        dict
            ``at_zero``: fraction of pixels at 0 ADU (the noise cut below
            0); ``at_full_scale``: fraction at 2^bit_depth - 1 ADU (saturated
            by the ADC). Both in [0, 1]; NaN for a frame without pixels.
        """
        a = np.asarray(frame)
        if a.size == 0:
            return {"at_zero": float("nan"), "at_full_scale": float("nan")}
        return {"at_zero": float(np.count_nonzero(a <= 0) / a.size),
                "at_full_scale": float(np.count_nonzero(a >= self.max_adu) / a.size)}

    def warn_if_clipped(self, frame) -> dict:
        """Log a warning when more than :data:`ADC_CLIP_WARN_FRACTION` of `frame` sits at an ADC limit.

        Returns :meth:`adc_clipping` of the frame.
        """
        clip = self.adc_clipping(frame)
        if clip["at_zero"] > ADC_CLIP_WARN_FRACTION:
            log.warning(
                "the ADC clipped %.3g%% of the pixels at 0 ADU: the noise below the bias is cut (offset_adu=%g, "
                "read noise %.3g ADU); use an offset of several read-noise widths, e.g. the default %g ADU",
                100 * clip["at_zero"], self.offset_adu, self.read_noise_e / self.gain_e_per_adu,
                default_offset_adu(self.read_noise_e, self.gain_e_per_adu, self.bit_depth),
            )
        if clip["at_full_scale"] > ADC_CLIP_WARN_FRACTION:
            log.warning(
                "the ADC clipped %.3g%% of the pixels at full scale (%d ADU, %d bits): saturated stars or "
                "background (offset_adu=%g, gain %g e-/ADU)",
                100 * clip["at_full_scale"], self.max_adu, self.bit_depth, self.offset_adu, self.gain_e_per_adu,
            )
        return clip

    # -- description -------------------------------------------------------------
    def describe(self) -> dict:
        """JSON-serialisable settings (a background map is summarised by its mean; see :meth:`from_dict`)."""
        bg = self.background_e
        return {
            "type": "Detector",
            "shape": list(self.shape),
            "read_noise_e": self.read_noise_e,
            "dark_current_e_s": self.dark_current_e_s,
            "exposure_s": self.exposure_s,
            "background_e": float(bg) if np.ndim(bg) == 0 else {"map_mean": float(np.mean(bg))},
            "gain_e_per_adu": self.gain_e_per_adu,
            "offset_adu": self.offset_adu,
            "bit_depth": self.bit_depth,
            "full_well_e": self.full_well_e if np.isfinite(self.full_well_e) else "inf",
            "qe": self.qe,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Detector:
        """Detector from :meth:`describe` output (a scalar background only)."""
        kw = {k: v for k, v in d.items() if k != "type"}
        if isinstance(kw.get("background_e"), dict):
            raise ParameterError("`background_e` map cannot be restored from a description; pass the map")
        kw["full_well_e"] = float(kw.get("full_well_e", "inf"))
        return cls(**kw)
