"""Monte Carlo studies of centroid estimators: scenarios, sweeps, results tables.

A study sweeps PSF radius sigma_psf, photon number Np, ROI size and pixel
noise s_eta over a product grid, renders noisy spots as the paper does
(``shared/paper/NOTES.md``: pixel-integrated Gaussian, Poisson(I_ij) +
N(0, s_eta^2), no background) and runs a set of estimators on the *same*
trials, then reports per cell the RMS x error, the normalised error
sigma_n,x = sigma_x / sigma_psf (paper Sec. 5.1) with Monte Carlo standard
errors, the bias, the fractions of wrong-ROI offsets, and beside them the
analytic error (:func:`startrack.theory.centroid_error`) and the CRLB
(:func:`startrack.theory.crlb`).

Scenarios (ROI level)
---------------------
``"tracking"``
    The true centre (x0, y0) is uniform in [-1/2, 1/2] about the ROI centre
    pixel; no search.
``"acquisition"``
    The centre is uniform within a pixel; the maximum of a noisy
    (k_max + 2 m) x (k_max + 2 m) patch is searched within +-m px (m =
    ``search_radius``, 3 by default) of the true pixel, and each k x k ROI is
    centred on that maximum pixel, which is sometimes the wrong one (paper
    Sec. 5.2, Fig. 6c/d). The error is measured against the true centre
    relative to the chosen ROI centre. One patch serves every ROI size.

Scenario (frame level)
----------------------
``"frame"``
    Whole frames (``frame_shape``, ``frame_stars`` stars of flux Np each,
    uniform positions) rendered by :func:`startrack.render.render` and
    processed by :func:`startrack.pipeline.process_frame` (background
    estimate, detection, maximum search, ROI cut, estimator); errors against
    the truth table. Stars not detected count as failed. ``n_trials`` counts
    stars.

Work is split into tasks of ``block_size`` trials of one (sigma_psf, Np,
s_eta) group. Every task draws from its own ``SeedSequence(seed,
spawn_key=(cell key words..., block))``, so the results are the same
whichever scheduler ran the tasks, in whatever order. Each finished task is
appended to ``tasks.jsonl`` in the output folder; a study started again on
the same folder resumes, and a folder holding another configuration is
refused.

Examples
--------
>>> from startrack.study import StudyConfig, run_study
>>> cfg = StudyConfig(scenario="tracking", sigma_psf=[0.6], n_photons=[1e4],
...                   roi=[3], estimators=["cog"], n_trials=2000, seed=1)
>>> res = run_study(cfg)
>>> round(float(res.table["rms_x"][0]), 2)   # Eq. 38 gives 0.039 px
0.04
"""

from __future__ import annotations

__all__ = [
    "SCENARIOS",
    "EstimatorSpec",
    "StudyConfig",
    "StudyResult",
    "grid",
    "run_study",
    "load_study",
    "find_minima",
    "simulate_errors",
    "load_config_toml",
]

import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from startrack.errors import StudyError
from startrack.study import engine as _eng
from startrack.table import Table, atomic_write_text

log = logging.getLogger(__name__)

SCENARIOS = ("tracking", "acquisition", "frame")

#: version of the task format; part of the configuration hash
ENGINE_VERSION = 1

