"""The results table of a study: task statistics summed over blocks, with the theory and CRLB beside them.

Per cell (estimator, roi, sigma_psf, Np, s_eta, streak length L) the table has the RMS x error
and the normalised error sigma_n,x = sigma_x / sigma_psf (paper Sec. 5.1) with
their Monte Carlo standard errors, the bias, the fractions of wrong-ROI
offsets, the analytic error (:func:`startrack.theory.centroid_error`, for the
estimators of :data:`THEORY_CORRECTION`, static spots only) and the
Cramer-Rao bound on x (:func:`startrack.theory.crlb` for static spots,
:func:`startrack.theory.smeared_crlb` for L > 0).
"""

from __future__ import annotations

__all__ = ["COLUMNS", "THEORY_CORRECTION", "aggregate", "result_problem"]

import math

import numpy as np

from startrack.errors import StudyError
from startrack.study.config import StudyConfig, task_id
from startrack.study.engine import smear_vector_of, task_smear_length
from startrack.table import Table
from startrack.theory import centroid_error, crlb, smeared_crlb

#: estimators for which theory.centroid_error applies, and its `correction`
THEORY_CORRECTION = {"cog": "none", "cog_lut": "full", "cog_linear": "linear"}


def aggregate(cfg: StudyConfig, tasks, done, refused) -> Table:
    """Sum task statistics over blocks (in block order) into the results table.

    Parameters
    ----------
    cfg : StudyConfig
    tasks : list of dict
        All tasks of the study (:meth:`StudyConfig.tasks`).
    done : dict
        ``{task_id: result}`` of the finished tasks (:func:`startrack.study.engine.run_task`);
        missing tasks are left out of the sums.
    refused : dict
        ``{(label, roi, sigma, Np, rn, L): reason}`` of cells an estimator refuses
        (:func:`startrack.study.engine.check_estimators`).

    Returns
    -------
    Table
        Columns :data:`COLUMNS`, rows sorted by read noise, Np, streak
        length smear_px, estimator, roi and sigma_psf; rms_x_se is the delta-method Monte Carlo standard
        error sqrt(var(e^2)/N) / (2 rms).
    """
    cfgd = cfg.to_dict()
    groups = {}
    for t in tasks:  # tasks() lists blocks in order within each group
        key = (t["sigma_psf"], t["n_photons"], t["read_noise_e"], task_smear_length(cfgd, t))
        groups.setdefault(key, []).append(t)
    crlb_cache = {}
    rows = {c: [] for c in COLUMNS}
    for (s, nph, rn, length), ts in groups.items():
        res = [done.get(task_id(t)) for t in ts]
        res = [r for r in res if r is not None]
        n_total = sum(t["n"] for t in ts if task_id(t) in done)
        off = np.zeros(4, dtype=np.int64)
        for r in res:
            off += np.asarray(r["offsets"], dtype=np.int64)
        n_off = int(off.sum())
        if (s, nph, rn, length) not in crlb_cache:
            crlb_cache[(s, nph, rn, length)] = _crlb(nph, s, rn, smear_vector_of(cfgd, length))
        bound = crlb_cache[(s, nph, rn, length)]
        for k in cfg.roi:
            for spec in cfg.estimators:
                key = f"{spec.label}|{k}"
                n_ok = n_failed = 0
                s1 = s2 = s4 = 0.0
                reason = refused.get((spec.label, k, s, nph, rn, length), "")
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
                th = _theory_error(spec.name, nph, s, k, rn) if length == 0 else float("nan")
                rows["scenario"].append(cfg.scenario)
                rows["estimator"].append(spec.label)
                rows["name"].append(spec.name)
                rows["roi"].append(k)
                rows["sigma_psf"].append(s)
                rows["n_photons"].append(nph)
                rows["read_noise_e"].append(rn)
                rows["smear_px"].append(length)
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
                rows["crlb"].append(bound)
                rows["crlb_n"].append(bound / s)
                rows["reason"].append(reason.replace("\n", " "))
    table = Table(rows, meta={"config": cfg.to_dict()})
    if len(table):
        lab_order = {e.label: i for i, e in enumerate(cfg.estimators)}
        est_idx = np.array([lab_order[x] for x in table["estimator"]])
        order = np.lexsort((table["sigma_psf"], table["roi"], est_idx, table["smear_px"], table["n_photons"],
                            table["read_noise_e"]))
        table = table[order]
    return table


