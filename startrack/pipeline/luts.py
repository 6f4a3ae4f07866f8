"""LUTs from frames: gather raw estimator offsets from frames and build measured or blind LUTs."""

from __future__ import annotations

__all__ = ["frame_offsets", "pooled_offsets", "measured_lut_from_frames", "blind_lut_from_frames"]

from pathlib import Path

import numpy as np

from startrack.errors import ParameterError
from startrack.flags import EXCLUDE_CALIBRATION
from startrack.io import read_frame, read_truth
from startrack.lut import Lut, blind_lut, measured_lut, uniformity_chi2
from startrack.pipeline.process import process_frame


def frame_offsets(frame, *, estimator: str = "cog", roi: int = 3, sigma_psf=None, truth=None, **process_kwargs) -> dict:
    """Raw ROI-relative estimator offsets of the stars of one frame (for measured and blind LUTs).

    Runs :func:`startrack.pipeline.process_frame` with the raw estimator and
    no LUT, and returns the offsets of each star's estimate from its ROI
    centre pixel.

    Parameters
    ----------
    frame : ndarray (H, W)
        The frame (ADU; as process_frame takes it).
    estimator : str
        Raw estimator (the one the LUT will correct).
    roi : int
        ROI size k.
    sigma_psf : float, optional
        Passed to process_frame (detection and estimator settings).
    truth : Table, optional
        The frame's truth table (x, y columns); with it the true offsets from
        the same ROI centre pixel are returned for matched stars.
    **process_kwargs
        Further keywords of process_frame (background, threshold, ...).

    Returns
    -------
    dict
        ``measured`` (n, 2) (x, y) offsets in pixels, ``true`` (n, 2) or None,
        ``centre`` (n, 2) ROI centre pixels, ``flags`` (n,), ``table`` (the
        star table).
    """
    kw = dict(process_kwargs)
    if sigma_psf is not None:
        kw["sigma_psf"] = sigma_psf
    table = process_frame(frame, estimator=estimator, roi=roi, truth=truth, lut=None, **kw)
    cx, cy = np.asarray(table["roi_x"], float), np.asarray(table["roi_y"], float)
    meas = np.stack([np.asarray(table["x"], float) - cx, np.asarray(table["y"], float) - cy], axis=1)
    true = None
    if truth is not None:  # unmatched stars have NaN truth columns
        true = np.stack([np.asarray(table["truth_x"], float) - cx, np.asarray(table["truth_y"], float) - cy], axis=1)
    flags = np.asarray(table["flags"])
    return {"measured": meas, "true": true, "centre": np.stack([cx, cy], axis=1), "flags": flags, "table": table}


def _frames_bar(items, progress: bool, desc: str):
    """`items`, wrapped in a tqdm progress bar (on stderr) when `progress` is true."""
    if not progress:
        return items
    from tqdm.auto import tqdm

    return tqdm(items, desc=desc, unit="frame", leave=False)


def pooled_offsets(frames, truths=None, *, exclude_flags=None, progress: bool = False, **kwargs) -> dict:
    """:func:`frame_offsets` of several frames, the usable stars of all frames pooled into one sample.

    Parameters
    ----------
    frames : iterable of ndarray
    truths : iterable of Table, optional
        One truth table per frame.
    exclude_flags : int, optional
        Stars with any of these flag bits are left out (default
        :data:`startrack.flags.EXCLUDE_CALIBRATION`: edge, saturated, masked,
        blended, hot-pixel and the unusable bits); with truth, so are stars
        without a finite true offset.
    progress : bool
        Show a progress bar over the frames (tqdm, on stderr; default off).
    **kwargs
        Passed to :func:`frame_offsets`.

    Returns
    -------
    dict
        ``measured`` (n, 2), ``true`` (n, 2) or None, ``n_frames``, ``n_excluded``.
    """
    if exclude_flags is None:
        exclude_flags = int(EXCLUDE_CALIBRATION)
    frames = list(frames)
    truths = [None] * len(frames) if truths is None else list(truths)
    if len(truths) != len(frames):
        raise ParameterError(
            f"`truths` must have one table per frame: {len(frames)} frames, {len(truths)} truth tables"
        )
    meas, true, n_ex = [], [], 0
    pairs = _frames_bar(list(zip(frames, truths)), progress, "frames")
    for frame, truth in pairs:  # per frame: each frame is processed on its own
        r = frame_offsets(frame, truth=truth, **kwargs)
        ok = (np.asarray(r["flags"], dtype=np.int64) & int(exclude_flags)) == 0
        if r["true"] is not None:
            ok &= np.all(np.isfinite(r["true"]), axis=1)
        n_ex += int((~ok).sum())
        meas.append(r["measured"][ok])
        if r["true"] is not None:
            true.append(r["true"][ok])
    out_true = np.concatenate(true) if true and all(t is not None for t in truths) else None
    return {
        "measured": np.concatenate(meas) if meas else np.zeros((0, 2)),
        "true": out_true,
        "n_frames": len(frames),
        "n_excluded": n_ex,
    }