#: estimators for which theory.centroid_error applies, and its `correction`
THEORY_CORRECTION = {"cog": "none", "cog_lut": "full", "cog_linear": "linear"}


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
        if isinstance(obj, EstimatorSpec):
            return obj
        if isinstance(obj, str):
            return cls(obj)
        if isinstance(obj, dict):
            unknown = set(obj) - {"name", "settings", "label"}
            if unknown:
                raise StudyError(f"estimator entry has unknown key(s) {sorted(unknown)}; allowed: name, settings, label")
            return cls(obj.get("name", ""), obj.get("settings", {}) or {}, obj.get("label", "") or "")
        raise StudyError(f"`estimators` entries must be names, dicts or EstimatorSpec, got {obj!r}")

    def to_dict(self) -> dict:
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
    scenario : {"tracking", "acquisition"}
        See the module docstring.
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
        d = dict(d)
        d.pop("engine", None)
        allowed = {f for f in cls.__dataclass_fields__}
        unknown = set(d) - allowed
        if unknown:
            raise StudyError(f"study configuration has unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**d)

    def config_hash(self) -> str:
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
    return f"s={task['sigma_psf']!r}|np={task['n_photons']!r}|rn={task['read_noise_e']!r}|b={task['block']}"


def load_config_toml(path) -> StudyConfig:
    """Read a study configuration from TOML.

    Top-level keys are the :class:`StudyConfig` fields; grids may sit in a
    ``[grid]`` table, estimators in ``[[estimator]]`` tables (name, label,
    settings).
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        try:
            import tomli as tomllib
        except ModuleNotFoundError:
            raise StudyError("reading TOML on Python 3.10 needs the `tomli` package") from None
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


# ---------------------------------------------------------------------------
# validation up front

def _check_estimators(cfg: StudyConfig) -> dict:
    """Build every estimator for every cell once; return {(label, roi, sigma, Np, rn): reason}.

    Raises StudyError for an unknown name or for settings refused by every cell.
    """
    from startrack.centroid import CENTROIDERS, get_centroider

    refused = {}
    for spec in cfg.estimators:
        if spec.name not in CENTROIDERS:
            try:
                get_centroider(spec.name)  # loads entry points; raises with the list of known names
            except Exception as exc:
                raise StudyError(f"estimator {spec.label!r}: {exc}") from None
        reasons = []
        n_cells = 0
        for rn in cfg.read_noise_e:
            for nph in cfg.n_photons:
                for k in cfg.roi:
                    for s in cfg.sigma_psf:
                        n_cells += 1
                        cell = {"sigma_psf": s, "n_photons": nph, "roi": k, "read_noise_e": rn}
                        est, reason = _eng.build_estimator(spec.name, spec.settings, cell)
                        if est is None:
                            refused[(spec.label, k, s, nph, rn)] = reason
                            reasons.append(reason)
        if len(reasons) == n_cells:
            raise StudyError(f"estimator {spec.label!r} refuses its settings {spec.settings} in every cell: {reasons[0]}")
    return refused


# ---------------------------------------------------------------------------
# output folder

def _prepare_out(out_dir, cfg: StudyConfig) -> dict:
    """Create or reopen an output folder; return {task_id: result} of finished tasks."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cpath = out / "config.json"
    h = cfg.config_hash()
    if cpath.exists():
        try:
            old = json.loads(cpath.read_text())
        except (OSError, ValueError) as exc:
            raise StudyError(f"output folder {str(out)!r} has an unreadable config.json ({exc}); use a new folder") from None
        if old.get("hash") != h:
            raise StudyError(
                f"output folder {str(out)!r} holds results of a different configuration "
                f"(hash {old.get('hash')!r}, this one {h!r}); use another `out_dir` or delete it"
            )
    else:
        if (out / "tasks.jsonl").exists():
            raise StudyError(f"output folder {str(out)!r} has tasks.jsonl but no config.json; refusing to mix results")
        atomic_write_text(cpath, json.dumps({"hash": h, "config": cfg.to_dict()}, indent=1, sort_keys=True) + "\n")
    done = {}
    tpath = out / "tasks.jsonl"
    if tpath.exists():
        text = tpath.read_text()
        if text and not text.endswith("\n"):
            # a line cut short by an interruption: drop it (that task runs again) so
            # that the next appended line starts on a line of its own
            text = text[: text.rfind("\n") + 1]
            atomic_write_text(tpath, text)
        with open(tpath) as fh:
            for line in fh:
                try:
                    rec = json.loads(line)
                except ValueError:  # a line cut short by an interruption: that task runs again
                    continue
                if isinstance(rec, dict) and "id" in rec and "result" in rec:
                    done[rec["id"]] = rec["result"]
    return done


# ---------------------------------------------------------------------------
# schedulers

def _dask_client(address, n_workers, connect_timeout):
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - dask is an extra
        raise StudyError("scheduler='dask' needs dask[distributed] (pip install startrack[dask])") from None
    if address:
        try:
            client = Client(address, timeout=f"{connect_timeout}s")
        except (OSError, TimeoutError) as exc:
            raise StudyError(
                f"cannot reach the Dask scheduler at `address` {address!r} within {connect_timeout} s: {exc}"
            ) from None
        return client, None
    cluster = LocalCluster(
        n_workers=n_workers or 2, threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    return Client(cluster), cluster


def _run_local(cfgd, todo, on_done, should_stop):
    for t in todo:
        if should_stop():
            break
        on_done(t, _eng.run_task(cfgd, t))


def _run_dask(cfgd, todo, on_done, should_stop, address, n_workers, connect_timeout, processes):
    from distributed import as_completed

    if address is None and processes is False:
        from distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=n_workers or 2, threads_per_worker=1, processes=False, dashboard_address=":0")
        client = Client(cluster)
    else:
        client, cluster = _dask_client(address, n_workers, connect_timeout)
    try:
        cfg_f = client.scatter(cfgd, broadcast=True)
        futs = {}
        for t in todo:
            f = client.submit(_eng.run_task, cfg_f, t, pure=False)
            futs[f] = t
        ac = as_completed(list(futs))
        for f in ac:
            t = futs[f]
            on_done(t, f.result())
            if should_stop():
                for g in futs:
                    g.cancel()
                break
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ---------------------------------------------------------------------------

@dataclass
class StudyResult:
    """Results of a study.

    Attributes
    ----------
    table : Table
        One row per (estimator, roi, sigma_psf, n_photons, read_noise_e); see
        :func:`run_study` for the columns.
    config : StudyConfig
    complete : bool
        False when the run stopped early (``max_tasks``); the table then holds
        the trials finished so far.
    n_tasks_run : int
        Tasks computed in this call (not read back from the folder).
    wall_s : float
        Wall time of this call, s.
    """

    table: Table
    config: StudyConfig
    complete: bool
    n_tasks_run: int = 0
    wall_s: float = 0.0

    def minima(self, **kw) -> Table:
        return find_minima(self.table, **kw)


def run_study(config, out_dir=None, *, scheduler: str = "local", address=None, n_workers=None,
              processes: bool = True, connect_timeout: float = 3.0, progress: bool = False,
              max_tasks=None, callback=None) -> StudyResult:
    """Run (or resume) a study and return its results table.

    Parameters
    ----------
    config : StudyConfig or dict
    out_dir : path, optional
        Folder for config.json, tasks.jsonl (one line per finished task,
        written as it completes), results.csv and minima.csv. A folder with
        another configuration is refused. Without it nothing is written.
    scheduler : {"local", "dask"}
        "local" runs the tasks in this process; "dask" on dask.distributed: a
        LocalCluster of `n_workers` (default 2) processes (threads with
        ``processes=False``), or the cluster at `address`.
    connect_timeout : float
        Seconds to wait for the scheduler at `address` before StudyError.
    progress : bool
        Show a tqdm progress bar (off by default; the CLI turns it on).
    max_tasks : int, optional
        Stop after computing this many tasks (the result is then incomplete;
        run again to resume).
    callback : callable, optional
        ``callback(n_done, n_total)`` after each task is written; an exception
        it raises stops the study (finished tasks stay written).

    Returns
    -------
    StudyResult
        ``table`` columns: scenario, estimator (label), name, roi, sigma_psf,
        n_photons, read_noise_e, n_trials, n_failed, rms_x, rms_x_se, sigma_n,
        sigma_n_se, bias_x, bias_x_se, frac_offset_1, frac_offset_2,
        frac_offset_gt2, theory_error, theory_sigma_n, crlb, crlb_n, reason.
        rms_x_se is the delta-method Monte Carlo standard error
        sqrt(var(e^2)/N) / (2 rms).

    Raises
    ------
    StudyError
        Bad configuration, unknown estimator, settings refused in every cell,
        an unreachable Dask address, or an output folder of another study.
    """
    cfg = config if isinstance(config, StudyConfig) else StudyConfig.from_dict(config)
    if scheduler not in ("local", "dask"):
        raise StudyError(f"`scheduler` must be 'local' or 'dask', got {scheduler!r}")
    if max_tasks is not None and (not isinstance(max_tasks, (int, np.integer)) or max_tasks < 0):
        raise StudyError(f"`max_tasks` must be an integer >= 0, got {max_tasks!r}")
    t0 = time.perf_counter()
    refused = _check_estimators(cfg)
    all_tasks = cfg.tasks()
    done = _prepare_out(out_dir, cfg) if out_dir is not None else {}
    todo = [t for t in all_tasks if task_id(t) not in done]
    cfgd = cfg.to_dict()
    state = {"n": 0}
    tpath = Path(out_dir) / "tasks.jsonl" if out_dir is not None else None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(all_tasks), initial=len(all_tasks) - len(todo), unit="task", desc="study")

    def on_done(t, res):
        tid = task_id(t)
        done[tid] = res
        if tpath is not None:
            with open(tpath, "a") as fh:
                fh.write(json.dumps({"id": tid, "result": res}) + "\n")
                fh.flush()
        state["n"] += 1
        if bar is not None:
            bar.update(1)
        if callback is not None:
            callback(len(done), len(all_tasks))

    def should_stop():
        return max_tasks is not None and state["n"] >= max_tasks

    try:
        if todo and not should_stop():
            if scheduler == "local":
                _run_local(cfgd, todo, on_done, should_stop)
            else:
                _run_dask(cfgd, todo, on_done, should_stop, address, n_workers, connect_timeout, processes)
    finally:
        if bar is not None:
            bar.close()
    complete = all(task_id(t) in done for t in all_tasks)
    table = _aggregate(cfg, all_tasks, done, refused)
    if out_dir is not None:
        table.to_csv(Path(out_dir) / "results.csv")
        if complete:
            find_minima(table).to_csv(Path(out_dir) / "minima.csv")
    return StudyResult(table, cfg, complete, state["n"], time.perf_counter() - t0)


