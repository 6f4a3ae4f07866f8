"""Monte Carlo trials and per-task statistics: rendering, ROI cuts, estimators, one task.

A *task* is one block of trials of one *cell group* (sigma_psf, n_photons,
read_noise_e). The block is rendered once and its ROIs are shared by every
estimator and every ROI size of the study, so that estimators are compared on
identical data (common random numbers). A task returns sufficient statistics
(counts and power sums of the x errors) rather than raw errors; summing them
over blocks in block order gives results that do not depend on where or in
which order the blocks ran.
"""

from __future__ import annotations

__all__ = [
    "CELL_NAMES",
    "eval_setting",
    "resolve_settings",
    "build_estimator",
    "check_estimators",
    "cell_words",
    "block_rng",
    "render_block",
    "extract_rois",
    "offset_counts",
    "error_stats",
    "run_task",
    "run_frame_task",
    "smear_vector_of",
    "task_smear_length",
]

import ast
import hashlib
import math
import operator

import numpy as np

from startrack.detector import Detector
from startrack.errors import StartrackError, StudyError
from startrack.pipeline import process_frame
from startrack.psf import PixelGaussian
from startrack.registry import CENTROIDERS, get_centroider, offer_settings
from startrack.rendering import random_stars, render
from startrack.theory import smeared_spot

#: Names a settings expression may use (values of the cell; smear_dx, smear_dy: the streak vector, px).
CELL_NAMES = ("sigma_psf", "n_photons", "roi", "read_noise_e", "smear_dx", "smear_dy")

_OPS = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
    ast.USub: operator.neg,
    ast.UAdd: operator.pos,
}
_FUNCS = {"sqrt": math.sqrt, "log": math.log, "exp": math.exp}


def eval_setting(expr: str, cell: dict):
    """Evaluate a settings expression such as ``"=sqrt(2)*sigma_psf"``.

    Only numbers, the cell names (:data:`CELL_NAMES`), + - * / ** and
    sqrt/log/exp are allowed; anything else raises StudyError.
    """
    src = expr[1:] if expr.startswith("=") else expr

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return node.value
        if isinstance(node, ast.Name) and node.id in cell:
            return cell[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in _FUNCS
            and len(node.args) == 1
            and not node.keywords
        ):
            return _FUNCS[node.func.id](ev(node.args[0]))
        raise StudyError(
            f"settings expression {expr!r} may use only numbers, {', '.join(CELL_NAMES)}, "
            "+ - * / ** and sqrt/log/exp"
        )

    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError:
        raise StudyError(f"settings expression {expr!r} is not a valid expression") from None
    return ev(tree)


def resolve_settings(name: str, settings: dict, cell: dict) -> dict:
    """The estimator's settings for one cell.

    String values starting with ``=`` are expressions of the cell
    (:func:`eval_setting`), and so are such strings inside a list value
    (e.g. ``["=smear_dx", "=smear_dy"]``). Settings the estimator's factory
    accepts among ``sigma_psf``, ``roi`` and ``read_noise_e`` (:func:`startrack.registry.offer_settings`)
    are filled in from the cell when the user did not give them (the estimator
    is told the true PSF radius, ROI size and read noise of the cell, as in the
    paper).
    """
    def value(v):
        return eval_setting(v, cell) if isinstance(v, str) and v.startswith("=") else v

    out = {}
    for k, v in settings.items():
        out[k] = [value(x) for x in v] if isinstance(v, (list, tuple)) else value(v)
    known = {k: cell[k] for k in ("sigma_psf", "roi", "read_noise_e") if k not in out}
    out.update(offer_settings(name, known))
    return out


def build_estimator(name: str, settings: dict, cell: dict):
    """Return ``(estimator, None)`` or ``(None, reason)`` when the estimator refuses the cell.

    Raises StudyError for a bad settings expression.
    """
    try:
        s = resolve_settings(name, settings, cell)
        return get_centroider(name, **s), None
    except StudyError:
        raise
    except (StartrackError, ValueError, TypeError) as exc:
        return None, f"{type(exc).__name__}: {exc}"


