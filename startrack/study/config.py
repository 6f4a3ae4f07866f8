"""What a study computes: the configuration (grids, estimators, trials, seed), its hash and its tasks.

A :class:`StudyConfig` is a product grid over the PSF radius sigma_psf, the
photon number Np, the ROI size, the pixel noise s_eta and the streak length
L, with the estimators to compare and the trial counts. It is split into
tasks of ``block_size`` trials of one (sigma_psf, Np, s_eta, L) group
(:meth:`StudyConfig.tasks`, named by :func:`task_id`); everything that
changes the results goes into :meth:`StudyConfig.config_hash`.
"""

from __future__ import annotations

__all__ = [
    "SCENARIOS",
    "ENGINE_VERSION",
    "EstimatorSpec",
    "StudyConfig",
    "grid",
    "task_id",
    "load_config_toml",
]

import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from startrack.centroid import streak_roi_size
from startrack.errors import StudyError
from startrack.limits import array_bytes, check_memory
from startrack.rendering.stars import MAX_FLUX_E

SCENARIOS = ("tracking", "acquisition", "frame")

#: version of the task format; part of the configuration hash
ENGINE_VERSION = 1

#: bytes per grid value (the list, the tuple, the configuration's JSON text)
_BYTES_PER_GRID_VALUE = 100
#: bytes per task held by a run (the task dict, its journal record and its aggregated row)
_BYTES_PER_TASK = 1000
#: bytes per frame pixel of the frame scenario (the render, then the pipeline's float copies and maps)
_BYTES_PER_FRAME_PIXEL = 112


def grid(start: float, stop: float, step: float) -> list:
    """Inclusive arithmetic grid ``start, start + step, ..., stop`` (rounded to 1e-10).

    Raises StudyError for a non-positive step or an inverted range, and
    ParameterError for a grid too long for the memory limit of
    :mod:`startrack.limits` (about 1100 bytes per value: each value of a
    study grid makes at least one task).

    >>> grid(0.2, 0.5, 0.1)
    [0.2, 0.3, 0.4, 0.5]
    """
    try:
        ok = all(np.ndim(v) == 0 and np.asarray(v).dtype.kind in "biuf" and np.isfinite(v) for v in (start, stop, step))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise StudyError(f"grid `start`, `stop`, `step` must be finite numbers, got {start!r}, {stop!r}, {step!r}")
    start, stop, step = float(start), float(stop), float(step)
    if step <= 0:
        raise StudyError(f"grid `step` must be > 0, got {step!r}")
    if stop < start:
        raise StudyError(f"grid is inverted: `stop` {stop!r} < `start` {start!r}")
    n_float = math.floor((stop - start) / step + 1e-9) + 1.0
    # each value of a study grid makes at least one task
    check_memory(f"the grid {start!r}:{stop!r}:{step!r} of {n_float:.4g} values",
                 n_float * (_BYTES_PER_GRID_VALUE + _BYTES_PER_TASK), hint="use a larger `step`")
    n = int(n_float)
    return [round(start + i * step, 10) for i in range(n)]