def load_study(out_dir) -> StudyResult:
    """Rebuild the results of a (possibly unfinished) study from its folder."""
    out = Path(out_dir)
    try:
        d = json.loads((out / "config.json").read_text())
    except (OSError, ValueError) as exc:
        raise StudyError(f"{str(out)!r} is not a study folder (config.json: {exc})") from None
    cfg = StudyConfig.from_dict(d["config"])
    done = _prepare_out(out, cfg)
    tasks = cfg.tasks()
    refused = _check_estimators(cfg)
    table = _aggregate(cfg, tasks, done, refused)
    return StudyResult(table, cfg, all(task_id(t) in done for t in tasks))


# ---------------------------------------------------------------------------
# aggregation

def _theory(cfg: StudyConfig):
    try:
        from startrack import theory
    except ImportError:  # pragma: no cover - the theory module ships with the package
        log.warning("startrack.theory is not available: theory_error and crlb are NaN")
        return None
    return theory


def _aggregate(cfg: StudyConfig, tasks, done, refused) -> Table:
    """Sum task statistics over blocks (in block order) into the results table."""
    groups = {}
    for t in tasks:  # tasks() lists blocks in order within each group
        groups.setdefault((t["sigma_psf"], t["n_photons"], t["read_noise_e"]), []).append(t)
    theory = _theory(cfg)
    crlb_cache = {}
    rows = {c: [] for c in _COLUMNS}
    for (s, nph, rn), ts in groups.items():
        res = [done.get(task_id(t)) for t in ts]
        res = [r for r in res if r is not None]
        n_total = sum(t["n"] for t in ts if task_id(t) in done)
        off = np.zeros(4, dtype=np.int64)
        for r in res:
            off += np.asarray(r["offsets"], dtype=np.int64)
        n_off = int(off.sum())
        if (s, nph, rn) not in crlb_cache:
            crlb_cache[(s, nph, rn)] = _crlb(theory, nph, s, rn)
        crlb = crlb_cache[(s, nph, rn)]
        for k in cfg.roi:
            for spec in cfg.estimators:
                key = f"{spec.label}|{k}"
                n_ok = n_failed = 0
                s1 = s2 = s4 = 0.0
                reason = refused.get((spec.label, k, s, nph, rn), "")
                for r in res:
                    c = r["cells"][key]
                    if "reason" in c:
                        reason = reason or c["reason"]
                        n_failed += c["n_failed"]
                        continue
                    n_ok += c["n_ok"]
                    n_failed += c["n_failed"]
                    s1 += c["s1"]
                    s2 += c["s2"]
                    s4 += c["s4"]
                if n_ok > 0:
                    m1, m2, m4 = s1 / n_ok, s2 / n_ok, s4 / n_ok
                    rms = math.sqrt(m2)
                    var_e2 = max(m4 - m2 * m2, 0.0)
                    rms_se = math.sqrt(var_e2 / n_ok) / (2 * rms) if rms > 0 else float("nan")
                    bias = m1
                    bias_se = math.sqrt(max(m2 - m1 * m1, 0.0) / n_ok)
                else:
                    rms = rms_se = bias = bias_se = float("nan")
                th = _theory_error(theory, spec.name, nph, s, k, rn)
                rows["scenario"].append(cfg.scenario)
                rows["estimator"].append(spec.label)
                rows["name"].append(spec.name)
                rows["roi"].append(k)
                rows["sigma_psf"].append(s)
                rows["n_photons"].append(nph)
                rows["read_noise_e"].append(rn)
                rows["n_trials"].append(n_total)
                rows["n_failed"].append(n_failed)
                rows["rms_x"].append(rms)
                rows["rms_x_se"].append(rms_se)
                rows["sigma_n"].append(rms / s)
                rows["sigma_n_se"].append(rms_se / s)
                rows["bias_x"].append(bias)
                rows["bias_x_se"].append(bias_se)
                for j, c in enumerate(("frac_offset_1", "frac_offset_2", "frac_offset_gt2")):
                    rows[c].append(off[j + 1] / n_off if n_off else float("nan"))
                rows["theory_error"].append(th)
                rows["theory_sigma_n"].append(th / s)
                rows["crlb"].append(crlb)
                rows["crlb_n"].append(crlb / s)
                rows["reason"].append(reason.replace("\n", " "))
    table = Table(rows, meta={"config": cfg.to_dict()})
    if len(table):
        lab_order = {e.label: i for i, e in enumerate(cfg.estimators)}
        est_idx = np.array([lab_order[x] for x in table["estimator"]])
        order = np.lexsort((table["sigma_psf"], table["roi"], est_idx, table["n_photons"], table["read_noise_e"]))
        table = table[order]
    return table


