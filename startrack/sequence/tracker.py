"""The star-tracker loop: lost in space, then tracking on predicted positions, attitude with covariance and rate.

State machine of :class:`Tracker` (one :meth:`Tracker.step` per frame)::

    lost_in_space --(solved, rate known)--> tracking --(solved)--> tracking
         ^  |                                   |
         |  +--(solved, no rate yet: the next   +--(too few confirmed stars, or a residual jump:
         |      frame is solved lost in space)       lock lost, the same frame searched lost in space)
         +--(not solved: the next frame is searched again)

- ``lost_in_space``: the whole frame is searched for maxima, the stars are
  centroided and identified (:func:`startrack.attitude.identify` through
  the tracker's fixed camera), then the attitude is refitted with the
  per-star weights below. With `exposure_s` and streaks of 2 px or more
  (measured by the brightest detections' second moments), the frame is
  searched instead with the matched filter of its streak
  (:func:`startrack.acquire.streaks.find_streaks`) and the streaks are
  fitted with the smeared model before identification.
- ``tracking``: the attitude is propagated from the last solution to the
  frame's time at the estimated (or hinted) rate; every catalogue star
  predicted on the frame gets an ROI at its predicted pixel (within a small
  search window when the prediction is uncertain; with `exposure_s`, an ROI
  that holds its predicted streak and the smeared fit), no maximum search;
  each star keeps its catalogue identity, stars entering the field are
  picked up by the prediction, stars that are not measured (faint, flagged,
  outside the gate) are dropped for that frame.
- Lock is lost when fewer than `min_stars` stars are confirmed (measured,
  inside the gate, kept by the fit) or when the fit's chi-square per degree of
  freedom jumps above `max_chi2_dof` times its running level; the same frame
  is then solved lost in space at once, so a slew or a blinded sensor costs
  only the frames that really cannot be solved.

Each solution is a weighted Wahba fit (:func:`startrack.attitude.estimation.weighted_attitude`,
weights 1 / sigma_i^2) with the covariance of the same weights; sigma_i is
each star's centroid uncertainty from the paper's error model
(:func:`startrack.theory.centroid_error`, Eqs. 38-44, for the CoG family;
the Cramer-Rao bound for the fitting estimators, which reach it), scaled by
the running chi-square per degree of freedom of the recent fits (a measured
correction, 1 when the model is right). The rate is the weighted
constant-rate fit over the last `rate_window` solutions
(:func:`startrack.sequence.rate.fit_rate`).
"""

from __future__ import annotations

__all__ = ["Tracker", "TrackResult", "MODES"]

import collections
import dataclasses
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from startrack.acquire import extract_rois, global_background
from startrack.acquire.streaks import find_streaks
from startrack.attitude import identify, reference_stars
from startrack.attitude.estimation import weighted_attitude
from startrack.attitude.matching import predict_stars
from startrack.camera import Camera
from startrack.centroid.streak import streak_moments
from startrack.errors import ParameterError, SolveError, StartrackError
from startrack.flags import EXCLUDE_ATTITUDE, Flag
from startrack.io import read_frame
from startrack.pipeline import PipelineSettings
from startrack.pipeline.process import run_pipeline
from startrack.sequence.measure import isolated, measure_streaks, rows_of, window_peaks
from startrack.sequence.rate import fit_rate, propagate
from startrack.sky.rotations import radecroll_from_matrix
from startrack.theory import centroid_error, crlb
from startrack.units import RAD_PER_ARCSEC

#: the tracker's modes
MODES = ("lost_in_space", "tracking")
#: star-table flags that keep a star out of the attitude (EXCLUDE_ATTITUDE and LOW_SNR)
EXCLUDE = int(EXCLUDE_ATTITUDE | Flag.LOW_SNR)
#: CoG-family estimators and the paper's correction model of their noise (theory.centroid_error)
COG_MODELS = {"cog": "none", "cog_lut": "full", "cog_linear": "linear"}
DEG = np.pi / 180.0
#: fluxes, e-, at which the centroid noise model is tabulated (log-log interpolation in between: < 0.1 %)
SIGMA_GRID_E = np.geomspace(10.0, 1e8, 241)
#: ROI side, px, on which a lost-in-space frame's streaks are measured by their second moments
MOMENT_ROI = 41
#: detections whose second moments give a lost-in-space frame's streak
STREAK_PROBES = 10
#: a lost-in-space frame whose typical streak is at least this long, px, is searched with the matched filter
MIN_LIS_STREAK_PX = 2.0
#: brightest detections offered to the lost-in-space identification
LIS_MAX_STARS = 200


