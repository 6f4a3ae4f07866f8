"""Tracking: the attitude from an approximate one, by predict, match, fit, repeat.

Given an approximate attitude and camera, :func:`track` predicts the
catalogue stars on the frame, matches them to the detections within the
match radius, fits the attitude (and the focal length and k1 when enough
stars match, :func:`startrack.attitude.fit_camera`) and repeats with the
radius shrunk to a few times the residual RMS. Lost-in-space identification
(:func:`startrack.attitude.identify`) ends with it, passing a
:class:`SearchRecord` of its hypothesis search.
"""

from __future__ import annotations

__all__ = ["track", "SearchRecord"]

import dataclasses
import time

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_finite, check_frame_shape, check_nonnegative, check_positive
from startrack.attitude.camera_fit import check_attitude_camera, fit_camera
from startrack.attitude.matching import check_detections, match_stars, predict_stars
from startrack.attitude.reference import ReferenceStars, reference_stars
from startrack.attitude.result import SolveResult, not_solved, result_from_fit
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError
from startrack.sky.rotations import as_attitude_matrix


@dataclasses.dataclass(frozen=True)
class SearchRecord:
    """How the attitude given to :func:`track` was found, for its false-match probability and bookkeeping.

    Attributes
    ----------
    n_trials : int
        Hypotheses tested to find it (the Bonferroni factor of
        :func:`startrack.attitude.false_match_probability`); default 1.
    n_fixed : int
        Matches true by construction (a triangle hypothesis: 3); default 0.
    n_hypotheses : int
        Hypotheses tested, as reported in ``SolveResult.n_hypotheses``; default 0.
    t0 : float or None
        ``time.perf_counter()`` at the start of the search (``SolveResult.time_s``
        counts from it); default the start of :func:`track`.
    """

    n_trials: int = 1
    n_fixed: int = 0
    n_hypotheses: int = 0
    t0: float | None = None