def check_estimators(cfg) -> dict:
    """Build every estimator of a study for every cell once; return {(label, roi, sigma, Np, rn, L): reason}.

    `cfg` is a :class:`~startrack.study.StudyConfig`. Raises StudyError for an
    unknown name or for settings refused by every cell.
    """
    refused = {}
    for spec in cfg.estimators:
        if spec.name not in CENTROIDERS:
            try:
                get_centroider(spec.name)  # loads entry points; raises with the list of known names
            except Exception as exc:
                raise StudyError(f"estimator {spec.label!r}: {exc}") from None
        reasons = []
        n_cells = 0
        cfgd = cfg.to_dict()
        for rn in cfg.read_noise_e:
            for nph in cfg.n_photons:
                for length in cfg.smear_px:
                    sdx, sdy = smear_vector_of(cfgd, length)
                    for k in cfg.roi:
                        for s in cfg.sigma_psf:
                            n_cells += 1
                            cell = {"sigma_psf": s, "n_photons": nph, "roi": k, "read_noise_e": rn,
                                    "smear_dx": sdx, "smear_dy": sdy}
                            est, reason = build_estimator(spec.name, spec.settings, cell)
                            if est is None:
                                refused[(spec.label, k, s, nph, rn, length)] = reason
                                reasons.append(reason)
        if len(reasons) == n_cells:
            raise StudyError(
                f"estimator {spec.label!r} refuses its settings {spec.settings} in every cell: {reasons[0]}")
    return refused


def cell_words(*values) -> list:
    """Stable 32-bit words from a cell key (independent of grid position and platform)."""
    text = "|".join(repr(float(v)) if not isinstance(v, str) else v for v in values)
    h = hashlib.sha256(text.encode()).digest()
    return [int.from_bytes(h[i : i + 4], "little") for i in range(0, 16, 4)]


def block_rng(seed: int, group: tuple, block: int) -> np.random.Generator:
    """Generator of one block: SeedSequence(seed) spawned by the cell key, then the block index.

    Equivalent to ``SeedSequence(seed, spawn_key=cell_words(...)).spawn(n)[block]``.
    """
    ss = np.random.SeedSequence(seed, spawn_key=tuple(cell_words(*group)) + (int(block),))
    return np.random.default_rng(ss)


def smear_vector_of(cfg: dict, length) -> tuple:
    """The streak vector (dx, dy) px of a streak `length` px at the angle of a canonical configuration.

    `cfg` is :meth:`StudyConfig.to_dict` (``smear_angle_deg``, default 0);
    (0, 0) for a length of 0.
    """
    length = float(length)
    a = math.radians(float(cfg.get("smear_angle_deg", 0.0)))
    return (length * math.cos(a), length * math.sin(a)) if length > 0 else (0.0, 0.0)


def task_smear_length(cfg: dict, task: dict) -> float:
    """The streak length L px of a task: its ``smear_px``, else the configuration's single length (0 if none)."""
    if "smear_px" in task:
        return float(task["smear_px"])
    v = cfg.get("smear_px", 0.0)
    if np.ndim(v) == 0:
        return float(v)
    raise StudyError(f"task {task!r} has no `smear_px` and the study sweeps the lengths {list(v)}; give its length")