@dataclasses.dataclass
class TrackResult:
    """One frame of :meth:`Tracker.step`. Failure is data: check `solved` and `reason`.

    Attributes
    ----------
    t_s : float
        Frame time (mid-exposure), s.
    mode : str
        ``"tracking"`` or ``"lost_in_space"``: how this frame was solved (or
        last tried).
    solved : bool
    reason : str
        ``"solved"``, or why not.
    q : ndarray (4,)
        Attitude quaternion [w, x, y, z] (scalar first) of the matrix R with
        ``v_cam = R @ v_icrs``; NaN when not solved.
    ra_deg, dec_deg, roll_deg : float
        Boresight and roll (tetra3 convention), degrees; NaN when not solved.
    rate_deg_s, rate_sigma_deg_s : ndarray (3,)
        Body-frame angular rate and its 1-sigma uncertainty per axis, deg/s;
        NaN until two solutions of one lock exist (a hinted rate is reported
        with sigma 0 when no fit exists).
    rate_source : str
        ``"fit"``, ``"hint"`` or ``"none"``.
    covariance : ndarray (3, 3)
        Attitude error covariance in the body frame (x, y across the
        boresight, z about it), rad^2.
    sigma_cross_arcsec : float
        Expected RMS of the boresight pointing error, sqrt(P_xx + P_yy), arcsec.
    sigma_roll_arcsec : float
        Roll uncertainty, sqrt(P_zz), arcsec.
    n_stars : int
        Stars in the attitude fit.
    n_new, n_dropped : int
        Tracking: stars fitted now that were not in the previous frame's fit;
        stars of the previous fit not fitted now.
    chi2_dof : float
        Chi-square per degree of freedom of the fit with the unscaled sigmas.
    sigma_scale : float
        The factor applied to the model sigmas (sqrt of the running chi2/dof).
    time_ms : float
        Wall time of the step, ms.
    notes : list of str
        Things worth knowing that did not stop the frame (a rate hint ignored, a fallback).
    star_ids : ndarray of int64
        Catalogue ids of the fitted stars.
    """

    t_s: float
    mode: str
    solved: bool = False
    reason: str = ""
    q: np.ndarray = dataclasses.field(default_factory=lambda: np.full(4, np.nan))
    ra_deg: float = float("nan")
    dec_deg: float = float("nan")
    roll_deg: float = float("nan")
    rate_deg_s: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    rate_sigma_deg_s: np.ndarray = dataclasses.field(default_factory=lambda: np.full(3, np.nan))
    rate_source: str = "none"
    covariance: np.ndarray = dataclasses.field(default_factory=lambda: np.full((3, 3), np.nan))
    sigma_cross_arcsec: float = float("nan")
    sigma_roll_arcsec: float = float("nan")
    n_stars: int = 0
    n_new: int = 0
    n_dropped: int = 0
    chi2_dof: float = float("nan")
    sigma_scale: float = float("nan")
    time_ms: float = 0.0
    notes: list = dataclasses.field(default_factory=list)
    star_ids: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    matrix: np.ndarray | None = dataclasses.field(default=None, repr=False)

    @property
    def rotation(self) -> np.ndarray | None:
        """The attitude matrix R, ``v_cam = R @ v_icrs`` (None when not solved)."""
        if not self.solved:
            return None
        if self.matrix is None:
            self.matrix = Rotation.from_quat(np.roll(self.q, -1)).as_matrix()
        return self.matrix

    def to_dict(self) -> dict:
        """Plain Python types (NaN stays NaN; see :func:`startrack.table.to_jsonable`)."""
        return {
            "t_s": float(self.t_s), "mode": self.mode, "solved": bool(self.solved), "reason": self.reason,
            "q": [float(v) for v in self.q], "ra_deg": float(self.ra_deg), "dec_deg": float(self.dec_deg),
            "roll_deg": float(self.roll_deg), "rate_deg_s": [float(v) for v in self.rate_deg_s],
            "rate_sigma_deg_s": [float(v) for v in self.rate_sigma_deg_s], "rate_source": self.rate_source,
            "sigma_cross_arcsec": float(self.sigma_cross_arcsec), "sigma_roll_arcsec": float(self.sigma_roll_arcsec),
            "covariance_rad2": [[float(v) for v in row] for row in self.covariance],
            "n_stars": int(self.n_stars), "n_new": int(self.n_new), "n_dropped": int(self.n_dropped),
            "chi2_dof": float(self.chi2_dof), "sigma_scale": float(self.sigma_scale),
            "time_ms": float(self.time_ms), "notes": list(self.notes),
        }


