"""What is done to one frame of a batch: process it (stars) or solve it (attitude).

A job is a small picklable object: ``job(path) -> dict`` reads one frame file
and returns its result as plain JSON types (the object the single-frame
command writes with ``--json``), ``job.config()`` the settings that decide the
result (kept in the output folder, so that a folder of other settings is
refused), ``job.summary(record)`` the few values of a result that the batch's
summary table shows, and ``job.prepare()`` the one-time work done in the
calling process before the frames are dispatched (e.g. building the pattern
database once, instead of once per worker).
"""

from __future__ import annotations

__all__ = ["ProcessJob", "SolveJob", "JOB_KINDS", "camera_for_shape", "process_summary"]

import inspect
import math
from dataclasses import dataclass, field
from pathlib import Path

from startrack.acquire.master_files import load_master, master_paths
from startrack.attitude import identify, reference_stars
from startrack.attitude.patterns import DEFAULT_FOV_RANGE, pattern_database
from startrack.camera import Camera
from startrack.errors import ParameterError
from startrack.io import read_frame, read_real_frame
from startrack.pipeline import process_frame, solve_frame, table_records
from startrack.table import to_jsonable

#: the kinds of job, as they name the result files (``<frame stem>.<kind>.json``)
JOB_KINDS = ("process", "solve")

#: the settings of a result that ``process --json`` reports (from the star table's metadata)
_PROCESS_SETTINGS = ("estimator", "roi", "mode", "background", "threshold", "sigma_psf", "read_noise_e",
                     "gain_e_per_adu", "saturation_adu")

#: keywords a process job sets itself (per frame), not through `settings`
_PROCESS_OWN = ("frame", "camera", "truth", "predicted", "mode", "dark", "flat")
#: keywords a solve job sets itself (per frame), not through `settings`
_SOLVE_OWN = ("frame", "fov_deg", "epoch", "saturation")
#: the solver's tolerated relative error of a nominal field of view when `fov_tolerance` is not set
_FOV_TOLERANCE = inspect.signature(identify).parameters["fov_tolerance"].default


def camera_for_shape(camera, shape):
    """The :class:`~startrack.camera.Camera` of a camera description for a frame of `shape` (H, W), or None.

    Parameters
    ----------
    camera : dict or None
        ``{"fov_deg": D}`` (horizontal field of view, degrees, optionally with
        ``"pixel_pitch_um"``) or ``{"focal_length_mm": F, "pixel_pitch_um":
        P}``; None for no camera (no angles).
    shape : (int, int)
        Frame (H, W), px: frames of a batch may differ in shape, and each gets
        its own camera.

    Raises
    ------
    ParameterError
        Both or neither of a field of view and a focal length, unknown keys.
    """
    if camera is None:
        return None
    if not isinstance(camera, dict):
        raise ParameterError(f"`camera` must be None or a dict with `fov_deg` or `focal_length_mm` and "
                             f"`pixel_pitch_um`, got {camera!r}")
    unknown = sorted(set(camera) - {"fov_deg", "focal_length_mm", "pixel_pitch_um"})
    if unknown:
        raise ParameterError(f"`camera` takes `fov_deg`, `focal_length_mm`, `pixel_pitch_um`, got {unknown}")
    fov, focal, pitch = camera.get("fov_deg"), camera.get("focal_length_mm"), camera.get("pixel_pitch_um")
    if fov is not None and focal is None:
        return Camera.from_fov(fov, shape, pixel_pitch_um=pitch)
    if fov is None and focal is not None and pitch is not None:
        return Camera(focal_length_mm=focal, pixel_pitch_um=pitch, shape=shape)
    raise ParameterError(f"`camera` must give `fov_deg`, or `focal_length_mm` with `pixel_pitch_um`, got {camera!r}")


def _check_settings(settings, own, what: str) -> dict:
    if settings is None:
        return {}
    if not isinstance(settings, dict):
        raise ParameterError(f"`settings` must be a dict of {what} keywords, got {type(settings).__name__}")
    taken = sorted(set(settings) & set(own))
    if taken:
        raise ParameterError(f"`settings` of a batch may not hold {taken}: the batch sets them per frame")
    return dict(settings)


#: master darks and flats loaded in this process, by (kind, name, file stamp): each worker reads a master once
_MASTERS: dict = {}