def render_block(scenario: str, sigma_psf: float, n_photons: float, read_noise_e: float,
                 kmax: int, search_radius: int, n: int, rng, smear_px=None):
    """Render `n` noisy patches and, for acquisition, find the maximum pixel.

    Parameters
    ----------
    scenario : {"tracking", "acquisition"}
        tracking: centre (u, v) uniform in [-1/2, 1/2] about the patch centre
        pixel, no search (offsets 0). acquisition: the same centre within its
        pixel, then the maximum of the noisy patch is searched within
        +-`search_radius` px of the true pixel, and ROIs are centred on it.
    sigma_psf, n_photons, read_noise_e : float
        PSF radius (px), total photo-electrons Np, pixel noise s_eta (e-).
    kmax : int
        Largest ROI size; the patch is ``kmax + 2 m`` px wide (m the search radius).
    smear_px : (float, float), optional
        Streak vector (dx, dy) px: the patches hold the smeared spot
        (:func:`startrack.theory.smeared_spot`) whose mid-exposure position
        is (u, v). None or (0, 0): the static spot (the same random numbers
        are drawn either way).

    Returns
    -------
    img : ndarray (n, P, P)
        Poisson(I_ij) + N(0, s_eta^2), no background (the paper's noise model,
        ``docs/paper_notes.md``, "Conventions"), float64.
    u, v : ndarray (n,)
        True centre relative to the patch centre pixel, px.
    dx, dy : ndarray of int (n,)
        Offset of the chosen ROI centre pixel from the true pixel.
    """
    m = int(search_radius) if scenario == "acquisition" else 0
    p = kmax + 2 * m
    u = rng.uniform(-0.5, 0.5, n)
    v = rng.uniform(-0.5, 0.5, n)
    if smear_px is not None and (smear_px[0] != 0 or smear_px[1] != 0):
        lam = n_photons * smeared_spot(u, v, smear_px, p, sigma_psf, deriv=False)
    else:
        psf = PixelGaussian(sigma_psf)
        fx = psf.profile_1d(u, p)
        fy = psf.profile_1d(v, p)
        lam = n_photons * (fy[:, :, None] * fx[:, None, :])
    img = rng.poisson(lam).astype(np.float64)
    if read_noise_e > 0:
        img += read_noise_e * rng.standard_normal(lam.shape)
    c = p // 2
    if m > 0:
        w = 2 * m + 1
        win = img[:, c - m : c + m + 1, c - m : c + m + 1].reshape(n, w * w)
        am = np.argmax(win, axis=1)
        dy = am // w - m
        dx = am % w - m
    else:
        dx = np.zeros(n, dtype=np.int64)
        dy = np.zeros(n, dtype=np.int64)
    return img, u, v, dx, dy


def extract_rois(img, dx, dy, k: int):
    """ROIs of size k centred on patch pixel (c + dy, c + dx), shape (n, k, k)."""
    n, p, _ = img.shape
    c = p // 2
    h = k // 2
    off = np.arange(-h, h + 1)
    rows = (c + dy)[:, None] + off[None, :]
    cols = (c + dx)[:, None] + off[None, :]
    idx = np.arange(n)[:, None, None]
    return img[idx, rows[:, :, None], cols[:, None, :]]


def offset_counts(dx, dy) -> list:
    """Counts of ROI offsets (Chebyshev distance) of 0, 1, 2 and > 2 px."""
    d = np.maximum(np.abs(dx), np.abs(dy))
    return [int(np.sum(d == 0)), int(np.sum(d == 1)), int(np.sum(d == 2)), int(np.sum(d > 2))]


def error_stats(ex) -> dict:
    """Sufficient statistics of x errors: n_ok, n_failed and power sums (floats)."""
    ex = np.asarray(ex, dtype=float)
    ok = np.isfinite(ex)
    e = ex[ok]
    e2 = e * e
    return {
        "n_ok": int(ok.sum()),
        "n_failed": int((~ok).sum()),
        "s1": float(e.sum()),
        "s2": float(e2.sum()),
        "s4": float((e2 * e2).sum()),
    }


def run_task(cfg: dict, task: dict) -> dict:
    """Run one task (one block of one cell group); plain dicts in and out (picklable).

    `cfg` is the study's canonical configuration (:meth:`StudyConfig.to_dict`),
    `task` has ``sigma_psf, n_photons, read_noise_e, smear_px, block, n``
    (smear_px the streak length, px; the random stream of the block does not
    depend on it).
    """
    if cfg["scenario"] == "frame":
        return run_frame_task(cfg, task)
    sigma, n_ph, rn = task["sigma_psf"], task["n_photons"], task["read_noise_e"]
    rng = block_rng(cfg["seed"], (sigma, n_ph, rn), task["block"])
    rois_sizes = cfg["roi"]
    kmax = max(rois_sizes)
    smear = smear_vector_of(cfg, task_smear_length(cfg, task))
    img, u, v, dx, dy = render_block(cfg["scenario"], sigma, n_ph, rn, kmax, cfg["search_radius"], task["n"], rng,
                                     smear_px=smear)
    tx = u - dx  # true (mid-exposure) centre relative to the chosen ROI centre pixel, px
    out = {"offsets": offset_counts(dx, dy), "cells": {}}
    for k in rois_sizes:
        rois = extract_rois(img, dx, dy, k)
        cell = {"sigma_psf": sigma, "n_photons": n_ph, "roi": k, "read_noise_e": rn,
                "smear_dx": smear[0], "smear_dy": smear[1]}
        for spec in cfg["estimators"]:
            est, reason = build_estimator(spec["name"], spec["settings"], cell)
            key = f"{spec['label']}|{k}"
            if est is None:
                out["cells"][key] = {"reason": reason, "n_failed": int(task["n"])}
                continue
            try:
                xy = np.asarray(est(rois))
            except StartrackError as exc:  # refused at call time: the cell becomes NaN
                out["cells"][key] = {"reason": f"{type(exc).__name__}: {exc}", "n_failed": int(task["n"])}
                continue
            out["cells"][key] = error_stats(xy[:, 0] - tx)
    return out