_COLUMNS = [
    "scenario", "estimator", "name", "roi", "sigma_psf", "n_photons", "read_noise_e", "n_trials", "n_failed",
    "rms_x", "rms_x_se", "sigma_n", "sigma_n_se", "bias_x", "bias_x_se",
    "frac_offset_1", "frac_offset_2", "frac_offset_gt2",
    "theory_error", "theory_sigma_n", "crlb", "crlb_n", "reason",
]


def _crlb(theory, nph, s, rn) -> float:
    if theory is None or not hasattr(theory, "crlb"):
        return float("nan")
    return float(np.asarray(theory.crlb(nph, s, rn, average=True)).ravel()[0])


def _theory_error(theory, name, nph, s, k, rn) -> float:
    corr = THEORY_CORRECTION.get(name)
    if corr is None or theory is None or not hasattr(theory, "centroid_error"):
        return float("nan")
    try:
        return float(np.asarray(theory.centroid_error(nph, s, k, rn, correction=corr)).ravel()[0])
    except (StudyError, ValueError):  # e.g. the full correction below its invertible range
        return float("nan")


# ---------------------------------------------------------------------------
# minimum search (paper Sec. 5.3)

def find_minima(table: Table, *, column: str = "sigma_n", window: float = 0.1) -> Table:
    """Minimum of the normalised error over sigma_psf per (scenario, estimator, roi, Np, s_eta).

    As in the paper's Sec. 5.3 the raw grid minimum is reported
    (``sigma_n_min`` at ``sigma_at_min``, with that cell's standard error).
    Beside it, a refined minimum: a parabola fitted (least squares, weighted by
    1/se) to the grid points within +-`window` px of sigma_psf around the raw
    minimum (at least 3); its vertex is ``sigma_at_min_fit`` /
    ``sigma_n_min_fit`` when it lies inside those points (NaN otherwise). The refinement smooths Monte Carlo
    noise, which moves the raw argmin by several grid steps where the curve is
    flat. A row ``estimator="CRLB"`` gives the minimum of crlb_n.
    """
    keys = ["scenario", "estimator", "roi", "n_photons", "read_noise_e"]
    rows = {c: [] for c in keys + ["sigma_n_min", "sigma_n_min_se", "sigma_at_min", "sigma_n_min_fit",
                                     "sigma_at_min_fit", "n_sigma"]}
    if len(table) == 0:
        return Table(rows)
    groups = {}
    for i in range(len(table)):
        g = tuple(table[c][i] for c in keys)
        groups.setdefault(g, []).append(i)
    crlb_done = set()
    for g, idx in groups.items():
        idx = np.asarray(idx)
        s = table["sigma_psf"][idx].astype(float)
        order = np.argsort(s)
        idx, s = idx[order], s[order]
        y = table[column][idx].astype(float)
        se = table[column + "_se"][idx].astype(float) if column + "_se" in table else np.full(len(y), np.nan)
        _min_row(rows, g, keys, s, y, se, window)
        ck = (g[0], g[3], g[4])
        if "crlb_n" in table and ck not in crlb_done:
            crlb_done.add(ck)
            cy = table["crlb_n"][idx].astype(float)
            gc = (g[0], "CRLB", 0, g[3], g[4])
            _min_row(rows, gc, keys, s, cy, np.zeros_like(cy), window)
    return Table(rows)