@dataclass(frozen=True)
class EstimatorSpec:
    """An estimator of a study: registry name, settings and a label.

    Parameters
    ----------
    name : str
        Name in :data:`startrack.centroid.CENTROIDERS`.
    settings : dict
        Keyword settings. A string value starting with ``=`` is an expression
        of the cell (``sigma_psf``, ``n_photons``, ``roi``, ``read_noise_e``,
        and ``smear_dx``, ``smear_dy``, the streak vector in px), e.g.
        ``{"sigma_w": "=sqrt(2)*sigma_psf"}``; a list of them gives a list,
        e.g. ``{"smear_px": ["=smear_dx", "=smear_dy"]}``. Settings the estimator
        takes among sigma_psf, roi and read_noise_e are filled in from the
        cell unless given.
    label : str, optional
        Column label in the results (default: the name, plus settings).
    """

    name: str
    settings: dict = field(default_factory=dict)
    label: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise StudyError(f"estimator `name` must be a registered name (str), got {self.name!r}")
        object.__setattr__(self, "settings", dict(self.settings or {}))
        if not self.label:
            lab = self.name
            if self.settings:
                lab += "(" + ",".join(f"{k}={v}" for k, v in sorted(self.settings.items())) + ")"
            object.__setattr__(self, "label", lab)

    @classmethod
    def coerce(cls, obj) -> EstimatorSpec:
        """An EstimatorSpec from a spec, a registry name or a dict with ``name``, ``settings``, ``label``."""
        if isinstance(obj, EstimatorSpec):
            return obj
        if isinstance(obj, str):
            return cls(obj)
        if isinstance(obj, dict):
            unknown = set(obj) - {"name", "settings", "label"}
            if unknown:
                raise StudyError(
                    f"estimator entry has unknown key(s) {sorted(unknown)}; allowed: name, settings, label")
            return cls(obj.get("name", ""), obj.get("settings", {}) or {}, obj.get("label", "") or "")
        raise StudyError(f"`estimators` entries must be names, dicts or EstimatorSpec, got {obj!r}")

    def to_dict(self) -> dict:
        """Plain JSON form (settings sorted), as stored in ``config.json``."""
        return {"name": self.name, "settings": dict(sorted(self.settings.items())), "label": self.label}


def _as_grid(name: str, values, *, integer=False, positive=True, odd=False) -> tuple:
    if isinstance(values, dict):
        try:
            values = grid(values["start"], values["stop"], values["step"])
        except KeyError as exc:
            raise StudyError(f"`{name}` range needs start, stop and step, missing {exc}") from None
    if np.isscalar(values):
        values = [values]
    try:
        vals = [float(v) for v in values]
    except (TypeError, ValueError):
        raise StudyError(f"`{name}` must be numbers, got {values!r}") from None
    if not vals:
        raise StudyError(f"`{name}` grid is empty; give at least one value")
    for v in vals:
        if not np.isfinite(v) or (positive and v <= 0) or (not positive and v < 0):
            raise StudyError(f"`{name}` values must be finite and {'> 0' if positive else '>= 0'}, got {v!r}")
        if integer and v != int(v):
            raise StudyError(f"`{name}` values must be integers, got {v!r}")
        if odd and (int(v) % 2 == 0 or v < 3):
            raise StudyError(f"`{name}` values must be odd integers >= 3, got {v!r}")
    if name == "n_photons" and max(vals) > MAX_FLUX_E:
        raise StudyError(
            f"`n_photons` values must be <= {MAX_FLUX_E:g} e- (the range of the renderer's Poisson sampler), "
            f"got {max(vals)!r}"
        )
    if len(set(vals)) != len(vals):
        raise StudyError(f"`{name}` grid has repeated values: {vals}")
    if integer:
        return tuple(int(v) for v in vals)
    return tuple(vals)