def _master_stamp(name) -> list:
    """Size and modification time of a master's files (a changed master is a changed setting)."""
    frame_path, json_path = master_paths(name)
    files = [p for p in (frame_path, json_path) if p.is_file()] or [p for p in [Path(name)] if p.is_file()]
    out = []
    for p in files:
        st = p.stat()
        out.append([str(p), st.st_size, st.st_mtime_ns])
    return out  # empty for a missing master: load_master names it


def _master(kind: str, name):
    """The master `kind` ("dark" or "flat") called `name`, loaded once per process; None for no name."""
    if name is None:
        return None
    key = (kind, str(name), repr(_master_stamp(name)))
    if key not in _MASTERS:
        _MASTERS[key] = load_master(name, kind)
    return _MASTERS[key]


def process_summary(path, frame, stars, camera=None) -> dict:
    """The summary of one processed frame (the ``--json`` object of ``startrack process`` without its stars).

    Parameters
    ----------
    path : str or Path
        The frame file.
    frame : ndarray
        The frame read from it.
    stars : Table
        :func:`startrack.pipeline.process_frame`'s result (its ``meta`` gives
        the settings, background, noise, threshold and timings).
    camera : Camera, optional
        Described in the summary when given.
    """
    meta = stars.meta
    out = {
        "frame": str(path),
        "shape": list(frame.shape),
        "n_stars": len(stars),
        "settings": {k: meta.get(k) for k in _PROCESS_SETTINGS},
        "background_adu": meta.get("background_adu"),
        "noise_adu": meta.get("noise_adu"),
        "noise_e": meta.get("noise_e"),
        "threshold_adu": meta.get("threshold_adu"),
        "timings_ms": meta.get("timings_ms", {}),
    }
    if camera is not None:
        out["camera"] = camera.describe()
    return out


@dataclass(frozen=True)
class ProcessJob:
    """Process one frame file: :func:`startrack.pipeline.process_frame` with fixed settings.

    Parameters
    ----------
    settings : dict
        Keywords of :func:`~startrack.pipeline.process_frame` (estimator, roi,
        sigma_psf, read_noise_e, background, threshold, lut, gain_e_per_adu,
        saturation, ...), plain JSON types; not frame, camera, truth,
        predicted or mode (acquisition: every frame is searched).
    camera : dict, optional
        A camera description (:func:`camera_for_shape`), made into a camera
        for each frame's own shape; with it the stars get angles and unit
        vectors.
    dark, flat : str, optional
        Names of a master dark and flat (``startrack calibrate dark|flat``,
        :func:`startrack.acquire.master_files.load_master`), applied to every
        frame (each worker reads them once); their file sizes and times are
        part of :meth:`config`, so a changed master is not resumed over.

    Notes
    -----
    The result of a frame is the object ``startrack process FRAME --json``
    writes: frame, shape, n_stars, settings, background_adu, noise_adu,
    noise_e, threshold_adu, timings_ms, camera (with a camera) and stars (one
    dict per star, NaN as null).
    """

    settings: dict = field(default_factory=dict)
    camera: dict | None = None
    dark: str | None = None
    flat: str | None = None
    kind = "process"

    def __post_init__(self):
        object.__setattr__(self, "settings", _check_settings(self.settings, _PROCESS_OWN, "process_frame"))
        camera_for_shape(self.camera, (2, 2))  # checks the description
        for kind in ("dark", "flat"):
            name = getattr(self, kind)
            if name is not None:
                object.__setattr__(self, kind, str(name))
                _master(kind, name)  # a missing or broken master is refused before any frame

    def config(self) -> dict:
        """The settings that decide a result (plain JSON types)."""
        out = {"kind": self.kind, "settings": self.settings, "camera": self.camera}
        for kind in ("dark", "flat"):
            name = getattr(self, kind)
            if name is not None:
                out[kind] = {"name": name, "files": _master_stamp(name)}
        return to_jsonable(out)

    def prepare(self) -> None:
        """Nothing to do once before the frames."""

    def __call__(self, path) -> dict:
        """The result of the frame file `path` (see Notes)."""
        frame = read_frame(path)
        camera = camera_for_shape(self.camera, frame.shape[:2])
        stars = process_frame(frame, camera=camera, dark=_master("dark", self.dark), flat=_master("flat", self.flat),
                              **self.settings)
        out = process_summary(path, frame, stars, camera)
        out = to_jsonable(out, nonfinite="null")
        out["stars"] = table_records(stars)  # plain types already, NaN as None
        return out

    @staticmethod
    def summary(record: dict) -> dict:
        """Values of a result for the batch's summary table: the number of stars."""
        return {"n_stars": int(record.get("n_stars", 0))}


