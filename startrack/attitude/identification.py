"""Lost-in-space identification: the attitude from detections and a nominal field of view alone.

Method (:func:`identify`)
-------------------------
1. The detections, brightest first, become camera-frame unit vectors with
   the nominal focal length f0 = (W/2) / tan(FOV/2) and no distortion (or
   through a calibrated camera, ``lens=``).
2. A pair table of all catalogue pairs closer than the field diagonal (plus
   the FOV tolerance), sorted by separation, is built on first use (about
   0.1 s) and cached (:func:`startrack.attitude.starid.pair_table`).
3. Triangles of the `n_brightest` detections are tried, those with the
   brightest stars first. Each side is looked up in the pair table within
   ``abs_tol + fov_tolerance * angle``, where ``abs_tol = sqrt(2) *
   centroid_tolerance_px / f0`` covers the two centroid errors and
   `fov_tolerance` a wrong nominal field of view. Consistent catalogue
   triples must share one scale factor and the handedness of the detected
   triangle (the triangle step of Mortari's pyramid algorithm).
4. Each candidate (the attitudes of all candidates of a triangle come from
   one batched SVD) must first place a fourth distinct catalogue star on one
   of the 3 x `n_brightest` brightest detections (the pyramid star, checked
   for all candidates at once with the k-d tree). Survivors are verified
   against the whole field: the focal length is rescaled by the triangle's
   scale, the attitude solved (Wahba), every catalogue star in the field
   predicted and matched to the nearest detection within `match_radius_px`
   (one to one), and the false-match probability computed
   (:func:`startrack.attitude.false_match_probability`, with the number of
   hypotheses tested so far as its Bonferroni factor). A candidate is
   accepted when it is below `false_alarm` (default 1e-6) and at least
   `min_matches` stars match. Otherwise the result says "not solved" and
   why: a frame with too few catalogue stars, a wrong field of view or too
   few detections never yields an invented solution.
5. The accepted hypothesis is refined by :func:`startrack.attitude.track`.

References
----------
Mortari, D. et al., "The Pyramid Star Identification Technique", Navigation 51 (3), 2004.
"""

from __future__ import annotations

__all__ = ["identify"]

import itertools
import logging
import time

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_frame_shape, check_nonnegative, check_positive
from startrack.attitude.camera_fit import check_attitude_camera
from startrack.attitude.estimation import solve_attitude, wahba_batch
from startrack.attitude.matching import check_detections, false_match_probability, match_stars, predict_stars
from startrack.attitude.reference import ReferenceStars, reference_stars
from startrack.attitude.result import SolveResult, not_solved, result_from_fit
from startrack.attitude.starid import pair_table, triangle_candidates
from startrack.attitude.tracking import SearchRecord, track
from startrack.camera import Camera
from startrack.errors import ParameterError
from startrack.sky import angular_separation

log = logging.getLogger(__name__)


def _triangle_order(n):
    """Triangles of n stars, those made of the brightest first (largest index ascending)."""
    return sorted(itertools.combinations(range(n), 3), key=lambda t: (t[2], t[1], t[0]))