class Tracker:
    """A gyro-free star tracker over a sequence of frames (see the module docstring for the state machine).

    Parameters
    ----------
    fov_deg : float, optional
        Horizontal field of view, degrees (a pinhole camera with the
        principal point at the frame centre, :meth:`Camera.from_fov`, made
        for the first frame's shape). Give this or `lens`.
    lens : Camera, optional
        A calibrated camera, used as is (attitude only is fitted).
    estimator : str, optional
        Centroid estimator (default ``"cog_lut"``).
    roi : int, optional
        ROI side, odd >= 3 (default 3).
    sigma_psf : float, optional
        PSF radius, px (default 0.7); the LUT and the noise model use it.
    threshold : float, optional
        Lost-in-space detection threshold, background-noise units (default 5).
    mag_limit : float, optional
        Faintest catalogue magnitude identified and predicted (default 6.5).
    epoch : float, optional
        Epoch of the frames for proper motion, years.
    min_stars : int, optional
        Fewest stars in a fit to keep (or accept) a solution (default 5).
    max_chi2_dof : float, optional
        Lock is lost when a tracking fit's chi2/dof exceeds this many times
        its running level (default 25: a residual jump).
    rate_window : int, optional
        Solutions in the constant-rate fit (default 10: 1 s at 10 Hz; long
        enough for 0.01 deg/s at 1 arcsec attitude noise, short enough that
        an accelerating body is followed within a second).
    gate_px : float, optional
        Largest distance of a measured star from its prediction, px, on top
        of 4 x the prediction's uncertainty (default 2).
    max_search_px : int, optional
        Largest half-width of the window searched around an uncertain
        prediction, px (default 6).
    sigma_floor_px : float, optional
        Added in quadrature to every star's model sigma, px (default 0.005:
        what the LUT and flux estimate leave).
    sigma_window : int, optional
        Fits in the running chi2/dof that scales the sigmas (default 50; 0
        turns the scaling off).
    saturation : float, optional
        Saturation level of the frames, ADU (default the dtype's maximum; give
        the ADC's, e.g. 4095 for 12-bit data in 16-bit frames, so that
        saturated stars are flagged and left out of the fits).
    exposure_s : float, optional
        Exposure length, s. With it (and `smear_aware`), tracking predicts
        each star's streak (the image motion during the exposure at the
        estimated rate) and, where a streak is at least `smear_min_px` long,
        fits the smeared spot model (``mle`` with ``smear_px``, an ROI that
        holds the streak, :func:`startrack.centroid.streak_roi_size`) and
        weights each star by its bound along and across the streak.
    smear_aware : bool, optional
        Default True; False measures every star as a static spot with `estimator`.
    smear_min_px : float, optional
        Shortest predicted streak, px, measured with the smeared model (default 1).
    timeout_ms : float, optional
        Time limit of each lost-in-space identification.

    Notes
    -----
    Frames are taken in electrons = ADU (gain 1) for the smeared fit's noise model.

    Examples
    --------
    >>> tr = Tracker(fov_deg=11.4)   # doctest: +SKIP
    >>> res = [tr.step(f, t) for f, t in zip(frames, times)]   # doctest: +SKIP
    """

    def __init__(self, fov_deg=None, *, lens=None, estimator="cog_lut", roi: int = 3, sigma_psf: float = 0.7,
                 threshold: float = 5.0, mag_limit: float = 6.5, epoch=None, min_stars: int = 5,
                 max_chi2_dof: float = 25.0, rate_window: int = 10, gate_px: float = 2.0, max_search_px: int = 6,
                 sigma_floor_px: float = 0.005, sigma_window: int = 50, saturation=None, exposure_s=None,
                 smear_aware: bool = True, smear_min_px: float = 1.0, timeout_ms=None):
        if (fov_deg is None) == (lens is None):
            raise ParameterError("give exactly one of `fov_deg` or `lens`, got "
                                 f"fov_deg={fov_deg!r}, lens={lens!r}")
        if fov_deg is not None and not (np.isfinite(fov_deg) and 0 < fov_deg < 180):
            raise ParameterError(f"`fov_deg` must be in (0, 180) degrees, got {fov_deg!r}")
        if lens is not None and not isinstance(lens, Camera):
            raise ParameterError(f"`lens` must be a startrack.camera.Camera, got {type(lens).__name__}")
        for name, v, lo in (("min_stars", min_stars, 3), ("rate_window", rate_window, 2)):
            if int(v) != v or v < lo:
                raise ParameterError(f"`{name}` must be an integer >= {lo}, got {v!r}")
        for name, v in (("max_chi2_dof", max_chi2_dof), ("gate_px", gate_px), ("sigma_psf", sigma_psf)):
            if not (np.isfinite(v) and v > 0):
                raise ParameterError(f"`{name}` must be a finite number > 0, got {v!r}")
        self.fov_deg = fov_deg
        self.lens = lens
        self.estimator = estimator
        self.roi = int(roi)
        self.sigma_psf = float(sigma_psf)
        self.threshold = float(threshold)
        self.min_stars = int(min_stars)
        self.max_chi2_dof = float(max_chi2_dof)
        self.rate_window = int(rate_window)
        self.gate_px = float(gate_px)
        self.max_search_px = int(max_search_px)
        self.sigma_floor_px = float(sigma_floor_px)
        self.sigma_window = int(sigma_window)
        self.timeout_ms = timeout_ms
        if exposure_s is not None and not (np.isfinite(exposure_s) and exposure_s > 0):
            raise ParameterError(f"`exposure_s` must be a finite number > 0 s, got {exposure_s!r}")
        self.exposure_s = None if exposure_s is None else float(exposure_s)
        self.smear_aware = bool(smear_aware)
        self.smear_min_px = float(smear_min_px)
        self.saturation = saturation
        self._streak_kw = {"saturation": saturation, "sigma_floor_px": self.sigma_floor_px}
        self.stars = reference_stars(mag_limit=mag_limit, epoch=epoch)
        common = dict(estimator=estimator, roi=self.roi, sigma_psf=self.sigma_psf, threshold=self.threshold,
                      saturation=saturation)
        self._acq = PipelineSettings(mode="acquisition", **common)
        # a sparser background sample in tracking (12k pixels of a 1024 x 768 frame: noise known to 1 %)
        self._trk = PipelineSettings(mode="tracking", psf_check=False, background_options={"step": 8}, **common)
        self.reset()

    # -- state ----------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget everything: the next frame is solved lost in space (the camera and shape are kept)."""
        self.mode = "lost_in_space"
        self._history = collections.deque(maxlen=self.rate_window)  # (t, R, P) of the current lock
        self._last = None  # (t, R, P) of the last solution
        self._last_ids = np.zeros(0, dtype=np.int64)
        self._chi2 = collections.deque(maxlen=max(self.sigma_window, 1))  # (chi2, dof) of recent fits
        self._t_prev = None
        self._rate = None  # the fit of the current history, made on demand
        self._hint = None
        self._sigma_tables = {}
        if not hasattr(self, "shape"):
            self.shape = None
            self.camera = self.lens

    @property
    def sigma_scale(self) -> float:
        """sqrt of the running chi2 / dof of the recent fits (with one fit's worth of prior at 1)."""
        if self.sigma_window <= 0 or not self._chi2:
            return 1.0
        c = np.array(self._chi2)
        prior = 20.0
        return float(np.sqrt((prior + c[:, 0].sum()) / (prior + c[:, 1].sum())))

    def rate(self):
        """(rate rad/s (3,), covariance (3, 3), source) from the current lock's history, or NaNs and "none"."""
        if self._rate is None:
            if len(self._history) >= 2:
                t, R, P = zip(*self._history)
                w, C = fit_rate(t, R, P)
                self._rate = (w, C, "fit")
            else:
                self._rate = (np.full(3, np.nan), np.full((3, 3), np.nan), "none")
        return self._rate

    # -- one frame ------------------------------------------------------------------------------------
    def step(self, frame, t_s, rate_hint=None) -> TrackResult:
        """Solve one frame at time `t_s` (s); `rate_hint` is a body rate from a gyro, deg/s (3,), optional.

        `frame` is a 2-D array or a file path (read with :func:`startrack.io.read_frame`).
        A frame that cannot be used (unreadable, another shape, time not
        after the previous frame's, too few stars) gives a result with
        ``solved=False`` and the reason; the tracker's state is kept for the
        next frame unless the frame was searched lost in space and failed.
        """
        t0 = time.perf_counter()
        res = self._step(frame, t_s, rate_hint)
        res.time_ms = (time.perf_counter() - t0) * 1e3
        return res

    def _step(self, frame, t_s, rate_hint) -> TrackResult:
        try:
            t_s = float(t_s)
        except (TypeError, ValueError):
            return TrackResult(float("nan"), self.mode, reason=f"time {t_s!r} is not a number")
        res = TrackResult(t_s, self.mode)
        if not np.isfinite(t_s):
            res.reason = f"time {t_s!r} is not finite"
            return res
        if self._t_prev is not None and not t_s > self._t_prev:
            res.reason = f"time {t_s:g} s is not after the previous frame's {self._t_prev:g} s"
            return res
        hint = None
        if rate_hint is not None:
            h = np.asarray(rate_hint, dtype=float).ravel() if _numeric(rate_hint) else None
            if h is None or h.shape != (3,) or not np.all(np.isfinite(h)):
                res.notes.append(f"rate_hint ignored: not 3 finite numbers (got {rate_hint!r})")
            else:
                hint = h * DEG
        self._hint = hint
        if isinstance(frame, (str, Path)):
            try:
                frame = read_frame(frame)
            except (StartrackError, OSError, ValueError) as exc:
                res.reason = f"frame not read: {exc}"
                return res
        if frame is None:
            res.reason = "no frame (missing file)"
            return res
        frame = np.asarray(frame)
        if frame.ndim != 2 or frame.size == 0:
            res.reason = f"frame must be a non-empty 2-D array, got shape {frame.shape}"
            return res
        if self.shape is None:
            self.shape = tuple(frame.shape)
            if self.camera is None:
                self.camera = Camera.from_fov(self.fov_deg, self.shape)
            elif tuple(self.camera.shape) != self.shape:
                self.shape = None
                res.reason = f"frame shape {frame.shape} differs from the lens's {tuple(self.camera.shape)}"
                return res
        if tuple(frame.shape) != self.shape:
            res.reason = f"frame shape {tuple(frame.shape)} differs from the sequence's {self.shape}"
            return res
        self._t_prev = t_s
        try:
            if self.mode == "tracking":
                ok = self._track(frame, t_s, hint, res)
                if ok:
                    return self._finish(res, t_s, hint)
                res.notes.append(f"lock lost ({res.reason}); searched lost in space")
                self._lose_lock()
            res.mode = "lost_in_space"
            if self._lost_in_space(frame, res):
                return self._finish(res, t_s, hint)
        except (StartrackError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            # a frame the measurements cannot handle is that frame's failure, not the sequence's
            res = TrackResult(t_s, res.mode, notes=res.notes)
            res.reason = f"frame not solved: {type(exc).__name__}: {exc}"
        self._lose_lock()
        self._last = None
        return res

    def _lose_lock(self):
        self.mode = "lost_in_space"
        self._history.clear()
        self._rate = None
        self._last_ids = np.zeros(0, dtype=np.int64)

    # -- the two modes ------------------------------------------------------------------------------
    def _lost_in_space(self, frame, res) -> bool:
        try:
            stars = run_pipeline(frame, self._acq)
        except StartrackError as exc:
            res.reason = f"frame not processed: {exc}"
            return False
        streak = None
        if self.exposure_s is not None and self.smear_aware and len(stars):
            streak = self._frame_streak(frame, stars)
        if streak is not None:
            return self._lost_in_space_streaks(frame, res, streak)
        flux = np.asarray(stars["flux_e"], dtype=float)
        order = np.argsort(-np.where(np.isfinite(flux), flux, -np.inf), kind="stable")[:LIS_MAX_STARS]
        xy_all = np.column_stack([stars["x"], stars["y"]]).astype(float)
        mask = (np.asarray(stars["flags"]).astype(np.int64)[order] & int(EXCLUDE_ATTITUDE)) == 0
        sol = self._identify(xy_all[order], mask, res)
        if sol is None:
            return False
        m = sol.matches
        det = order[np.asarray(m["det_index"], dtype=np.int64)]
        keep = np.asarray(m["inlier"], dtype=bool) & ((np.asarray(stars["flags"])[det] & EXCLUDE) == 0)
        rows = rows_of(self.stars.ids, np.asarray(m["cat_id"], dtype=np.int64))
        if not self._fit(res, xy_all[det[keep]], rows[keep], stars[det[keep]], stars.meta):
            return False
        if self.exposure_s is not None and self.smear_aware:
            self._refine_streaked(frame, res, rows[keep])
        return True

    def _identify(self, xy, mask, res):
        """:func:`identify` through the tracker's camera; the SolveResult, or None with `res.reason` set."""
        kw = {} if self.timeout_ms is None else {"timeout_ms": self.timeout_ms}
        sol = identify(xy, self.shape, None, lens=self.camera, stars=self.stars, fit_mask=mask,
                       min_matches=max(self.min_stars, 6), **kw)
        if not sol.solved:
            res.reason = f"lost in space: {sol.reason}"
            return None
        return sol

    def _frame_streak(self, frame, stars):
        """The frame's typical streak (dx, dy), px, from its brightest detections' second moments; None if short."""
        flux = np.asarray(stars["flux_e"], dtype=float)
        ok = np.isfinite(flux) & ((np.asarray(stars["flags"]) & int(Flag.SATURATED)) == 0)
        idx = np.flatnonzero(ok)[np.argsort(-flux[ok])][:STREAK_PROBES]
        if len(idx) < 3:
            return None
        cx = np.asarray(stars["roi_x"], dtype=np.int64)[idx]
        cy = np.asarray(stars["roi_y"], dtype=np.int64)[idx]
        rois, outside, _, flags = extract_rois(frame, cx, cy, MOMENT_ROI)
        level = float(stars.meta.get("background_adu", np.nan))
        if not np.isfinite(level):
            return None
        data = np.where(outside, 0.0, rois.astype(np.float64) - level)
        _, streaks, _ = streak_moments(data, flags.copy(), sigma=self.sigma_psf)
        streaks = streaks[np.all(np.isfinite(streaks), axis=1)]
        if len(streaks) < 3:
            return None
        d = np.median(streaks, axis=0)
        return d if np.hypot(*d) >= MIN_LIS_STREAK_PX else None

    def _lost_in_space_streaks(self, frame, res, streak) -> bool:
        """Lost in space on a smeared frame: matched-filter search along the frame's streak, smeared fits, identify."""
        bg = global_background(frame)
        try:
            found = find_streaks(frame, bg.level, self.threshold, smear_px=(float(streak[0]), float(streak[1])),
                                 sigma_psf=self.sigma_psf)
        except StartrackError as exc:
            res.reason = f"frame not processed: {exc}"
            return False
        order = np.argsort(-found.snr, kind="stable")[:LIS_MAX_STARS]
        centres = np.column_stack([found.x, found.y])[order].astype(float)
        if len(centres) < self.min_stars:
            res.reason = f"lost in space: only {len(centres)} streaks detected (need {self.min_stars})"
            return False
        xy, cov, usable = measure_streaks(frame, centres, np.tile(streak, (len(centres), 1)), self.sigma_psf,
                                          **self._streak_kw)
        sol = self._identify(np.where(np.all(np.isfinite(xy), axis=1)[:, None], xy, np.nan), usable, res)
        if sol is None:
            return False
        m = sol.matches
        det = np.asarray(m["det_index"], dtype=np.int64)
        keep = np.asarray(m["inlier"], dtype=bool) & usable[det]
        rows = rows_of(self.stars.ids, np.asarray(m["cat_id"], dtype=np.int64))
        ok = self._fit(res, xy[det[keep]], rows[keep], None, None, cov_px=cov[det[keep]])
        if ok:
            res.notes.append(f"streaks of ({streak[0]:.1f}, {streak[1]:.1f}) px: matched-filter search")
        return ok

    def _refine_streaked(self, frame, res, rows):
        """Lost in space on a smeared frame: refit its identified stars with the smeared model, when it is smeared.

        The streaks come from the rate when one is known (a hint, or the
        previous solution of this acquisition), else from each star's
        adaptive second moments (:func:`startrack.centroid.streak.streak_moments`).
        The refit replaces the solution only when it succeeds.
        """
        R = res.matrix
        pred = self.camera.vectors_to_pixels(self.stars.vectors[rows] @ R.T)
        w = None
        if self._hint is not None:
            w = self._hint
        elif self._last is not None and res.t_s > self._last[0]:
            t0, R0, P0 = self._last
            w = fit_rate([t0, res.t_s], [R0, R], [P0, res.covariance])[0]
        if w is not None:
            half_t = 0.5 * self.exposure_s
            streaks = (self.camera.vectors_to_pixels(self.stars.vectors[rows] @ propagate(R, w, half_t).T)
                       - self.camera.vectors_to_pixels(self.stars.vectors[rows] @ propagate(R, w, -half_t).T))
        else:
            cx = np.floor(pred[:, 0] + 0.5).astype(np.int64)
            cy = np.floor(pred[:, 1] + 0.5).astype(np.int64)
            rois, outside, _, flags = extract_rois(frame, cx, cy, MOMENT_ROI)
            bg = global_background(frame, step=8)
            data = np.where(outside, 0.0, rois.astype(np.float64) - float(bg.level))
            _, streaks, _ = streak_moments(data, flags.copy(), sigma=self.sigma_psf)
            streaks = np.where(np.isfinite(streaks), streaks, 0.0)
            # faint stars' moments are noisy: no streak longer than twice the median
            ln = np.hypot(*streaks.T)
            cap = 2.0 * np.median(ln)
            streaks = streaks * np.minimum(1.0, cap / np.maximum(ln, 1e-12))[:, None]
        length = np.hypot(*streaks.T)
        if not np.median(length) >= self.smear_min_px:
            return
        xy, cov, usable = measure_streaks(frame, pred, streaks, self.sigma_psf, **self._streak_kw)
        good = usable & (np.hypot(*(xy - pred).T) <= self.gate_px + 0.5 * length)
        trial = TrackResult(res.t_s, res.mode)
        if np.count_nonzero(good) >= self.min_stars and self._fit(trial, xy[good], rows[good], None, None,
                                                                 cov_px=cov[good], lis_scale=False):
            trial.notes = res.notes + ["stars refitted with the smeared model"]
            res.__dict__.update(trial.__dict__)

    def _track(self, frame, t_s, hint, res) -> bool:
        t_last, R_last, P_last = self._last
        dt = t_s - t_last
        w, C, src = self.rate()
        if hint is not None:
            w, C, src = hint, np.zeros((3, 3)), "hint"
        if src == "none":
            res.reason = "no rate yet"
            return False
        R_pred = propagate(R_last, w, dt)
        f = self.camera.focal_length_px
        var = P_last[0, 0] + P_last[1, 1] + (np.trace(C[:2, :2]) + C[2, 2] * 0.01) * dt ** 2
        sig_px = float(np.sqrt(max(var, 0.0)) * f)
        rows, pred = predict_stars(self.stars, R_pred, self.camera, margin=self.roi // 2)
        rows, pred = isolated(rows, pred, 2.0 * self.roi)
        if len(rows) < self.min_stars:
            res.reason = f"only {len(rows)} catalogue stars predicted on the frame (need {self.min_stars})"
            return False
        streaks = None
        if self.exposure_s is not None and self.smear_aware:
            half_t = 0.5 * self.exposure_s
            xy_a = self.camera.vectors_to_pixels(self.stars.vectors[rows] @ propagate(R_pred, w, -half_t).T)
            xy_b = self.camera.vectors_to_pixels(self.stars.vectors[rows] @ propagate(R_pred, w, half_t).T)
            streaks = xy_b - xy_a
            if not np.nanmax(np.hypot(*streaks.T)) >= self.smear_min_px:
                streaks = None
        if streaks is not None:
            try:
                xy, cov_px, usable = measure_streaks(frame, pred, streaks, self.sigma_psf, **self._streak_kw)
            except StartrackError as exc:
                res.reason = f"frame not processed: {exc}"
                return False
            pi = np.arange(len(rows))
            table, meta = None, None
        else:
            centres = pred
            # the pixel holding the prediction while it is sure (3 sigma inside half a pixel), else a window search
            half = int(min(self.max_search_px, np.ceil(3.0 * sig_px - 0.5)))
            if half >= 1:
                centres = window_peaks(frame, pred, half)
            try:
                stars = run_pipeline(frame, self._trk, predicted=centres)
            except StartrackError as exc:
                res.reason = f"frame not processed: {exc}"
                return False
            if len(stars) == 0:
                res.reason = "no star measured at the predicted positions"
                return False
            pi = np.asarray(stars["pred_index"], dtype=np.int64)
            xy = np.column_stack([stars["x"], stars["y"]])
            usable = (np.asarray(stars["flags"]) & EXCLUDE) == 0
            table, meta, cov_px = stars, stars.meta, None
        gate = self.gate_px + 4.0 * sig_px
        d = np.hypot(*(xy - pred[pi]).T)
        good = usable & np.isfinite(d) & (d <= gate)
        if np.count_nonzero(good) < self.min_stars:
            res.reason = (f"only {np.count_nonzero(good)} stars confirmed within {gate:.3g} px of their predictions "
                          f"(need {self.min_stars})")
            return False
        sel = np.flatnonzero(good)
        if cov_px is None:
            ok = self._fit(res, xy[sel], rows[pi[sel]], table[sel], meta, check_jump=True)
        else:
            ok = self._fit(res, xy[sel], rows[pi[sel]], None, None, check_jump=True, cov_px=cov_px[sel])
        if ok:
            ids = res.star_ids
            res.n_new = int(np.count_nonzero(~np.isin(ids, self._last_ids)))
            res.n_dropped = int(np.count_nonzero(~np.isin(self._last_ids, ids)))
        return ok

    # -- the weighted fit -----------------------------------------------------------------------------
    def star_sigma_px(self, flux_e, noise_e) -> np.ndarray:
        """Per-axis centroid uncertainty of stars of total flux `flux_e` (e-) at background noise `noise_e`, px."""
        flux = np.asarray(flux_e, dtype=float)
        pos = np.isfinite(flux) & (flux > 0)
        fl = np.where(pos, flux, 1.0)
        noise = float(noise_e)
        key = float(f"{noise:.3g}") if np.isfinite(noise) else noise
        table = self._sigma_tables.get(key)
        if table is None:  # the model on a log-flux grid, once per noise level (1 part in 1000)
            name = self.estimator if isinstance(self.estimator, str) else getattr(self.estimator, "name", "")
            if name in COG_MODELS:
                s = centroid_error(SIGMA_GRID_E, self.sigma_psf, self.roi, key, COG_MODELS[name])
            else:
                s = crlb(SIGMA_GRID_E, self.sigma_psf, key)
            table = np.log(np.sqrt(np.asarray(s, dtype=float) ** 2 + self.sigma_floor_px ** 2))
            self._sigma_tables[key] = table
        s = np.exp(np.interp(np.log(fl), np.log(SIGMA_GRID_E), table))
        return np.where(pos, s, np.nan)

    def _fit(self, res, xy, rows, table, meta, check_jump=False, cov_px=None, lis_scale=True) -> bool:
        body = self.camera.pixels_to_vectors(xy)
        scale = self.sigma_scale
        f = self.camera.focal_length_px
        if cov_px is None:
            sig = self.star_sigma_px(table["flux_e"], meta.get("noise_e", np.nan)) * scale / f
        else:
            sig = cov_px * (scale / f) ** 2
        try:
            fit = weighted_attitude(body, self.stars.vectors[rows], sig)
        except SolveError as exc:
            res.reason = f"attitude not fitted: {exc}"
            return False
        n = int(np.count_nonzero(fit.inliers))
        if n < self.min_stars:
            res.reason = f"only {n} stars kept by the attitude fit (need {self.min_stars})"
            return False
        chi2_dof = fit.chi2 * scale ** 2 / max(fit.dof, 1)  # with the unscaled sigmas
        if check_jump and chi2_dof > self.max_chi2_dof * scale ** 2:
            res.reason = (f"residual jump: chi2/dof {chi2_dof:.3g} > {self.max_chi2_dof:g} x the running "
                          f"{scale ** 2:.3g}")
            return False
        P = fit.covariance
        if check_jump:
            if self.sigma_window > 0 and fit.dof > 0:
                self._chi2.append((fit.chi2 * scale ** 2, fit.dof))
        elif lis_scale and fit.dof > 0 and fit.chi2 > fit.dof:
            # lost in space: no rate, so no model of a streak; the fit's own scatter widens the covariance
            P = P * (fit.chi2 / fit.dof)
        R = fit.rotation
        res.matrix = R
        res.solved, res.reason = True, "solved"
        res.q = np.roll(Rotation.from_matrix(R).as_quat(), 1)
        if res.q[0] < 0:
            res.q = -res.q
        res.ra_deg, res.dec_deg, res.roll_deg = radecroll_from_matrix(R)
        res.covariance = P
        res.sigma_cross_arcsec = float(np.sqrt(P[0, 0] + P[1, 1]) / RAD_PER_ARCSEC)
        res.sigma_roll_arcsec = float(np.sqrt(P[2, 2]) / RAD_PER_ARCSEC)
        res.n_stars = n
        res.chi2_dof = float(chi2_dof)
        res.sigma_scale = scale
        res.star_ids = self.stars.ids[rows[fit.inliers]]
        return True

    def _finish(self, res, t_s, hint) -> TrackResult:
        R = res.matrix
        self._last = (t_s, R, res.covariance)
        self._history.append(self._last)
        self._rate = None
        self._last_ids = res.star_ids
        w, C, src = self.rate()
        if src == "none" and hint is not None:
            w, C, src = hint, np.zeros((3, 3)), "hint"
        res.rate_deg_s = w / DEG
        res.rate_sigma_deg_s = np.sqrt(np.diag(C)) / DEG
        res.rate_source = src
        self.mode = "tracking" if src != "none" else "lost_in_space"
        if src == "none":
            res.notes.append("no rate yet: the next frame is solved lost in space too")
        return res


def _numeric(v) -> bool:
    try:
        np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return False
    return True
