"""The settings of the frame pipeline: one frozen object, validated once, shared by every stage."""

from __future__ import annotations

__all__ = ["PipelineSettings"]

from dataclasses import dataclass

from startrack._validate import check_choice, check_nonnegative, check_odd_roi, check_positive, check_sigma_psf
from startrack.errors import ParameterError

#: ways of finding the ROI centres
MODES = ("acquisition", "tracking")
#: background estimates
BACKGROUNDS = ("global", "local")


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
        PSF radius sigma_g, px (a number is stored as float, a pair as a
        tuple of floats); ``"auto"`` is fitted on each frame.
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
        Electrons per ADU.
    saturation : float or None
        Saturation level, ADU; None: the dtype maximum of integer frames.
    estimator_settings : dict or None
        More estimator settings (override the ones the pipeline offers).
    search_radius : int
        Half-size of the maximum filter, px.
    edge_margin : int
        Drop maxima closer than this to the border, px.
    match_radius : float
        Largest distance of a match to truth, px.
    hot_fraction : float
        See :func:`startrack.acquire.hot_pixel_flags`.
    background_options : dict or None
        Keywords of the background function.
    elliptical_psf : bool
        With ``sigma_psf="auto"``: keep the fitted (sigma_x, sigma_y) pair.

    Raises
    ------
    ParameterError
        A bad value; the message names the keyword.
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

    def __post_init__(self):
        check_choice("mode", self.mode, MODES)
        check_choice("background", self.background, BACKGROUNDS)
        self._set("roi", check_odd_roi("roi", self.roi, minimum=3))
        self._set("threshold", float(check_nonnegative("threshold", self.threshold)))
        self._set("gain_e_per_adu", float(check_positive("gain_e_per_adu", self.gain_e_per_adu)))
        if self.read_noise_e is not None:
            self._set("read_noise_e", float(check_nonnegative("read_noise_e", self.read_noise_e)))
        if isinstance(self.sigma_psf, str):
            if self.sigma_psf != "auto":
                raise ParameterError(f"`sigma_psf` must be a number > 0 or 'auto', got {self.sigma_psf!r}")
        elif self.sigma_psf is not None:
            self._set("sigma_psf", check_sigma_psf("sigma_psf", self.sigma_psf))
        if self.saturation is not None:
            self._set("saturation", float(self.saturation))
        check_positive("search_radius", self.search_radius)
        check_nonnegative("edge_margin", self.edge_margin)
        check_positive("match_radius", self.match_radius)

    def _set(self, name, value):
        object.__setattr__(self, name, value)

    @property
    def estimator_name(self) -> str:
        """The estimator's registry name, or the repr of an estimator object (for the table's meta)."""
        return self.estimator if isinstance(self.estimator, str) else repr(self.estimator)

    def frame_meta(self, shape) -> dict:
        """The settings part of a star table's ``meta`` for a frame of `shape` (H, W)."""
        return {
            "estimator": self.estimator_name,
            "roi": self.roi,
            "mode": self.mode,
            "background": self.background,
            "threshold": self.threshold,
            "shape": tuple(shape),
            "gain_e_per_adu": self.gain_e_per_adu,
        }