def run_frame_task(cfg: dict, task: dict) -> dict:
    """Frame-level task: render whole frames and run them through ``pipeline.process_frame``.

    The block's `n` stars of flux Np are spread over frames of
    ``cfg["frame_stars"]`` stars each (uniform positions, a margin and a minimum
    separation so that ROIs do not overlap), rendered with
    :func:`startrack.rendering.render` on a 16-bit :class:`~startrack.detector.Detector`
    (read noise s_eta, gain 1, an offset of 10 s_eta + 100 ADU so that no noise
    is clipped, no background), and processed by :func:`startrack.pipeline.process_frame`
    in acquisition mode (its own background estimate, detection, maximum
    search and ROI cut). A star not detected, or whose estimate failed,
    counts in ``n_failed``. Python loop over frames (each frame is a full
    pipeline run).
    """
    sigma, n_ph, rn = task["sigma_psf"], task["n_photons"], task["read_noise_e"]
    rng = block_rng(cfg["seed"], (sigma, n_ph, rn), task["block"])
    shape = tuple(cfg["frame_shape"])
    per = int(cfg["frame_stars"])
    n = int(task["n"])
    counts = [per] * (n // per) + ([n % per] if n % per else [])
    kmax = max(cfg["roi"])
    psf = PixelGaussian(sigma)
    det = Detector(shape, read_noise_e=rn, offset_adu=10 * rn + 100, bit_depth=16)
    acc = {}
    off = np.zeros(4, dtype=np.int64)
    for nst in counts:
        stars = random_stars(nst, shape, (n_ph, n_ph), rng, margin=kmax + 3, min_separation=2 * kmax + 2)
        frame, truth = render(stars, psf, det, rng)
        for k in cfg["roi"]:
            cell = {"sigma_psf": sigma, "n_photons": n_ph, "roi": k, "read_noise_e": rn, "smear_dx": 0.0,
                    "smear_dy": 0.0}
            for spec in cfg["estimators"]:
                key = f"{spec['label']}|{k}"
                est, reason = build_estimator(spec["name"], spec["settings"], cell)
                if est is None:
                    c = acc.setdefault(key, {"reason": reason, "n_failed": 0})
                    c["n_failed"] += nst
                    continue
                st = process_frame(frame, estimator=est, roi=k, sigma_psf=sigma, read_noise_e=rn, truth=truth,
                                   search_radius=cfg["search_radius"])
                tid = np.asarray(st["truth_id"])
                m = tid >= 0
                # one detection per true star: keep the first (brightest) match of each
                _, first = np.unique(tid[m], return_index=True)
                sel = np.flatnonzero(m)[first]
                s = error_stats(np.asarray(st["err_x"], float)[sel])
                s["n_failed"] += nst - len(sel)
                c = acc.setdefault(key, {"n_ok": 0, "n_failed": 0, "s1": 0.0, "s2": 0.0, "s4": 0.0})
                for q in ("n_ok", "n_failed", "s1", "s2", "s4"):
                    c[q] += s[q]
                if k == cfg["roi"][0] and spec is cfg["estimators"][0]:
                    d = np.asarray(st["roi_offset"])[sel]
                    off += [int(np.sum(d == 0)), int(np.sum(d == 1)), int(np.sum(d == 2)), int(np.sum(d > 2))]
    return {"offsets": off.tolist(), "cells": acc}
