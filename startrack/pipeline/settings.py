"""The settings of the frame pipeline: one frozen object, validated once, shared by every stage."""

from __future__ import annotations

__all__ = ["PipelineSettings"]

import inspect
from dataclasses import dataclass

import numpy as np

from startrack._validate import check_count, check_nonnegative, check_odd_roi, check_positive, check_sigma_psf
from startrack.acquire import global_background, local_background
from startrack.acquire.calibration import calibration_inputs
from startrack.acquire.cosmics import COSMIC_METHODS
from startrack.acquire.streaks import check_smear
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError, StartrackError
from startrack.limits import check_memory

#: ways of finding the ROI centres
MODES = ("acquisition", "tracking")
#: background estimates
BACKGROUNDS = ("global", "local")
#: the background function of each estimate, whose keywords ``background_options`` may set
_BACKGROUND_FUNCTIONS = {"global": global_background, "local": local_background}
#: largest PSF radius accepted, px (wider than any frame; beyond it the PSF arithmetic overflows)
MAX_SIGMA_PSF = 1e4
#: largest gain accepted, e- per ADU (no sensor comes near; beyond, the noise arithmetic overflows)
MAX_GAIN_E_PER_ADU = 1e9


def _number(name: str, value, allowed: str) -> float:
    """`value` as a float if it is a single real number (not a string, not an array); else ParameterError."""
    try:
        ok = np.ndim(value) == 0 and np.asarray(value).dtype.kind in "biuf"
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"`{name}` must be {allowed}, got {value!r} ({type(value).__name__})")
    return float(value)


def _checked(check, name: str, value, *args, **kwargs):
    """``check(name, value, ...)``; a bare TypeError, ValueError or OverflowError from a value it cannot
    even compare (a dict, an object, inf where an integer is needed) becomes ParameterError naming `name`."""
    try:
        return check(name, value, *args, **kwargs)
    except StartrackError:
        raise
    except (TypeError, ValueError, OverflowError):
        text = repr(value)
        raise ParameterError(
            f"`{name}` got a value of the wrong kind: {text if len(text) <= 60 else text[:57] + '...'} "
            f"({type(value).__name__})"
        ) from None


def _choice(name: str, value, allowed) -> str:
    """`value` if it is one of the strings `allowed`; ParameterError naming `name` otherwise (any type)."""
    if not isinstance(value, str) or value not in allowed:
        raise ParameterError(f"`{name}` must be one of {list(allowed)}, got {value!r}")
    return value


def _background_keywords(method: str) -> tuple:
    """The keywords ``background_options`` may hold for `method` (all but the frame and the mask)."""
    params = inspect.signature(_BACKGROUND_FUNCTIONS[method]).parameters
    return tuple(n for n, p in params.items() if p.kind is p.KEYWORD_ONLY and n != "mask")