def _is_count(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def result_problem(cfg: StudyConfig, task: dict, res) -> str:
    """What is wrong with a task result read back from ``tasks.jsonl`` ("" when it can be summed).

    A result (:func:`startrack.study.engine.run_task`) is a dict with
    ``offsets`` (4 counts summing to at most the task's trial count) and
    ``cells``: one entry per ``"label|roi"`` of `cfg`, either ``{"reason",
    "n_failed"}`` (refused) or ``{"n_ok", "n_failed", "s1", "s2", "s4"}`` with
    ``n_ok + n_failed`` equal to the task's trial count and s2, s4 >= 0.

    Parameters
    ----------
    cfg : StudyConfig
    task : dict
        The task of :meth:`StudyConfig.tasks` the result claims to be.
    res : object
        The decoded ``result`` of the journal line.

    Returns
    -------
    str
        A short description of the first problem found, or "".
    """
    if not isinstance(res, dict):
        return f"result is a {type(res).__name__}, not an object"
    off = res.get("offsets")
    n = task["n"]
    if not (isinstance(off, list) and len(off) == 4 and all(_is_count(x) for x in off) and sum(off) <= n):
        return f"`offsets` is not 4 counts summing to at most {n}"
    cells = res.get("cells")
    if not isinstance(cells, dict):
        return "`cells` is missing or not an object"
    want = {f"{spec.label}|{k}" for k in cfg.roi for spec in cfg.estimators}
    if set(cells) != want:
        extra, missing = sorted(set(cells) - want), sorted(want - set(cells))
        return f"`cells` does not match the estimators and ROI sizes (missing {missing[:3]}, unknown {extra[:3]})"
    for key, c in cells.items():
        if not isinstance(c, dict):
            return f"cell {key!r} is not an object"
        if "reason" in c:
            if not (isinstance(c["reason"], str) and c.get("n_failed") == n and _is_count(c.get("n_failed"))):
                return f"refused cell {key!r} lacks a text `reason` or `n_failed` = {n}"
            continue
        if not all(_is_count(c.get(q)) for q in ("n_ok", "n_failed")) or c["n_ok"] + c["n_failed"] != n:
            return f"cell {key!r}: `n_ok` + `n_failed` are not counts summing to {n}"
        if not all(_is_number(c.get(q)) for q in ("s1", "s2", "s4")) or not (c["s2"] >= 0 and c["s4"] >= 0):
            return f"cell {key!r}: power sums `s1`, `s2`, `s4` missing or not numbers (s2, s4 >= 0)"
    return ""


#: columns of the results table, in order (see :func:`startrack.study.run_study`)
COLUMNS = [
    "scenario", "estimator", "name", "roi", "sigma_psf", "n_photons", "read_noise_e", "smear_px", "n_trials",
    "n_failed",
    "rms_x", "rms_x_se", "sigma_n", "sigma_n_se", "bias_x", "bias_x_se",
    "frac_offset_1", "frac_offset_2", "frac_offset_gt2",
    "theory_error", "theory_sigma_n", "crlb", "crlb_n", "reason",
]


def _crlb(nph, s, rn, smear=(0.0, 0.0)) -> float:
    """The phase-averaged Cramer-Rao bound on x of the cell, px.

    Static spots (`smear` (0, 0)): :func:`startrack.theory.crlb`. A streak
    (dx, dy) px at angle a from +x: sqrt(cos^2 a B_along^2 + sin^2 a
    B_across^2) of :func:`startrack.theory.smeared_crlb` (exact at a = 0 and
    90 deg; at other angles it leaves out the along-across covariance of
    the bound).
    """
    if smear[0] == 0 and smear[1] == 0:
        return float(np.asarray(crlb(nph, s, rn, average=True)).ravel()[0])
    along, across = np.asarray(smeared_crlb(nph, s, rn, smear), dtype=float).ravel()[:2]
    length = math.hypot(smear[0], smear[1])
    c, sn = smear[0] / length, smear[1] / length
    return float(math.sqrt(c * c * along * along + sn * sn * across * across))


def _theory_error(name, nph, s, k, rn) -> float:
    """The analytic CoG error of the cell (Eqs. 38, 40, 43), px; NaN for other estimators."""
    corr = THEORY_CORRECTION.get(name)
    if corr is None:
        return float("nan")
    try:
        return float(np.asarray(centroid_error(nph, s, k, rn, correction=corr)).ravel()[0])
    except (StudyError, ValueError):  # e.g. the full correction below its invertible range
        return float("nan")
