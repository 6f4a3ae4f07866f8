"""What a study computes: the configuration (grids, estimators, trials, seed), its hash and its tasks.

A :class:`StudyConfig` is a product grid over the PSF radius sigma_psf, the
photon number Np, the ROI size and the pixel noise s_eta, with the estimators
to compare and the trial counts. It is split into tasks of ``block_size``
trials of one (sigma_psf, Np, s_eta) group (:meth:`StudyConfig.tasks`,
named by :func:`task_id`); everything that changes the results goes into
:meth:`StudyConfig.config_hash`.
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

from startrack.errors import StudyError

SCENARIOS = ("tracking", "acquisition", "frame")

#: version of the task format; part of the configuration hash
ENGINE_VERSION = 1


def grid(start: float, stop: float, step: float) -> list:
    """Inclusive arithmetic grid ``start, start + step, ..., stop`` (rounded to 1e-10).

    Raises StudyError for a non-positive step or an inverted range.

    >>> grid(0.2, 0.5, 0.1)
    [0.2, 0.3, 0.4, 0.5]
    """
    if not (np.isfinite(start) and np.isfinite(stop) and np.isfinite(step)):
        raise StudyError(f"grid `start`, `stop`, `step` must be finite, got {start!r}, {stop!r}, {step!r}")
    if step <= 0:
        raise StudyError(f"grid `step` must be > 0, got {step!r}")
    if stop < start:
        raise StudyError(f"grid is inverted: `stop` {stop!r} < `start` {start!r}")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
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
        of the cell (``sigma_psf``, ``n_photons``, ``roi``, ``read_noise_e``),
        e.g. ``{"sigma_w": "=sqrt(2)*sigma_psf"}``. Settings the estimator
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
        ends inclusive). sigma_psf in px (> 0), n_photons in e- (> 0), roi odd
        >= 3, read_noise_e in e- (>= 0). Default read noise 10 e- (the paper's).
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

    def __post_init__(self):
        if self.scenario not in SCENARIOS:
            raise StudyError(f"`scenario` must be one of {list(SCENARIOS)}, got {self.scenario!r}")
        object.__setattr__(self, "sigma_psf", _as_grid("sigma_psf", self.sigma_psf))
        object.__setattr__(self, "n_photons", _as_grid("n_photons", self.n_photons))
        object.__setattr__(self, "roi", _as_grid("roi", self.roi, integer=True, odd=True))
        object.__setattr__(self, "read_noise_e", _as_grid("read_noise_e", self.read_noise_e, positive=False))
        ests = self.estimators
        if isinstance(ests, (str, dict, EstimatorSpec)):
            ests = [ests]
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
        return d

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
        """All tasks in a fixed order: groups (sigma, Np, s_eta) by blocks."""
        nb = -(-self.n_trials // self.block_size)
        out = []
        for rn in self.read_noise_e:
            for nph in self.n_photons:
                for s in self.sigma_psf:
                    for b in range(nb):
                        n = min(self.block_size, self.n_trials - b * self.block_size)
                        out.append({"sigma_psf": s, "n_photons": nph, "read_noise_e": rn, "block": b, "n": n})
        return out


def task_id(task: dict) -> str:
    """The name of a task (one block of one (sigma_psf, Np, s_eta) group) in ``tasks.jsonl``."""
    return f"s={task['sigma_psf']!r}|np={task['n_photons']!r}|rn={task['read_noise_e']!r}|b={task['block']}"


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