def identify(xy, shape, fov_deg=None, *, lens: Camera | None = None, stars: ReferenceStars | None = None,
             mag_limit: float = 6.5, epoch=None, n_brightest: int = 12, fov_tolerance: float = 0.01,
             centroid_tolerance_px: float = 1.0, match_radius_px: float = 3.0, min_matches: int = 6,
             false_alarm: float = 1e-6, max_candidates: int = 500, min_side_px: float = 20.0, refine: bool = True,
             fit_mask=None, **track_kw) -> SolveResult:
    """Lost-in-space identification: attitude from detections and a nominal field of view alone.

    Parameters
    ----------
    xy : array_like of shape (n, 2)
        Detected (x, y), pixels, brightest first (rows with NaN are skipped;
        match indices refer to rows of `xy`).
    shape : (int, int)
        Frame shape (H, W).
    fov_deg : float
        Nominal horizontal field of view, degrees (outer pixel edges).
        May be None when `lens` is given.
    lens : Camera, optional
        A calibrated camera (e.g. ``calibrate_camera(...).lens``; square
        pixels, at most the radial term k1): the
        detections are unprojected through it (distortion and principal point
        included), and the refinement fits the attitude only (see
        :func:`track`). If `fov_deg` is given too, the two must agree within
        `fov_tolerance`.
    stars : ReferenceStars, optional
        Default :func:`reference_stars` (BSC to `mag_limit` at `epoch`).
    mag_limit : float, optional
        Faintest catalogue magnitude; default 6.5.
    epoch : float, optional
        Frame epoch, decimal years, for proper motion; default none (J2000).
    n_brightest : int, optional
        Detections used to form triangles; default 12.
    fov_tolerance : float, optional
        Relative error of `fov_deg` tolerated; default 0.01 (1%).
    centroid_tolerance_px : float, optional
        Centroid (and distortion) error tolerated on each star in the
        triangle lookup, pixels; default 1.
    match_radius_px : float, optional
        Radius for verification matches, pixels; default 3.
    min_matches : int, optional
        Fewest matched catalogue stars for a solution; default 6.
    false_alarm : float, optional
        Largest accepted false-match probability; default 1e-6.
    max_candidates : int, optional
        Catalogue triples verified per detected triangle, best-fitting first.
    min_side_px : float, optional
        Skip triangles with a side shorter than this, pixels.
    refine : bool, optional
        Run :func:`track` (focal length and distortion fit) on the accepted
        hypothesis; default True.
    fit_mask : array_like of bool (n,), optional
        Detections allowed in the refinement fit.
    **track_kw
        Passed to :func:`track` (iterations, clip, fit_distortion, ...).

    Returns
    -------
    SolveResult
        ``solved`` False with a `reason` when no hypothesis passes: too few
        detections, too few catalogue stars in the field, a wrong field of
        view.

    Raises
    ------
    ParameterError
        A parameter out of range.
    ShapeError
        `xy` is not (n, 2).
    """
    t0 = time.perf_counter()
    h, w = check_frame_shape("shape", shape)
    xy = check_detections(xy)
    if lens is not None:
        lens = check_attitude_camera(lens, (h, w))
        if fov_deg is None:
            fov_deg = lens.fov_deg(distortion=True)
    elif fov_deg is None:
        raise ParameterError("give `fov_deg` (nominal field of view, degrees) or a calibrated `lens`, got neither")
    check_positive("fov_deg", fov_deg)
    if fov_deg >= 120:
        raise ParameterError(f"`fov_deg` must be < 120 (a narrow-field pinhole camera), got {fov_deg!r}")
    check_nonnegative("fov_tolerance", fov_tolerance)
    if fov_tolerance >= 0.5:
        raise ParameterError(f"`fov_tolerance` must be < 0.5 (relative), got {fov_tolerance!r}")
    check_positive("centroid_tolerance_px", centroid_tolerance_px)
    check_positive("match_radius_px", match_radius_px)
    check_positive("false_alarm", false_alarm)
    if int(min_matches) != min_matches or min_matches < 4:
        raise ParameterError(f"`min_matches` must be an integer >= 4, got {min_matches!r}")
    if int(n_brightest) != n_brightest or n_brightest < 3:
        raise ParameterError(f"`n_brightest` must be an integer >= 3, got {n_brightest!r}")
    if lens is not None and abs(lens.fov_deg(distortion=True) / fov_deg - 1.0) > fov_tolerance:
        raise ParameterError(f"`lens` has a field of view of {lens.fov_deg(distortion=True):.4f} deg, "
                             f"`fov_deg`={fov_deg!r} differs by more than `fov_tolerance`={fov_tolerance!r}")
    if stars is None:
        stars = reference_stars(mag_limit=mag_limit, epoch=epoch)
    good = np.all(np.isfinite(xy), axis=1)
    det_index = np.flatnonzero(good)
    det_xy = xy[good]
    n_det = len(det_xy)
    base = dict(n_detections=n_det, shape=(h, w), epoch=stars.epoch)
    if n_det < 3:
        return not_solved(f"only {n_det} stars detected: too few to identify (at least 3, better "
                           f"`min_matches`={min_matches})", **base)
    if n_det < min_matches:
        return not_solved(f"only {n_det} stars detected; at least `min_matches`={min_matches} are needed", **base)
    fixed = lens is not None
    lens0 = lens if fixed else Camera.from_fov(fov_deg, (h, w))
    f0 = lens0.focal_length_px
    det_v = lens0.pixels_to_vectors(det_xy)
    # undistorted normalised coordinates (u, v) of the detections
    det_uv = det_v[:, :2] / det_v[:, 2:] if fixed else (det_xy - [lens0.cx, lens0.cy]) / f0
    max_angle = 2.0 * lens0.half_diagonal() * (1.0 + fov_tolerance) + 4.0 * centroid_tolerance_px / f0
    table = pair_table(stars.vectors, max_angle)
    abs_tol = np.sqrt(2.0) * centroid_tolerance_px / f0
    tree = cKDTree(det_xy)
    area = float(h * w)
    nb = min(int(n_brightest), n_det)
    n_check = min(3 * int(n_brightest), n_det)
    n_hyp = 0
    best = (0, 0, 1.0)  # matches, predicted, p of the best rejected hypothesis
    cat_v = stars.vectors
    for tri in _triangle_order(nb):
        dv = det_v[list(tri)]
        sides = np.array([angular_separation(dv[0], dv[1]), angular_separation(dv[0], dv[2]),
                          angular_separation(dv[1], dv[2])])
        if sides.min() * f0 < min_side_px or sides.max() > max_angle:
            continue
        triples, scale, _ = triangle_candidates(table, dv, abs_tol=abs_tol, scale_tolerance=fov_tolerance,
                                                max_candidates=max_candidates)
        if len(triples) == 0:
            continue
        # Wahba for all candidates at once, the triangle rescaled by each candidate's scale factor
        uv = det_uv[list(tri)]
        body = np.concatenate([uv[None] * scale[:, None, None], np.ones((len(scale), 3, 1))], axis=2)
        body /= np.linalg.norm(body, axis=2, keepdims=True)
        R_all = wahba_batch(body, cat_v[triples])
        # pyramid check, vectorised over candidates: how many of the 3 n_brightest brightest detections
        # land on a catalogue star; a candidate needs a fourth star beyond its own triangle to be verified
        uv_b = det_uv[:n_check]
        vb = np.concatenate([uv_b[None] * scale[:, None, None], np.ones((len(scale), n_check, 1))], axis=2)
        vb /= np.linalg.norm(vb, axis=2, keepdims=True)
        sky = np.einsum("mji,mnj->mni", R_all, vb)  # R^T b for each candidate m, detection n
        chord = 2.0 * np.sin(0.5 * match_radius_px / f0)
        d_sky, i_sky = stars.tree.query(sky.reshape(-1, 3), k=1, distance_upper_bound=chord)
        # distinct catalogue stars hit per candidate (two detections of one star count once)
        hit = np.where(np.isfinite(d_sky), i_sky, -1).reshape(len(scale), n_check)
        hit = np.sort(hit, axis=1)
        n_bright = ((hit[:, 1:] != hit[:, :-1]) & (hit[:, 1:] >= 0)).sum(axis=1) + (hit[:, 0] >= 0)
        n_hyp_done = n_hyp
        for m in np.flatnonzero(n_bright >= 4):
            n_hyp = n_hyp_done + m + 1
            lens = lens0 if fixed else lens0.replace(focal_length_px=f0 / scale[m])
            R = R_all[m]
            rows, pred = predict_stars(stars, R, lens)
            pi, dj, _ = match_stars(pred, det_xy, match_radius_px, det_tree=tree)
            k = len(pi)
            if k < 4:
                continue
            # re-solve on every match (scale from the matched pairs), then verify again
            bm = lens.pixels_to_vectors(det_xy[dj])
            rm = cat_v[rows[pi]]
            R2, _, _ = solve_attitude(bm, rm, clip=np.inf)
            rows, pred = predict_stars(stars, R2, lens)
            pi2, dj2, _ = match_stars(pred, det_xy, match_radius_px, det_tree=tree)
            if len(pi2) >= k:
                R, pi, dj, k = R2, pi2, dj2, len(pi2)
            pf = false_match_probability(k, len(rows), n_det, area, match_radius_px, n_fixed=3, n_trials=n_hyp)
            if (k, -pf) > (best[0], -best[2]):
                best = (k, len(rows), pf)
            if k >= min_matches and pf <= false_alarm:
                log.debug("accepted hypothesis %d: triangle %s, %d matches, p_false %.3g", n_hyp, tri, k, pf)
                if not refine:
                    res = det_xy[dj] - pred[pi]
                    inl = np.ones(k, dtype=bool)
                    return result_from_fit(R, lens, det_xy[dj], det_index[dj], rows[pi], stars, inl, res,
                                           match_radius_px, len(rows), n_det, n_hyp, 3, min_matches, false_alarm, t0,
                                           n_hyp)
                mask = None if fit_mask is None else np.asarray(fit_mask, dtype=bool)
                kw = dict(match_radius_px=match_radius_px, min_matches=min_matches, false_alarm=false_alarm)
                kw.update(track_kw)
                cam = dict(lens=lens) if fixed else dict(focal_length_px=lens.focal_length_px)
                search = SearchRecord(n_trials=n_hyp, n_fixed=3, n_hypotheses=n_hyp, t0=t0)
                return track(xy, (h, w), R, stars=stars, fit_mask=mask, search=search, **cam, **kw)
        n_hyp = n_hyp_done + len(triples)
    if n_hyp == 0:
        reason = (f"no triangle of the {nb} brightest detections matches the catalogue (V <= {stars.mag_limit:g}) "
                  f"at `fov_deg`={fov_deg:g} +- {100 * fov_tolerance:g}%: wrong field of view, or too few "
                  "catalogue stars in the field")
    elif best[0] == 0:
        reason = (f"no attitude hypothesis passed ({n_hyp} tested): none was confirmed by a fourth catalogue star "
                  f"(V <= {stars.mag_limit:g}) among the {n_check} brightest detections. Too few catalogue stars in "
                  "the field, or a wrong field of view")
    else:
        reason = (f"no attitude hypothesis passed ({n_hyp} tested): the best matched {best[0]} of {best[1]} predicted "
                  f"catalogue stars (V <= {stars.mag_limit:g}), false-match probability {best[2]:.3g}; needed "
                  f">= {min_matches} matches and probability <= {false_alarm:g}. Too few catalogue stars in the "
                  "field, or a wrong field of view")
    return not_solved(reason, **base, n_hypotheses=n_hyp, time_s=time.perf_counter() - t0)