def _min_row(rows, g, keys, s, y, se, window):
    for c, v in zip(keys, g):
        rows[c].append(v)
    ok = np.isfinite(y)
    rows["n_sigma"].append(int(ok.sum()))
    if not ok.any():
        for c in ("sigma_n_min", "sigma_n_min_se", "sigma_at_min", "sigma_n_min_fit", "sigma_at_min_fit"):
            rows[c].append(float("nan"))
        return
    i = int(np.nanargmin(np.where(ok, y, np.inf)))
    rows["sigma_n_min"].append(float(y[i]))
    rows["sigma_n_min_se"].append(float(se[i]))
    rows["sigma_at_min"].append(float(s[i]))
    near = np.abs(s - s[i]) <= window + 1e-9
    ss, yy, ee = s[near], y[near], se[near]
    good = np.isfinite(yy)
    xv, fv = np.nan, np.nan
    if good.sum() >= 3:
        w = 1.0 / np.where(np.isfinite(ee[good]) & (ee[good] > 0), ee[good], np.nanmedian(ee[good]) or 1.0)
        if not np.all(np.isfinite(w)):
            w = np.ones(good.sum())
        c2, c1, c0 = np.polyfit(ss[good] - s[i], yy[good], 2, w=w)
        if c2 > 0:
            xv = -c1 / (2 * c2)
            if ss[good].min() - s[i] <= xv <= ss[good].max() - s[i]:
                fv = c0 - c1 * c1 / (4 * c2)
                xv = xv + s[i]
            else:
                xv = np.nan
    rows["sigma_n_min_fit"].append(float(fv))
    rows["sigma_at_min_fit"].append(float(xv))