@dataclass(frozen=True)
class SolveJob:
    """Solve one frame file: :func:`startrack.io.read_real_frame` then :func:`startrack.pipeline.solve_frame`.

    Parameters
    ----------
    fov_deg : float, optional
        Nominal horizontal field of view, degrees; None: found from the star
        patterns.
    epoch : float, optional
        Observation epoch, decimal years; None: each frame's own (a date in its
        file name, else J2000, :func:`~startrack.io.read_real_frame`).
    saturation : float, optional
        Saturation level, stored units; None: from each frame's bit depth.
    settings : dict
        Other keywords of :func:`~startrack.pipeline.solve_frame` (estimator,
        roi, sigma_psf, threshold, background, process_kw, elliptical_psf,
        mag_limit, min_matches, false_alarm, fov_tolerance, timeout_ms, ...),
        plain JSON types.

    Notes
    -----
    The result of a frame is the object ``startrack solve FRAME --json``
    writes: the :meth:`~startrack.attitude.SolveResult.to_dict` of the
    solution (``solved``, ``reason``, ``ra_deg``, ``dec_deg``, ``roll_deg``,
    ``fov_deg``, ``rms_arcsec``, matches, ...), ``frame`` (what
    :meth:`RealFrame.describe` says) and ``settings``. A solve with a
    ``timeout_ms`` depends on the speed of the machine it ran on; without one
    the result is the same wherever it runs.
    """

    fov_deg: float | None = None
    epoch: float | None = None
    saturation: float | None = None
    settings: dict = field(default_factory=dict)
    kind = "solve"

    def __post_init__(self):
        object.__setattr__(self, "settings", _check_settings(self.settings, _SOLVE_OWN, "solve_frame"))

    def config(self) -> dict:
        """The settings that decide a result (plain JSON types)."""
        return to_jsonable({"kind": self.kind, "fov_deg": self.fov_deg, "epoch": self.epoch,
                            "saturation": self.saturation, "settings": self.settings})

    def _fov_range(self):
        """The range of the default pattern database the solver picks for `fov_deg` (None: left to the solver)."""
        if "database" in self.settings or "lens" in self.settings:
            return None
        if self.settings.get("fov_range") is not None:
            return tuple(self.settings["fov_range"])
        lo, hi = DEFAULT_FOV_RANGE
        f = self.fov_deg
        if f is not None and not lo <= f <= hi:
            lo, hi = max(f / 1.3, 0.5), min(f * 1.3, 60.0)
        ok = math.isfinite(lo) and math.isfinite(hi) and 0.5 <= lo < hi <= 60.0
        return (lo, hi) if ok else None

    def prepare(self) -> None:
        """Load or build (and cache on disk) the pattern database once, so that workers only read it."""
        fov_range = self._fov_range()
        if fov_range is not None:
            pattern_database(reference_stars(mag_limit=self.settings.get("mag_limit", 6.5)), fov_range=fov_range)

    def __call__(self, path) -> dict:
        """The result of the frame file `path` (see Notes)."""
        rf = read_real_frame(path, saturation=self.saturation)
        epoch = self.epoch if self.epoch is not None else rf.epoch
        res, stars = solve_frame(rf.data, self.fov_deg, epoch=epoch, saturation=rf.saturation, **self.settings)
        out = res.to_dict()
        out["frame"] = rf.describe()
        s = self.settings
        tol = s.get("fov_tolerance", _FOV_TOLERANCE) if self.fov_deg is not None else None
        out["settings"] = {"estimator": s.get("estimator", "cog"), "roi": s.get("roi", 5),
                           "sigma_psf": stars.meta.get("sigma_psf"), "background": s.get("background", "local"),
                           "threshold": s.get("threshold", 5.0), "fov_deg_nominal": self.fov_deg,
                           "fov_tolerance": tol, "timeout_ms": s.get("timeout_ms"),
                           "mag_limit": s.get("mag_limit", 6.5)}
        return to_jsonable(out, nonfinite="null")

    @staticmethod
    def summary(record: dict) -> dict:
        """Values of a result for the batch's summary table: solved, RA, Dec, roll, RMS, matches."""
        def num(k):
            v = record.get(k)
            return float("nan") if v is None else float(v)

        return {"solved": bool(record.get("solved", False)), "ra_deg": num("ra_deg"), "dec_deg": num("dec_deg"),
                "roll_deg": num("roll_deg"), "rms_arcsec": num("rms_arcsec"),
                "n_matches": int(record.get("n_matches", 0))}