def track(xy, shape, attitude, *, fov_deg=None, focal_length_px=None, k1=None, principal_point=None,
          lens: Camera | None = None, stars: ReferenceStars | None = None, mag_limit: float = 6.5, epoch=None,
          match_radius_px: float = 3.0, iterations: int = 4, fit_focal: bool = True, fit_distortion=None,
          min_focal: int = 5, min_distortion: int = 8, clip: float = 4.0, clip_floor_px: float = 0.5,
          min_matches: int = 6, false_alarm: float = 1e-6, fit_mask=None,
          search: SearchRecord | None = None, blend_px: float = 1.0) -> SolveResult:
    """Attitude from an approximate attitude: predict, match, fit, repeat.

    Parameters
    ----------
    xy : array_like of shape (n, 2)
        Detected (x, y), pixels (rows with NaN are ignored; indices refer to `xy`).
    shape : (int, int)
        Frame shape (H, W).
    attitude : ndarray (3, 3), quaternion or (ra_deg, dec_deg, roll_deg)
        Approximate attitude (see :func:`startrack.sky.rotations.as_attitude_matrix`).
    fov_deg, focal_length_px : float
        The camera: horizontal field of view (degrees) or focal length (px); one is required
        unless `lens` is given.
    k1 : float, optional
        Starting radial distortion (OpenCV k1); default 0.
    principal_point : (float, float), optional
        Default the frame centre.
    lens : Camera, optional
        A fixed camera (focal length, k1, principal point; square pixels and
        at most the radial term k1), e.g.
        ``calibrate_camera(...).lens``: it is used as is and only the attitude
        is fitted. Excludes `fov_deg`, `focal_length_px`, `k1` and
        `principal_point`.
    stars : ReferenceStars, optional
        Default :func:`reference_stars` (BSC, `mag_limit`, `epoch`).
    match_radius_px : float, optional
        Match radius of the first iteration, pixels; later iterations use
        min(this, max(1 px, 5 x the RMS residual)).
    iterations : int, optional
        Predict-match-fit rounds.
    fit_focal : bool, optional
        Fit the focal length when at least `min_focal` stars match.
    fit_distortion : bool or None, optional
        Fit k1; None (default) when at least `min_distortion` stars match.
    clip, clip_floor_px : float, optional
        Outlier rejection (see :func:`fit_camera`).
    min_matches : int, optional
        Fewest inlier matches for a solution.
    false_alarm : float, optional
        Largest accepted false-match probability.
    fit_mask : array_like of bool (n,), optional
        Detections allowed in the fit (e.g. not saturated); others can match
        but do not pull.
    search : SearchRecord, optional
        How `attitude` was found (hypotheses tested, matches true by
        construction, start time), set by :func:`identify`; default one
        hypothesis given by the caller.
    blend_px : float, optional
        Catalogue stars closer than this on the frame are matched as one star
        (a close double seen as one detection, :meth:`ReferenceStars.blend`),
        pixels; default 1. 0 turns it off.

    Returns
    -------
    SolveResult
    """
    search = SearchRecord() if search is None else search
    t0 = time.perf_counter() if search.t0 is None else search.t0
    h, w = check_frame_shape("shape", shape)
    xy = check_detections(xy)
    R = as_attitude_matrix(attitude)
    if lens is not None:
        given = [n for n, v in (("fov_deg", fov_deg), ("focal_length_px", focal_length_px), ("k1", k1),
                                ("principal_point", principal_point)) if v is not None]
        if given:
            raise ParameterError(f"`lens` fixes the camera: do not also give {', '.join(f'`{g}`' for g in given)}")
        lens = check_attitude_camera(lens, (h, w))
        fit_focal, fit_distortion = False, False
    elif focal_length_px is None:
        if fov_deg is None:
            raise ParameterError("give `fov_deg`, `focal_length_px` or `lens`, got none")
        check_positive("fov_deg", fov_deg)
        lens = Camera.from_fov(fov_deg, (h, w))
    else:
        check_positive("focal_length_px", focal_length_px)
        lens = Camera(shape=(h, w), focal_length_px=float(focal_length_px))
    if k1 is not None:
        check_finite("k1", k1)
        lens = lens.replace(k1=float(k1))
    if principal_point is not None:
        cx, cy = (float(v) for v in principal_point)
        lens = lens.replace(cx=cx, cy=cy)
    check_positive("match_radius_px", match_radius_px)
    check_positive("false_alarm", false_alarm)
    if not false_alarm < 1:
        raise ParameterError(f"`false_alarm` must be a probability in (0, 1), got {false_alarm!r}")
    check_nonnegative("blend_px", blend_px)
    if stars is None:
        stars = reference_stars(mag_limit=mag_limit, epoch=epoch)
    if blend_px > 0:
        stars, _ = stars.blend(float(blend_px) / lens.focal_length_px)
    good = np.all(np.isfinite(xy), axis=1)
    det_index = np.flatnonzero(good)
    det_xy = xy[good]
    mask = np.ones(len(xy), dtype=bool) if fit_mask is None else np.asarray(fit_mask, dtype=bool)
    if mask.shape != (len(xy),):
        raise ShapeError(f"`fit_mask` must have shape ({len(xy)},), got {mask.shape}")
    mask = mask[good]
    n_det = len(det_xy)
    base = dict(n_detections=n_det, shape=(h, w), epoch=stars.epoch, n_hypotheses=search.n_hypotheses)
    if n_det < min_matches:
        return not_solved(f"only {n_det} stars detected; at least `min_matches`={min_matches} are needed", **base)
    tree = cKDTree(det_xy)
    radius = float(match_radius_px)
    fit = None
    last = None  # the pairs of the last fit
    for _ in range(max(int(iterations), 1)):
        rows, pred = predict_stars(stars, R, lens)
        pi, dj, _ = match_stars(pred, det_xy, radius, det_tree=tree)
        if len(pi) < 3:
            return not_solved(f"only {len(pi)} catalogue stars matched within {radius:.3g} px "
                               f"({len(rows)} predicted on the frame)", **base, n_predicted=len(rows))
        order = np.argsort(dj)
        if last is not None and np.array_equal(dj[order], last[0]) and np.array_equal(rows[pi[order]], last[1]):
            # the same pairs matched again: a fit of them from its own solution would return it. Keep that fit,
            # with this match's radius, predicted stars and order (the statistics are those of this match)
            at = last[2][np.searchsorted(last[0], dj)]
            fit = (rows, pi, dj, fit[3][at], fit[4][at], radius)
            break
        last = (dj[order], rows[pi[order]], order)  # matched detections (sorted), their catalogue rows, the sort
        n = len(pi)
        ff = fit_focal and n >= min_focal
        fd = (n >= min_distortion) if fit_distortion is None else (bool(fit_distortion) and n >= min_distortion)
        fm = mask[dj] if mask[dj].sum() >= 3 else None
        R, lens, inl, res = fit_camera(det_xy[dj], stars.vectors[rows[pi]], R, lens, fit_focal=ff,
                                       fit_distortion=fd, clip=clip, clip_floor_px=clip_floor_px, fit_mask=fm)
        fit = (rows, pi, dj, inl, res, radius)
        rms = float(np.sqrt(np.mean(np.sum(res[inl] ** 2, axis=1))))
        radius = min(float(match_radius_px), max(1.0, 5.0 * rms))
    rows, pi, dj, inl, res, radius = fit
    # final statistics on the last match
    return result_from_fit(R, lens, det_xy[dj], det_index[dj], rows[pi], stars, inl, res, radius, len(rows), n_det,
                           max(search.n_trials, 1), search.n_fixed, min_matches, false_alarm, t0, search.n_hypotheses)