@dataclass(frozen=True)
class PipelineSettings:
    """Everything :func:`~startrack.pipeline.process_frame` needs besides the frame and its per-frame inputs.

    The fields are :func:`~startrack.pipeline.process_frame`'s keywords of
    the same names and defaults (see there for their meaning); the per-frame
    inputs ``predicted``, ``truth`` and ``mask`` are not part of it. Built
    once, the settings are checked once: a bad value raises ParameterError
    naming the keyword.

    Attributes
    ----------
    estimator : str or callable
        Registered estimator name or estimator object.
    roi : int
        ROI side k, odd >= 3 (stored as int).
    sigma_psf : float, (float, float), "auto" or None
        PSF radius sigma_g, px, > 0 and at most 1e4 (a number is stored as
        float, a pair as a tuple of floats); ``"auto"`` is fitted on each
        frame.
    read_noise_e : float or None
        Pixel noise for the estimators that model it, e- RMS.
    camera : Camera or None
        Adds angles and unit vectors.
    background : {"global", "local"}
    threshold : float
        Detection threshold in units of the background noise.
    mode : {"acquisition", "tracking"}
    lut : Lut, str, path or None
        LUT (or a file / shipped name) for ``cog_lut``.
    gain_e_per_adu : float
        Electrons per ADU, in (0, 1e9].
    saturation : float or None
        Saturation level, ADU, finite and > 0; None: the dtype maximum of
        integer frames.
    estimator_settings : dict or None
        More estimator settings (override the ones the pipeline offers).
    search_radius : int
        Half-size of the maximum filter, px, an integer >= 1 (its window
        must fit the memory limit of :mod:`startrack.limits`).
    edge_margin : int
        Drop maxima closer than this to the border, px.
    match_radius : float
        Largest distance of a match to truth, px.
    hot_fraction : float
        In [0, 1]; see :func:`startrack.acquire.hot_pixel_flags`.
    background_options : dict or None
        Keywords of the background function
        (:func:`startrack.acquire.global_background` or
        :func:`~startrack.acquire.local_background`); an unknown key raises
        ParameterError listing the allowed ones.
    elliptical_psf : bool
        With ``sigma_psf="auto"``: keep the fitted (sigma_x, sigma_y) pair.
    min_snr : float
        Detections whose SNR over the 3 x 3 pixels around the ROI centre
        (paper Eq. 29) is below this carry LOW_SNR (default 3.5; 0 flags
        none). Most noise peaks that pass the detection threshold have an
        SNR of 1 to 2.
    psf_check : bool
        Fit a single PSF to every ROI and flag PSF_MISMATCH where it does not
        fit (an unresolved close pair; default True). It costs about 2-4 ms
        per frame of 100-200 stars; False skips it (``docs/blending.md``).
    dark, flat : ndarray (H, W), MasterDark / MasterFlat, or None
        Master dark (ADU) subtracted and relative response (> 0) divided
        before anything else (:func:`startrack.acquire.calibration.calibrate_frame`);
        checked once here (finite; a flat > 0).
    defect_map : ndarray (H, W) bool or None
        Known defect pixels, masked; stored with the defects of a
        MasterDark / MasterFlat given as `dark` / `flat` added.
    cosmic_rays : None, "reject", "sharpness" or "lacosmic"
        Single-frame cosmic-ray rejection (:mod:`startrack.acquire.cosmics`);
        "reject" is the default method, "sharpness".
    smear_px : None, (float, float) or "auto"
        The image motion during the exposure (dx, dy), px: the search runs a
        matched filter along that streak and the ROIs cover it
        (``docs/streaks.md``); "auto" searches a bank of lengths and
        directions (acquisition only); None (default): static spots. Stored
        as a tuple of floats.

    Raises
    ------
    ParameterError
        A bad value or a value of the wrong type (a string for a number, a
        camera that is not a :class:`~startrack.camera.Camera`); the message
        names the keyword.
    """

    estimator: object = "cog_lut"
    roi: int = 3
    sigma_psf: object = None
    read_noise_e: float | None = None
    camera: object = None
    background: str = "global"
    threshold: float = 5.0
    mode: str = "acquisition"
    lut: object = None
    gain_e_per_adu: float = 1.0
    saturation: float | None = None
    estimator_settings: dict | None = None
    search_radius: int = 2
    edge_margin: int = 0
    match_radius: float = 2.0
    hot_fraction: float = 0.05
    background_options: dict | None = None
    elliptical_psf: bool = False
    min_snr: float = 3.5
    psf_check: bool = True
    smear_px: object = None
    dark: object = None
    flat: object = None
    defect_map: object = None
    cosmic_rays: object = None

    def __post_init__(self):
        _choice("mode", self.mode, MODES)
        _choice("background", self.background, BACKGROUNDS)
        if not (isinstance(self.estimator, str) or callable(self.estimator)):
            raise ParameterError(
                f"`estimator` must be a registered name (str) or an estimator callable, got {self.estimator!r} "
                f"({type(self.estimator).__name__})"
            )
        self._set("roi", _checked(check_odd_roi, "roi", self.roi, minimum=3))
        threshold = _number("threshold", self.threshold, "a number >= 0 (background noise units)")
        self._set("threshold", float(check_nonnegative("threshold", threshold)))
        gain = _number("gain_e_per_adu", self.gain_e_per_adu, f"a number in (0, {MAX_GAIN_E_PER_ADU:g}] (e- per ADU)")
        if not 0 < gain <= MAX_GAIN_E_PER_ADU:
            raise ParameterError(
                f"`gain_e_per_adu` must be a number in (0, {MAX_GAIN_E_PER_ADU:g}] (e- per ADU), got {gain!r}")
        self._set("gain_e_per_adu", gain)
        if self.read_noise_e is not None:
            rn = _number("read_noise_e", self.read_noise_e, "None or a number >= 0 (e-)")
            self._set("read_noise_e", float(check_nonnegative("read_noise_e", rn)))
        if isinstance(self.sigma_psf, str):
            if self.sigma_psf != "auto":
                raise ParameterError(f"`sigma_psf` must be a number > 0 or 'auto', got {self.sigma_psf!r}")
        elif self.sigma_psf is not None:
            sigma = _checked(check_sigma_psf, "sigma_psf", self.sigma_psf)
            if max(sigma if isinstance(sigma, tuple) else (sigma,)) > MAX_SIGMA_PSF:
                raise ParameterError(
                    f"`sigma_psf` must be at most {MAX_SIGMA_PSF:g} px (a PSF far wider than any frame), got {sigma!r}")
            self._set("sigma_psf", sigma)
        if self.saturation is not None:
            sat = _number("saturation", self.saturation, "None or a finite number > 0 (ADU)")
            self._set("saturation", float(check_positive("saturation", sat)))
        if self.camera is not None and not isinstance(self.camera, Camera):
            raise ParameterError(
                f"`camera` must be None or a startrack.Camera (e.g. Camera.from_fov(fov_deg, frame.shape)), "
                f"got {self.camera!r} ({type(self.camera).__name__})"
            )
        radius = _checked(check_count, "search_radius", _number("search_radius", self.search_radius,
                                                                "an integer >= 1 (px)"), minimum=1)
        # the maximum filter's window, (2 r + 1)^2 pixels, must fit in memory
        check_memory(f"the maximum search window of `search_radius`={radius}", 8 * (2 * radius + 1) ** 2,
                     hint="use a search radius of a few pixels")
        _checked(check_count, "edge_margin", _number("edge_margin", self.edge_margin, "an integer >= 0 (px)"),
                 minimum=0)
        check_positive("match_radius", _number("match_radius", self.match_radius, "a number > 0 (px)"))
        min_snr = _number("min_snr", self.min_snr, "a number >= 0 (3 x 3 SNR)")
        self._set("min_snr", float(check_nonnegative("min_snr", min_snr)))
        if not isinstance(self.psf_check, (bool, np.bool_)):
            raise ParameterError(f"`psf_check` must be True or False, got {self.psf_check!r}")
        self._set("psf_check", bool(self.psf_check))
        self._check_smear()
        self._check_calibration()
        hot = _number("hot_fraction", self.hot_fraction, "a number in [0, 1]")
        if not 0.0 <= hot <= 1.0:
            raise ParameterError(f"`hot_fraction` must be a number in [0, 1], got {self.hot_fraction!r}")
        for name in ("estimator_settings", "background_options"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, dict):
                raise ParameterError(f"`{name}` must be None or a dict, got {value!r} ({type(value).__name__})")
        if self.background_options:
            allowed = _background_keywords(self.background)
            unknown = sorted(set(self.background_options) - set(allowed))
            if unknown:
                raise ParameterError(
                    f"`background_options` has unknown key(s) {unknown} for background={self.background!r}; "
                    f"allowed: {list(allowed)}"
                )

    def _check_calibration(self):
        """dark, flat, defect_map checked once (arrays; `defect_map` gains the masters' defects), cosmic_rays."""
        dark, flat, defects = calibration_inputs(self.dark, self.flat, self.defect_map)
        self._set("dark", dark)
        self._set("flat", flat)
        self._set("defect_map", defects)
        allowed = (None, "reject", *COSMIC_METHODS)
        if not (self.cosmic_rays is None or (isinstance(self.cosmic_rays, str) and self.cosmic_rays in allowed)):
            raise ParameterError(f"`cosmic_rays` must be one of {list(allowed)}, got {self.cosmic_rays!r}")
        if self.cosmic_rays == "reject":
            self._set("cosmic_rays", COSMIC_METHODS[0])

    def _check_smear(self):
        """`smear_px`: None, "auto" (acquisition only) or a finite pair, stored as a tuple of floats."""
        if self.smear_px is None:
            return
        if isinstance(self.smear_px, str):
            if self.smear_px != "auto":
                raise ParameterError(f"`smear_px` must be None, 'auto' or a pair (dx, dy) of numbers (px), "
                                     f"got {self.smear_px!r}")
            if self.mode != "acquisition":
                raise ParameterError("`smear_px`='auto' needs the maximum search (mode='acquisition'); in "
                                     f"mode={self.mode!r} pass the streak vector (dx, dy) in px")
            return
        self._set("smear_px", check_smear(self.smear_px))

    def _set(self, name, value):
        object.__setattr__(self, name, value)

    @property
    def estimator_name(self) -> str:
        """The estimator's registry name, or the repr of an estimator object (for the table's meta)."""
        return self.estimator if isinstance(self.estimator, str) else repr(self.estimator)

    def frame_meta(self, shape) -> dict:
        """The settings part of a star table's ``meta`` for a frame of `shape` (H, W).

        Raises
        ------
        ShapeError
            The settings' camera was built for frames of another shape (its
            angles would be wrong).
        """
        if self.camera is not None and tuple(self.camera.shape) != tuple(shape):
            raise ShapeError(
                f"`camera` was built for frames of shape (H, W) = {tuple(self.camera.shape)} but the frame has shape "
                f"{tuple(shape)}; build the camera for this frame, e.g. Camera.from_fov(fov_deg, frame.shape)"
            )
        return {
            "estimator": self.estimator_name,
            "roi": self.roi,
            "mode": self.mode,
            "background": self.background,
            "threshold": self.threshold,
            "shape": tuple(shape),
            "gain_e_per_adu": self.gain_e_per_adu,
            **self._calibration_meta(shape),
        }

    def _calibration_meta(self, shape) -> dict:
        """ShapeError unless the dark, flat and defect map have the frame's shape; their part of the meta."""
        maps = {k: getattr(self, k) for k in ("dark", "flat", "defect_map") if getattr(self, k) is not None}
        for k, v in maps.items():
            if v.shape != tuple(shape):
                raise ShapeError(f"`{k}` has shape {v.shape}, the frame has {tuple(shape)}: calibration maps must be "
                                 "made for the frame's sensor and binning")
        if not maps and self.cosmic_rays is None:
            return {}
        return {"dark": "dark" in maps, "flat": "flat" in maps, "cosmic_rays": self.cosmic_rays,
                "n_defect_pixels": int(np.count_nonzero(self.defect_map)) if "defect_map" in maps else 0}