@dataclass(frozen=True)
class StudyConfig:
    """What a study computes (everything that goes into its hash).

    Parameters
    ----------
    scenario : {"tracking", "acquisition", "frame"}
        See :mod:`startrack.study`.
    sigma_psf, n_photons, roi, read_noise_e : sequence or dict
        Grid values (a list, a scalar, or ``{"start", "stop", "step"}``, both
        ends inclusive). sigma_psf in px (> 0), n_photons in e- (> 0 and <=
        1e15, the renderer's range), roi odd >= 3, read_noise_e in e- (>=
        0). Default read noise 10 e- (the paper's).
    estimators : sequence of str, dict or EstimatorSpec
        With distinct labels.
    n_trials : int
        Trials per cell (> 0).
    block_size : int
        Trials per task; the result depends on it (it sets the random streams),
        not on the scheduler.
    seed : int
        Root seed (>= 0).
    search_radius : int
        Maximum-search half width m for acquisition, px (>= 1).
    frame_shape : (int, int)
        Frame (H, W) of the frame scenario, px (ignored otherwise).
    frame_stars : int
        Stars per frame of the frame scenario (ignored otherwise).
    smear_px : float, sequence or dict
        Length of the streak every star leaves, px (the image motion during
        the exposure; >= 0, default 0: static spots): one value or a grid
        swept like the others (a list, or ``{"start", "stop", "step"}``),
        each length a column of the results. The patches then hold
        the smeared spot of :func:`startrack.theory.smeared_spot`, the truth
        is the mid-exposure position and the x error is measured as before
        (along the streak for `smear_angle_deg` = 0). Estimators learn the
        streak through the settings expressions ``smear_dx`` and ``smear_dy``
        (e.g. ``{"smear_px": ["=smear_dx", "=smear_dy"]}``); none is told it
        unasked. Not with the frame scenario. ROIs must hold the streak
        (:func:`startrack.centroid.streak_roi_size`; checked for the largest
        length). The random streams depend only on the seed, the (sigma_psf,
        Np, s_eta) group and the block, not on the length: every length sees
        the same positions and random streams, and each length of a grid gives
        the results of a study of that length alone. Stored as a tuple.
    smear_angle_deg : float
        Direction of the streak from the +x axis towards +y, degrees (default 0).

    Raises
    ------
    StudyError
        A bad value (the message names the field).
    ParameterError
        A study whose tasks, or one task's arrays, would not fit the memory
        limit of :mod:`startrack.limits` (:meth:`memory_bytes`).
    """

    scenario: str = "acquisition"
    sigma_psf: tuple = (0.6,)
    n_photons: tuple = (1000.0,)
    roi: tuple = (3,)
    read_noise_e: tuple = (10.0,)
    estimators: tuple = ("cog",)
    n_trials: int = 10000
    block_size: int = 10000
    seed: int = 0
    search_radius: int = 3
    frame_shape: tuple = (128, 128)
    frame_stars: int = 16
    smear_px: tuple = (0.0,)
    smear_angle_deg: float = 0.0

    def __post_init__(self):
        if not isinstance(self.scenario, str) or self.scenario not in SCENARIOS:
            raise StudyError(f"`scenario` must be one of {list(SCENARIOS)}, got {self.scenario!r}")
        object.__setattr__(self, "sigma_psf", _as_grid("sigma_psf", self.sigma_psf))
        object.__setattr__(self, "n_photons", _as_grid("n_photons", self.n_photons))
        object.__setattr__(self, "roi", _as_grid("roi", self.roi, integer=True, odd=True))
        object.__setattr__(self, "read_noise_e", _as_grid("read_noise_e", self.read_noise_e, positive=False))
        ests = self.estimators
        if isinstance(ests, (str, dict, EstimatorSpec)):
            ests = [ests]
        if not isinstance(ests, (list, tuple)):
            raise StudyError(f"`estimators` must be a name, a dict, an EstimatorSpec or a list of them, got {ests!r}")
        ests = tuple(EstimatorSpec.coerce(e) for e in ests)
        if not ests:
            raise StudyError("`estimators` is empty; give at least one estimator name")
        labels = [e.label for e in ests]
        if len(set(labels)) != len(labels):
            raise StudyError(f"`estimators` labels must be distinct, got {labels}")
        object.__setattr__(self, "estimators", ests)
        for name in ("n_trials", "block_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise StudyError(f"`{name}` must be an integer > 0, got {v!r}")
            object.__setattr__(self, name, int(v))
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise StudyError(f"`seed` must be an integer >= 0, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        sr = self.search_radius
        if isinstance(sr, bool) or not isinstance(sr, (int, np.integer)) or sr < 1:
            raise StudyError(f"`search_radius` must be an integer >= 1, got {sr!r}")
        object.__setattr__(self, "search_radius", int(sr))
        try:
            fs = tuple(int(v) for v in self.frame_shape)
        except (TypeError, ValueError):
            fs = ()
        if len(fs) != 2 or min(fs) < 16:
            raise StudyError(f"`frame_shape` must be (H, W) with H, W >= 16, got {self.frame_shape!r}")
        object.__setattr__(self, "frame_shape", fs)
        fst = self.frame_stars
        if isinstance(fst, bool) or not isinstance(fst, (int, np.integer)) or fst < 1:
            raise StudyError(f"`frame_stars` must be an integer >= 1, got {fst!r}")
        object.__setattr__(self, "frame_stars", int(fst))
        sm = self.smear_px
        if isinstance(sm, bool) or (isinstance(sm, (list, tuple)) and any(isinstance(x, bool) for x in sm)):
            raise StudyError(f"`smear_px` must be finite streak lengths >= 0 px, got {sm!r}")
        object.__setattr__(self, "smear_px", _as_grid("smear_px", sm, positive=False))
        a = self.smear_angle_deg
        try:
            ok = np.ndim(a) == 0 and np.asarray(a).dtype.kind in "biuf" and not isinstance(a, bool)
            ok = ok and bool(np.isfinite(a))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise StudyError(f"`smear_angle_deg` must be a finite angle in degrees, got {a!r}")
        object.__setattr__(self, "smear_angle_deg", float(a))
        lmax = max(self.smear_px)
        if lmax > 0 and self.scenario == "frame":
            raise StudyError(f"`smear_px` > 0 (got {lmax:g}) needs the tracking or acquisition scenario, not 'frame'")
        if lmax > 0:  # the largest ROI (the rendered patch) must hold the longest streak and 2 sigma_psf beyond
            need = streak_roi_size(self.smear_vector(lmax), max(self.sigma_psf), n_sigma=2.0)
            if max(self.roi) < need:
                raise StudyError(
                    f"`roi` up to {max(self.roi)} px cannot hold a streak of `smear_px`={lmax:g} px at "
                    f"{self.smear_angle_deg:g} deg (sigma_psf {max(self.sigma_psf):g} px): the largest ROI must be "
                    f">= {need} px")
        self._check_memory()

    # -- size ---------------------------------------------------------------
    def n_tasks(self) -> int:
        """Number of tasks: (sigma_psf, Np, s_eta, L) groups x ceil(n_trials / block_size)."""
        groups = len(self.sigma_psf) * len(self.n_photons) * len(self.read_noise_e) * len(self.smear_px)
        return groups * -(-self.n_trials // self.block_size)

    def task_memory_bytes(self) -> int:
        """Estimated peak bytes of one task (one block of trials), see :mod:`startrack.study.engine`.

        Patch scenarios: per trial 8 (4 P^2 + 8 kmax^2) + 200 bytes, P = kmax
        + 2 m the patch side (m the search radius in acquisition): the
        Poisson image and its noise, then the ROIs and the estimators'
        arrays. Frame scenario: 112 bytes per frame pixel plus 1000 per
        star.
        """
        kmax = max(self.roi)
        n = min(self.block_size, self.n_trials)
        if self.scenario == "frame":
            h, w = self.frame_shape
            return array_bytes(h, w, itemsize=_BYTES_PER_FRAME_PIXEL) + array_bytes(self.frame_stars, itemsize=1000)
        p = kmax + 2 * (self.search_radius if self.scenario == "acquisition" else 0)
        return array_bytes(n, itemsize=8 * (4 * p * p + 8 * kmax * kmax) + 200)

    def memory_bytes(self) -> int:
        """Estimated peak bytes of a run: 1000 per task plus the largest task (:meth:`task_memory_bytes`)."""
        return self.n_tasks() * _BYTES_PER_TASK + self.task_memory_bytes()

    def _check_memory(self):
        n_tasks = self.n_tasks()
        smear = f" x {len(self.smear_px)} smear_px" if len(self.smear_px) > 1 else ""
        if self.scenario == "frame":
            task = f"frames of `frame_shape`={self.frame_shape} with `frame_stars`={self.frame_stars}"
        else:
            task = (f"tasks of {min(self.block_size, self.n_trials)} trials (`roi` up to {max(self.roi)}, "
                    f"`search_radius`={self.search_radius})")
        check_memory(
            f"a study of {n_tasks} task(s) (`n_trials`={self.n_trials}, `block_size`={self.block_size}, "
            f"{len(self.sigma_psf)} sigma_psf x {len(self.n_photons)} n_photons x {len(self.read_noise_e)} "
            f"read_noise_e{smear} values) with {task}",
            self.memory_bytes(),
            hint="use fewer trials, a smaller `block_size`, smaller ROIs or a coarser grid",
        )

    # -- serialisation ------------------------------------------------------
    def to_dict(self) -> dict:
        d = {
            "engine": ENGINE_VERSION,
            "scenario": self.scenario,
            "sigma_psf": list(self.sigma_psf),
            "n_photons": list(self.n_photons),
            "roi": list(self.roi),
            "read_noise_e": list(self.read_noise_e),
            "estimators": [e.to_dict() for e in self.estimators],
            "n_trials": self.n_trials,
            "block_size": self.block_size,
            "seed": self.seed,
            "search_radius": self.search_radius,
        }
        if self.scenario == "frame":  # only then part of the configuration (and its hash)
            d["frame_shape"] = list(self.frame_shape)
            d["frame_stars"] = self.frame_stars
        if max(self.smear_px) > 0:  # only then: static studies keep their hash
            # one length: a number (the form of single-length studies); a grid: the list
            d["smear_px"] = self.smear_px[0] if len(self.smear_px) == 1 else list(self.smear_px)
            d["smear_angle_deg"] = self.smear_angle_deg
        return d

    def smear_vector(self, length=None) -> tuple:
        """The streak vector (dx, dy) px of a length (default the largest of :attr:`smear_px`) at
        :attr:`smear_angle_deg`."""
        length = max(self.smear_px) if length is None else float(length)
        a = math.radians(self.smear_angle_deg)
        return (length * math.cos(a), length * math.sin(a))

    @classmethod
    def from_dict(cls, d: dict) -> StudyConfig:
        """The configuration of :meth:`to_dict` (or a hand-written dict); unknown keys raise StudyError."""
        d = dict(d)
        d.pop("engine", None)
        allowed = set(cls.__dataclass_fields__)
        unknown = set(d) - allowed
        if unknown:
            raise StudyError(f"study configuration has unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**d)

    def config_hash(self) -> str:
        """First 16 hex digits of the SHA-256 of :meth:`to_dict` (keys sorted): names the study's results."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    # -- tasks --------------------------------------------------------------
    def tasks(self) -> list:
        """All tasks in a fixed order: groups (sigma, Np, s_eta, L) by blocks.

        Each task is ``{sigma_psf, n_photons, read_noise_e, smear_px, block,
        n}`` (smear_px the streak length L, px).
        """
        self._check_memory()  # again: the limit may have been lowered since the configuration was made
        nb = -(-self.n_trials // self.block_size)
        out = []
        for rn in self.read_noise_e:
            for nph in self.n_photons:
                for length in self.smear_px:
                    for s in self.sigma_psf:
                        for b in range(nb):
                            n = min(self.block_size, self.n_trials - b * self.block_size)
                            out.append({"sigma_psf": s, "n_photons": nph, "read_noise_e": rn, "smear_px": length,
                                        "block": b, "n": n})
        return out


def task_id(task: dict) -> str:
    """The name of a task (one block of one (sigma_psf, Np, s_eta, L) group) in ``tasks.jsonl``.

    A static task (L = 0 or no ``smear_px``) keeps the name it had before
    the length was a grid axis, so the journals of static studies resume.
    """
    tid = f"s={task['sigma_psf']!r}|np={task['n_photons']!r}|rn={task['read_noise_e']!r}|b={task['block']}"
    length = float(task.get("smear_px", 0.0))
    return tid + (f"|L={length!r}" if length > 0 else "")


def load_config_toml(path) -> StudyConfig:
    """Read a study configuration from TOML.

    Top-level keys are the :class:`StudyConfig` fields; grids may sit in a
    ``[grid]`` table, estimators in ``[[estimator]]`` tables (name, label,
    settings).
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: the `tomli` dependency
        import tomli as tomllib
    try:
        with open(path, "rb") as fh:
            d = tomllib.load(fh)
    except OSError as exc:
        raise StudyError(f"cannot read study configuration {str(path)!r}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"study configuration {str(path)!r} is not valid TOML: {exc}") from None
    d.update(d.pop("grid", {}))
    if "estimator" in d:
        d["estimators"] = d.pop("estimator")
    return StudyConfig.from_dict(d)
