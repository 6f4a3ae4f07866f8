"""A :class:`~startrack.sequence.Tracker` over a sequence, per-frame errors against the true trajectory, summary.

Errors of a solved frame against the truth (``trajectory.csv``): the small
rotation ``e = log(R_est R_true^T)`` in the body frame;

- ``err_cross_arcsec`` = sqrt(e_x^2 + e_y^2): the boresight pointing error
  (compare with ``sigma_cross_arcsec`` = sqrt(P_xx + P_yy));
- ``err_roll_arcsec`` = e_z, signed (compare with ``sigma_roll_arcsec``);
- ``nees`` = e^T P^-1 e, the normalised estimation error squared: chi-square
  with 3 degrees of freedom (mean 3) when the covariance P is honest;
- ``err_rate_deg_s`` = |omega_est - omega_true|, deg/s.
"""

from __future__ import annotations

__all__ = ["track_sequence", "attitude_errors", "summarise", "FALSE_ATTITUDE_ARCSEC"]

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from startrack.errors import ParameterError, StartrackError
from startrack.io import read_frame
from startrack.units import RAD_PER_ARCSEC

#: a solved frame whose boresight is further than this from the truth is a false attitude, arcsec
FALSE_ATTITUDE_ARCSEC = 60.0


def attitude_errors(R_est, P, R_true) -> dict:
    """``err_cross_arcsec``, ``err_roll_arcsec`` and ``nees`` of one attitude with covariance `P` (rad^2)."""
    e = Rotation.from_matrix(np.asarray(R_est) @ np.asarray(R_true).T).as_rotvec()
    try:
        nees = float(e @ np.linalg.solve(P, e))
    except np.linalg.LinAlgError:
        nees = float("nan")
    return {"err_cross_arcsec": float(np.hypot(e[0], e[1]) / RAD_PER_ARCSEC),
            "err_roll_arcsec": float(e[2] / RAD_PER_ARCSEC), "nees": nees}


def track_sequence(tracker, sequence, *, rate_hints=None, progress: bool = False):
    """Run `tracker` over `sequence` frame by frame; per-frame records and, with the truth, errors.

    Parameters
    ----------
    tracker : Tracker
    sequence : Sequence
        From :func:`startrack.sequence.read_sequence`.
    rate_hints : array_like (n, 3), optional
        A gyro's body rate per frame, deg/s (rows may be NaN).
    progress : bool
        A tqdm progress bar.

    Returns
    -------
    records : list of dict
        Per frame: ``frame``, ``file``, ``t_s``, ``mode``, ``solved``, ``reason``,
        ``ra_deg``, ``dec_deg``, ``roll_deg``, ``q``, ``rate_deg_s``,
        ``rate_sigma_deg_s``, ``sigma_cross_arcsec``, ``sigma_roll_arcsec``,
        ``n_stars``, ``time_ms`` and the rest of :meth:`TrackResult.to_dict`;
        with the truth also ``err_cross_arcsec``, ``err_roll_arcsec``,
        ``err_rate_deg_s`` and ``nees`` (NaN where not solved).
    summary : dict
        :func:`summarise` of the records.
    """
    n = len(sequence)
    if rate_hints is not None:
        rate_hints = np.asarray(rate_hints, dtype=float)
        if rate_hints.shape != (n, 3):
            raise ParameterError(f"`rate_hints` must have shape ({n}, 3), got {rate_hints.shape}")
    truth = sequence.truth
    if truth is not None:
        tq = np.column_stack([truth["qx"], truth["qy"], truth["qz"], truth["qw"]]).astype(float)
        tw = np.column_stack([truth["wx_deg_s"], truth["wy_deg_s"], truth["wz_deg_s"]]).astype(float)
        tf = {int(f): i for i, f in enumerate(truth["frame"])}
    it = range(n)
    if progress:
        it = tqdm(it, desc="frames", unit="frame")
    records = []
    for k in it:
        path = sequence.paths[k]
        hint = None if rate_hints is None else rate_hints[k]
        try:  # read here, so that time_ms is the tracker's own time; a failure is reported by the step
            frame = read_frame(path)
        except (StartrackError, OSError, ValueError):
            frame = path
        r = tracker.step(frame, sequence.t_s[k], rate_hint=hint)
        rec = {"frame": k, "file": path.name, **r.to_dict()}
        if truth is not None:
            rec.update(err_cross_arcsec=float("nan"), err_roll_arcsec=float("nan"), nees=float("nan"),
                       err_rate_deg_s=float("nan"))
            i = tf.get(k)
            if i is not None and r.solved:
                rec.update(attitude_errors(r.rotation, r.covariance, Rotation.from_quat(tq[i]).as_matrix()))
                if np.all(np.isfinite(r.rate_deg_s)):
                    rec["err_rate_deg_s"] = float(np.linalg.norm(r.rate_deg_s - tw[i]))
        records.append(rec)
    return records, summarise(records)


def _rms(v):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v ** 2))) if len(v) else float("nan")


def _median(v):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else float("nan")


def summarise(records, *, skip_rate_frames: int = 10) -> dict:
    """Summary of per-frame records: solved and tracked fractions, RMS errors, NEES, times.

    ``rms_rate_deg_s`` leaves out the first `skip_rate_frames` solved frames
    of each lock (the rate fit's window filling up).
    """
    n = len(records)
    solved = np.array([r["solved"] for r in records], dtype=bool)
    tracking = np.array([r["mode"] == "tracking" and r["solved"] for r in records], dtype=bool)
    out = {"n_frames": n, "n_solved": int(solved.sum()), "fraction_solved": float(solved.mean()) if n else 0.0,
           "fraction_tracked": float(tracking.mean()) if n else 0.0,
           "median_time_ms_tracking": _median([r["time_ms"] for r, t in zip(records, tracking) if t]),
           "median_time_ms_lost_in_space": _median([r["time_ms"] for r, t, s in zip(records, tracking, solved)
                                                    if s and not t]),
           "mean_sigma_cross_arcsec": _rms([r["sigma_cross_arcsec"] for r in records]),
           "mean_sigma_roll_arcsec": _rms([r["sigma_roll_arcsec"] for r in records])}
    if n and "err_cross_arcsec" in records[0]:
        ec = np.array([r["err_cross_arcsec"] for r in records], dtype=float)
        out["rms_cross_arcsec"] = _rms(ec)
        out["rms_roll_arcsec"] = _rms([r["err_roll_arcsec"] for r in records])
        nees = np.array([r["nees"] for r in records], dtype=float)
        out["mean_nees"] = float(np.nanmean(nees)) if np.isfinite(nees).any() else float("nan")
        out["n_false_attitudes"] = int(np.count_nonzero(ec > FALSE_ATTITUDE_ARCSEC))
        lock = 0
        late = []
        for r in records:
            lock = lock + 1 if r["solved"] and r["rate_source"] == "fit" else 0
            if lock > skip_rate_frames:
                late.append(r["err_rate_deg_s"])
        out["rms_rate_deg_s"] = _rms(late)
        out["rate_after_frames"] = int(skip_rate_frames)
    return out