def _read_frames(frames):
    out = []
    for f in frames:  # per file: reading is inherently per item
        out.append(read_frame(f) if isinstance(f, (str, Path)) else f)
    return out


def _read_truths(truths):
    if truths is None:
        return None
    return [read_truth(t) if isinstance(t, (str, Path)) else t for t in truths]


def measured_lut_from_frames(
    frames, truths, *, estimator: str = "cog", roi: int = 3, sigma_psf=None, process=None, progress: bool = False,
    **lut_kwargs
) -> Lut:
    """A measured LUT from frames with truth tables (rendered frames, a lab scan).

    Parameters
    ----------
    frames : iterable of ndarray or path
    truths : iterable of Table or path (CSV with x, y)
        One truth table per frame.
    estimator, roi, sigma_psf
        The raw estimator, ROI size and PSF radius given to
        :func:`startrack.pipeline.process_frame`.
    process : dict, optional
        More keywords of process_frame (threshold, background ...).
    progress : bool
        Show a progress bar over the frames (tqdm, on stderr; default off).
    **lut_kwargs
        Keywords of :func:`startrack.lut.measured_lut` (bins, true_range, smoothing ...).

    Returns
    -------
    Lut
        ``meta`` also records ``n_frames`` and ``n_excluded`` (flagged stars
        left out).
    """
    frames = _read_frames(frames)
    truths = _read_truths(truths)
    if truths is None:
        raise ParameterError("`truths` is required for a measured LUT (use blind_lut_from_frames without truth)")
    got = pooled_offsets(frames, truths, estimator=estimator, roi=roi, sigma_psf=sigma_psf, progress=progress,
                         **(process or {}))
    lut = measured_lut(got["measured"], got["true"], estimator=estimator, roi=roi, **lut_kwargs)
    lut.meta.update(n_frames=got["n_frames"], n_excluded=got["n_excluded"])
    return lut


def blind_lut_from_frames(
    frames, *, estimator: str = "cog", roi: int = 3, sigma_psf=None, process=None, min_snr=None,
    progress: bool = False, **lut_kwargs
):
    """A blind LUT from star frames without truth, with its phase-flatness check.

    Parameters
    ----------
    frames : iterable of ndarray or path
    estimator, roi, sigma_psf, process
        As in :func:`measured_lut_from_frames`.
    min_snr : float, optional
        Use only stars with ``snr`` (paper Eq. 29) at least this: faint stars
        broaden the measured distribution (their noise is convolved into it).
    progress : bool
        Show a progress bar over the frames (tqdm, on stderr; default off).
    **lut_kwargs
        Keywords of :func:`startrack.lut.blind_lut`.

    Returns
    -------
    (Lut, dict)
        The LUT and a report: ``before`` and ``after`` flatness
        (:func:`startrack.lut.uniformity_chi2` of the raw and corrected offsets of the same
        stars, in-sample), and with two or more frames ``after_held_out``:
        each frame corrected with the LUT made from the other frames, pooled
        (an honest check: in-sample, a blind LUT is flat by construction).
        ``offsets`` holds the raw offsets per frame.
    """
    frames = _read_frames(frames)
    per_frame = []
    exclude = int(EXCLUDE_CALIBRATION)
    for fr in _frames_bar(frames, progress, "frames"):  # per frame
        r = frame_offsets(fr, estimator=estimator, roi=roi, sigma_psf=sigma_psf, **(process or {}))
        ok = (np.asarray(r["flags"], dtype=np.int64) & exclude) == 0
        if min_snr is not None and "snr" in r["table"]:
            ok &= np.asarray(r["table"]["snr"], dtype=float) >= float(min_snr)
        per_frame.append(r["measured"][ok])
    allz = np.concatenate(per_frame) if per_frame else np.zeros((0, 2))
    lut = blind_lut(allz, estimator=estimator, roi=roi, **lut_kwargs)
    lut.meta.update(n_frames=len(frames), min_snr=min_snr)
    report = {
        "n_stars": int(allz.shape[0]),
        "before": uniformity_chi2(allz),
        "after": uniformity_chi2(lut.apply(allz)),
        "offsets": per_frame,
    }
    if len(per_frame) >= 2:
        held = []
        kw = dict(lut_kwargs)
        kw.setdefault("bootstrap", 0)
        kw.setdefault("min_samples", 50)
        for i in range(len(per_frame)):  # leave one frame out: one LUT per frame
            rest = np.concatenate([z for j, z in enumerate(per_frame) if j != i])
            held.append(blind_lut(rest, estimator=estimator, roi=roi, **kw).apply(per_frame[i]))
        report["after_held_out"] = uniformity_chi2(np.concatenate(held))
        report["held_out_offsets"] = held
    return lut, report