# ---------------------------------------------------------------------------

def simulate_errors(scenario: str, sigma_psf: float, n_photons: float, roi: int, estimators,
                    *, read_noise_e: float = 10.0, n_trials: int = 10000, seed: int = 0,
                    search_radius: int = 3) -> dict:
    """Raw x errors (px) of `estimators` on shared trials of one cell (for PDFs, Fig. 3b/c).

    Returns ``{label: ndarray (n_trials,)}`` (NaN where an estimator failed) and
    ``"_offset"``: the Chebyshev ROI offset of each trial.
    """
    cfg = StudyConfig(scenario=scenario, sigma_psf=[sigma_psf], n_photons=[n_photons], roi=[roi],
                      read_noise_e=[read_noise_e], estimators=estimators, n_trials=n_trials,
                      block_size=n_trials, seed=seed, search_radius=search_radius)
    rng = _eng.block_rng(cfg.seed, (sigma_psf, float(n_photons), float(read_noise_e)), 0)
    img, u, v, dx, dy = _eng.render_block(scenario, cfg.sigma_psf[0], cfg.n_photons[0], cfg.read_noise_e[0],
                                           roi, cfg.search_radius, n_trials, rng)
    rois = _eng.extract_rois(img, dx, dy, roi)
    out = {}
    cell = {"sigma_psf": cfg.sigma_psf[0], "n_photons": cfg.n_photons[0], "roi": roi,
            "read_noise_e": cfg.read_noise_e[0]}
    for spec in cfg.estimators:
        est, reason = _eng.build_estimator(spec.name, spec.settings, cell)
        if est is None:
            raise StudyError(f"estimator {spec.label!r} refuses this cell: {reason}")
        out[spec.label] = np.asarray(est(rois))[:, 0] - (u - dx)
    out["_offset"] = np.maximum(np.abs(dx), np.abs(dy))
    return out
