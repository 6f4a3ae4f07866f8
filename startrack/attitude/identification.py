"""Lost-in-space identification: the attitude from detections alone, with or without a field of view.

Method (:func:`identify`)
-------------------------
1. The `n_brightest` detections become camera-frame unit vectors through a
   trial focal length (the nominal field of view, or with ``fov_deg=None``
   each of a ladder of fields of view over the pattern database's range,
   1.5 x apart, each covering +-25 %), or through a calibrated camera
   (``lens=``).
2. Every 4-star combination of them, those of the brightest stars first, is
   a detected pattern: its five edge ratios (chords sorted, over the
   longest; independent of the scale) are looked up in the pattern database
   (:func:`startrack.attitude.patterns.pattern_database`, built once per
   catalogue and cached on disk) within a tolerance from
   `centroid_tolerance_px` and the field-of-view uncertainty.
3. A catalogue pattern found must match the detected one in all six edges
   for one of the 24 assignments of its stars, at one scale within
   `fov_tolerance` of the trial field of view; the scale gives the focal
   length. The attitudes of all candidates come from one batched SVD
   (Wahba); a mirrored match does not fit a rotation and is dropped.
4. A candidate must then place a fifth distinct catalogue star on one of
   the 3 x `n_brightest` brightest detections (checked for all candidates at
   once). Survivors are verified against the whole field: every catalogue
   star predicted on the frame is matched to the nearest detection within
   `match_radius_px` (a close double is one catalogue entry,
   :meth:`startrack.attitude.ReferenceStars.blend`), and two false-match
   probabilities computed (when they fail, once more after re-solving the
   attitude on every match, with enough matches the focal length too), with the four
   pattern stars left out (true by construction) and the number of
   candidates generated so far, over every trial field of view, as a
   Bonferroni factor: the global one
   (:func:`startrack.attitude.false_match_probability`) and one with a local
   detection density around each predicted star
   (:func:`startrack.attitude.local_false_match_probability`), which a
   cluster of stars cannot fool. Both must be below `false_alarm` and at
   least `min_matches` stars must match.
5. The accepted hypothesis is refined as :func:`startrack.attitude.track`
   refines (its predict-match-fit rounds, focal length and k1, the first
   round being the match just tested; with other `track` options by `track`
   itself); the refined solution must pass the local test
   again and have an RMS residual below `max_rms_px` (chance matches spread
   over the whole match radius; real ones sit within the centroid noise).
   Otherwise the search goes on.

Anything else is "not solved", with the reason: too few detections, no
pattern found (too few catalogue stars in the field, or a wrong field of
view), no hypothesis confirmed, or the time budget (`timeout_ms`) spent. A
field of random points is rejected after the 4-star combinations of its
brightest detections have been looked up once per trial field of view.

References
----------
Liebe, C. C., "Pattern recognition of star constellations for spacecraft
applications", IEEE AES Magazine 8 (1), 31-39, 1993 (star patterns by
their geometry). Mortari, D. et al., "The Pyramid Star Identification
Technique", Navigation 51 (3), 2004 (a confirming star beyond the pattern).
"""

from __future__ import annotations

__all__ = ["identify"]

import functools
import itertools
import logging
import math
import time

import numpy as np
from scipy.spatial import cKDTree

from startrack._validate import check_frame_shape, check_nonnegative, check_positive
from startrack.attitude.camera_fit import check_attitude_camera, fit_camera
from startrack.attitude.estimation import solve_attitude, wahba_batch
from startrack.attitude.matching import (
    check_detections,
    false_match_probability,
    local_false_match_probability,
    match_stars,
    predict_stars,
)
from startrack.attitude.patterns import (
    DEFAULT_FOV_RANGE,
    EDGES,
    PatternDatabase,
    check_fov_range,
    pattern_database,
)
from startrack.attitude.reference import ReferenceStars, reference_stars
from startrack.attitude.result import SolveResult, not_solved, result_from_fit
from startrack.attitude.tracking import SearchRecord, track
from startrack.camera import Camera
from startrack.errors import ParameterError

log = logging.getLogger(__name__)

#: ratio of consecutive trial fields of view when the field of view is unknown, and the tolerance of each
FOV_LADDER_STEP = 1.5
FOV_LADDER_TOLERANCE = 0.25
_PERMS = np.array(list(itertools.permutations(range(4))))
_EDGE_INDEX = {tuple(e): i for i, e in enumerate(EDGES.tolist())}
#: for each assignment p of catalogue stars to detected stars 0..3, the catalogue edge of each detected edge
_PERM_EDGES = np.array([[_EDGE_INDEX[tuple(sorted((p[i], p[j])))] for i, j in EDGES] for p in _PERMS])
_COMBOS: dict = {}
#: the options of :func:`track` that the refinement in :meth:`_Search._refine` follows, with track's defaults
#: detections from which a search builds a k-d tree on them for the matching
_TREE_MIN_DETECTIONS = 100

_TRACK_DEFAULTS = dict(iterations=4, fit_focal=True, fit_distortion=None, min_focal=5, min_distortion=8, clip=4.0,
                       clip_floor_px=0.5)


@functools.lru_cache(maxsize=64)
def _trial_camera(fov_deg: float, shape: tuple) -> Camera:
    """The pinhole camera of a trial field of view (degrees) on a frame of `shape` (a Camera never changes: shared)."""
    return Camera.from_fov(fov_deg, shape)


def _member(a, b) -> np.ndarray:
    """``np.isin(a, b)`` for a short 1-d `b` (a pattern's four rows), by one broadcast comparison."""
    return (np.asarray(a)[:, None] == np.asarray(b)[None, :]).any(axis=1)


def _combo_groups(n, n_extra=0):
    """4-star combinations of the n brightest stars in batches by their faintest member (brightest first: for
    n >= 7 those of the five brightest, then about 15 or more each); then those of three of them with each of the
    next `n_extra` stars."""
    g = _COMBOS.get((n, n_extra))
    if g is None:
        g, batch = [], []
        for k in range(3, n):
            batch += [(*c, k) for c in itertools.combinations(range(k), 3)]
            # the first batch small (the five brightest stars: a clean field is solved there, cheaply), unless
            # that adds a batch
            if len(batch) >= (5 if not g and n >= 7 else 15) and not (k == n - 2 and k >= 7):
                g.append(np.array(batch, dtype=np.int64))
                batch = []
        if batch:
            g.append(np.array(batch, dtype=np.int64))
        for k in range(n, n + n_extra):
            g.append(np.array([(*c, k) for c in itertools.combinations(range(n), 3)], dtype=np.int64))
        _COMBOS[(n, n_extra)] = g
    return g


def _query_keys(ratios, tol, bin_width):
    """Keys of every bin within `tol` of each row of `ratios`: (row index, key) arrays."""
    nb = int(np.ceil(1.0 / bin_width - 1e-9))
    # (np.minimum / np.maximum: np.clip's overhead is several times theirs on these small arrays)
    lo = np.minimum(np.maximum(np.floor((ratios - tol[:, None]) / bin_width), 0.0), nb - 1).astype(np.int64)
    hi = np.minimum(np.maximum(np.floor((ratios + tol[:, None]) / bin_width), 0.0), nb - 1).astype(np.int64)
    span = np.minimum(hi - lo, 2)
    base = nb ** np.arange(5, dtype=np.int64)
    row = np.arange(len(lo))
    keys = lo @ base
    for j in range(5):  # each ratio adds its further bins to every key so far
        new_rows, new_keys = [row], [keys]
        for o in (1, 2):
            sel = span[row, j] >= o
            new_rows.append(row[sel])
            new_keys.append(keys[sel] + o * base[j])
        row, keys = np.concatenate(new_rows), np.concatenate(new_keys)
    return row, keys


def _positive(name, value, **kw):
    """:func:`check_positive` with a fast path for a plain finite positive number (the usual case)."""
    if not (type(value) in (float, int) and 0 < value < math.inf):
        check_positive(name, value, **kw)


def _nonnegative(name, value):
    """:func:`check_nonnegative` with a fast path for a plain finite number >= 0."""
    if not (type(value) in (float, int) and 0 <= value < math.inf):
        check_nonnegative(name, value)


def _check_parameters(fov_deg, fov_tolerance, centroid_tolerance_px, match_radius_px, false_alarm, min_matches,
                      n_brightest, n_extra, timeout_ms, max_rms_px, blend_px):
    if fov_deg is not None:
        _positive("fov_deg", fov_deg)
        if fov_deg >= 120:
            raise ParameterError(f"`fov_deg` must be < 120 (a narrow-field pinhole camera), got {fov_deg!r}")
    _nonnegative("fov_tolerance", fov_tolerance)
    if fov_tolerance >= 0.5:
        raise ParameterError(f"`fov_tolerance` must be < 0.5 (relative), got {fov_tolerance!r}")
    _positive("centroid_tolerance_px", centroid_tolerance_px)
    _positive("match_radius_px", match_radius_px)
    _positive("false_alarm", false_alarm)
    if not false_alarm < 1:
        raise ParameterError(f"`false_alarm` must be a probability in (0, 1), got {false_alarm!r}")
    if int(min_matches) != min_matches or min_matches < 4:
        raise ParameterError(f"`min_matches` must be an integer >= 4, got {min_matches!r}")
    if n_brightest is not None and (int(n_brightest) != n_brightest or n_brightest < 3):
        raise ParameterError(f"`n_brightest` must be an integer >= 3, got {n_brightest!r}")
    if n_extra is not None and (int(n_extra) != n_extra or n_extra < 0):
        raise ParameterError(f"`n_extra` must be an integer >= 0, got {n_extra!r}")
    if timeout_ms is not None:
        _positive("timeout_ms", timeout_ms, allow_inf=True)
    if max_rms_px is not None:
        _positive("max_rms_px", max_rms_px)
    _nonnegative("blend_px", blend_px)


def _check_database(database, stars, fov_deg):
    """ParameterError unless `database` is for `stars` and serves `fov_deg` (if given)."""
    if database.meta["n_stars"] != len(stars) or database.meta["catalog_key"] != stars.catalog_key:
        raise ParameterError(f"`database` was built for catalogue {database.meta['catalog_key']!r} "
                             f"({database.meta['n_stars']} stars), not for `stars` ({stars.catalog_key!r}, "
                             f"{len(stars)} stars)")
    db_lo, db_hi = database.fov_range
    if fov_deg is not None and not db_lo / 1.05 <= fov_deg <= db_hi * 1.05:
        raise ParameterError(f"`fov_deg`={fov_deg:g} is outside the pattern database's range {db_lo:g}-{db_hi:g} "
                             "deg; build one for it (`fov_range=`, or `startrack database build --fov-range`)")


def identify(xy, shape, fov_deg=None, *, lens: Camera | None = None, stars: ReferenceStars | None = None,
             mag_limit: float = 6.5, epoch=None, n_brightest: int | None = None, n_extra: int | None = None,
             fov_tolerance: float = 0.12,
             centroid_tolerance_px: float = 1.0, match_radius_px: float = 3.0, min_matches: int = 6,
             false_alarm: float = 1e-6, max_candidates: int = 500, min_side_px: float = 20.0, refine: bool = True,
             fit_mask=None, timeout_ms=None, database=None, fov_range=None,
             max_rms_px=None, blend_px: float = 1.0, **track_kw) -> SolveResult:
    """Lost-in-space identification: attitude from detections and, when known, a nominal field of view.

    Parameters
    ----------
    xy : array_like of shape (n, 2)
        Detected (x, y), pixels, brightest first (rows with NaN are skipped;
        match indices refer to rows of `xy`).
    shape : (int, int)
        Frame shape (H, W).
    fov_deg : float or None
        Nominal horizontal field of view, degrees (outer pixel edges). None:
        unknown, found from the scale-free patterns over the database's range
        (``SolveResult.fov_deg`` reports it), or taken from `lens`.
    lens : Camera, optional
        A calibrated camera (e.g. ``calibrate_camera(...).lens``; square
        pixels, at most the radial term k1): the detections are unprojected
        through it (distortion and principal point included), and the
        refinement fits the attitude only (see :func:`track`). If `fov_deg`
        is given too, the two must agree within `fov_tolerance`.
    stars : ReferenceStars, optional
        Default :func:`reference_stars` (BSC to `mag_limit` at `epoch`).
    mag_limit : float, optional
        Faintest catalogue magnitude; default 6.5.
    epoch : float, optional
        Frame epoch, decimal years, for proper motion; default none (J2000).
        It moves the verification stars only: the pattern database does not
        depend on it.
    n_brightest : int, optional
        Detections whose 4-star combinations are looked up; default 10
        (210 patterns; 3 is taken as 4) with `fov_deg` or `lens` given, 8
        (70 patterns) without: each of the five trial fields of view repeats
        the search, and this bounds the time of rejecting a field without
        stars. The fifth-star check uses the 3 x `n_brightest` (default 30)
        brightest detections.
    n_extra : int, optional
        Then each of the next `n_extra` detections with three of the
        `n_brightest` (120 patterns each for 10), for fields where false
        detections crowd the brightest; default 4 with `fov_deg` or `lens`
        given, 0 without (every extra star costs one pass per trial field
        of view, and the time of rejecting a field without stars).
    fov_tolerance : float, optional
        Relative error of `fov_deg` tolerated; default 0.12 (12 %).
    centroid_tolerance_px : float, optional
        Centroid (and distortion) error tolerated on each pattern star, pixels; default 1.
    match_radius_px : float, optional
        Radius for verification matches, pixels; default 3.
    min_matches : int, optional
        Fewest matched catalogue stars for a solution; default 6.
    false_alarm : float, optional
        Largest accepted false-match probability, in (0, 1); default 1e-6.
    max_candidates : int, optional
        Catalogue patterns verified per detected pattern, best-fitting first.
    min_side_px : float, optional
        Skip detected patterns with an edge shorter than this, pixels; default 20.
    refine : bool, optional
        Run :func:`track` (focal length and distortion fit) on the accepted
        hypothesis; default True.
    fit_mask : array_like of bool (n,), optional
        Detections allowed in the refinement fit.
    timeout_ms : float, optional
        Time budget of the search, milliseconds (> 0); default none. When it
        is spent the result is "not solved" with reason "time budget spent".
    database : PatternDatabase or callable, optional
        The pattern database of `stars`, or a function of no arguments
        returning it (called only when there are enough detections to try,
        e.g. to build or load it lazily); default :func:`pattern_database`
        for `fov_range` (loaded, from memory or the disk cache, only then
        too).
    fov_range : (float, float), optional
        Range of horizontal fields of view of the default database, degrees;
        default (5, 30), or +-30 % around a `fov_deg` outside it.
    max_rms_px : float, optional
        Largest RMS residual (both axes) of an accepted refined solution,
        pixels; default `match_radius_px` / 3.
    blend_px : float, optional
        Catalogue stars closer than this on the frame are one star
        (:meth:`ReferenceStars.blend`), pixels; default 1. 0 turns it off.
    **track_kw
        Passed to :func:`track` (iterations, clip, fit_distortion, ...).

    Returns
    -------
    SolveResult
        ``solved`` False with a `reason` when no hypothesis passes. ``p_false``
        is the global false-match probability of the refined solution; the
        local (cluster-robust) one was below `false_alarm` too.

    Raises
    ------
    ParameterError
        A parameter out of range, or `fov_deg` outside the range of a given `database` (of a database
        function's result: only when it is called).
    ShapeError
        `xy` is not (n, 2).
    """
    t0 = time.perf_counter()
    h, w = check_frame_shape("shape", shape)
    xy = check_detections(xy)
    _check_parameters(fov_deg, fov_tolerance, centroid_tolerance_px, match_radius_px, false_alarm, min_matches,
                      n_brightest, n_extra, timeout_ms, max_rms_px, blend_px)
    deadline = np.inf if timeout_ms is None else t0 + float(timeout_ms) / 1000.0
    if lens is not None:
        lens = check_attitude_camera(lens, (h, w))
        lens_fov = lens.fov_deg(distortion=True)
        if fov_deg is not None and abs(lens_fov / fov_deg - 1.0) > fov_tolerance:
            raise ParameterError(f"`lens` has a field of view of {lens_fov:.4f} deg, "
                                 f"`fov_deg`={fov_deg!r} differs by more than `fov_tolerance`={fov_tolerance!r}")
        fov_deg = lens_fov
    max_rms = float(match_radius_px) / 3.0 if max_rms_px is None else float(max_rms_px)
    if stars is None:
        stars = reference_stars(mag_limit=mag_limit, epoch=epoch)
    factory = None  # a database loaded only once the detections are known to be enough
    if database is None:
        if fov_range is None:
            lo, hi = DEFAULT_FOV_RANGE
            fov_range = (lo, hi) if fov_deg is None or lo <= fov_deg <= hi else (
                max(fov_deg / 1.3, 0.5), min(fov_deg * 1.3, 60.0))
        fov_range = check_fov_range(fov_range)
        factory = functools.partial(pattern_database, stars, fov_range=fov_range)
    elif callable(database) and not isinstance(database, PatternDatabase):
        factory = database
    else:
        _check_database(database, stars, fov_deg)
    good = np.all(np.isfinite(xy), axis=1)
    det_index = np.flatnonzero(good)
    det_xy = xy[good]
    n_det = len(det_xy)
    base = dict(n_detections=n_det, shape=(h, w), epoch=stars.epoch)
    if n_det < 3:
        return not_solved(f"only {n_det} stars detected: too few to identify (at least 4, better "
                          f"`min_matches`={min_matches})", **base)
    if n_det < min_matches:
        return not_solved(f"only {n_det} stars detected; at least `min_matches`={min_matches} are needed", **base)
    if factory is not None:
        database = factory()
        if not hasattr(database, "lookup"):
            raise ParameterError(f"`database` must be a PatternDatabase or a function returning one, got one "
                                 f"returning {type(database).__name__}")
        _check_database(database, stars, fov_deg)
    db_lo, db_hi = database.fov_range
    if fov_deg is None:
        n_guess = max(1, int(np.ceil(np.log(db_hi / db_lo) / np.log(FOV_LADDER_STEP))))
        mid = np.sqrt(db_lo * db_hi)
        ladder = mid * FOV_LADDER_STEP ** (np.arange(n_guess) - (n_guess - 1) / 2.0)
        guesses = [(float(g), FOV_LADDER_TOLERANCE) for g in ladder[np.argsort(np.abs(np.log(ladder / mid)))]]
    else:
        # a calibrated lens fixes the scale: only centroid and catalogue errors remain
        guesses = [(float(fov_deg), min(float(fov_tolerance), 0.02) if lens is not None else float(fov_tolerance))]
    # without a field-of-view estimate every trial field of view repeats the search: fewer stars bound the work
    nb = (10 if fov_deg is not None else 8) if n_brightest is None else int(n_brightest)
    search = _Search(xy, det_xy, det_index, (h, w), stars, database, lens, guesses,
                     n_brightest=max(int(nb), 4), n_check=3 * (10 if n_brightest is None else int(n_brightest)),
                     n_extra=(0 if fov_deg is None else 4) if n_extra is None else int(n_extra),
                     ctol=float(centroid_tolerance_px), radius=float(match_radius_px), min_matches=int(min_matches),
                     false_alarm=float(false_alarm), max_candidates=int(max_candidates),
                     min_side_px=float(min_side_px), refine=refine, fit_mask=fit_mask, max_rms=max_rms,
                     blend_px=float(blend_px), track_kw=track_kw, t0=t0, deadline=deadline)
    res = search.run()
    if res is not None:
        return res
    n_hyp = search.n_hyp
    fov_text = (f"`fov_deg`={fov_deg:g} +- {100 * fov_tolerance:g}%" if fov_deg is not None else
                f"any field of view in {db_lo:g}-{db_hi:g} deg")
    if search.timed_out:
        reason = (f"time budget spent (`timeout_ms`={timeout_ms:g}) after {n_hyp} hypotheses; not solved")
    elif n_hyp == 0:
        reason = (f"no 4-star pattern of the {min(nb, n_det)} brightest detections matches the catalogue "
                  f"(V <= {stars.mag_limit:g}) at {fov_text}: wrong field of view, or too few catalogue stars in "
                  "the field")
    elif search.best[0] == 0:
        reason = (f"no attitude hypothesis passed ({n_hyp} tested, {fov_text}): none was confirmed by a fifth "
                  f"catalogue star (V <= {stars.mag_limit:g}) among the brightest detections. Too few catalogue "
                  "stars in the field, or a wrong field of view")
    else:
        k, npred, pf, why = search.best
        head = (f"no attitude hypothesis passed ({n_hyp} tested, {fov_text}): the best matched {k} of {npred} "
                f"predicted catalogue stars (V <= {stars.mag_limit:g}), false-match probability {pf:.3g}")
        if "max_rms_px" in why:
            reason = f"{head}, rejected for its {why[2:-1] if why.startswith(' (') else why.strip()}"
        else:
            reason = (f"{head}{why}; needed >= {min_matches} matches and probability <= {false_alarm:g}. Too few "
                      "catalogue stars in the field, or a wrong field of view")
    return not_solved(reason, **base, n_hypotheses=n_hyp, time_s=time.perf_counter() - t0)


class _Search:
    """The state of one lost-in-space search (see :func:`identify`)."""

    def __init__(self, xy, det_xy, det_index, shape, stars, database, lens, guesses, *, n_brightest, n_check, n_extra,
                 ctol,
                 radius,
                 min_matches, false_alarm, max_candidates, min_side_px, refine, fit_mask, max_rms, blend_px,
                 track_kw, t0, deadline):
        self.xy, self.det_xy, self.det_index, self.shape = xy, det_xy, det_index, shape
        self.stars, self.db, self.lens, self.guesses = stars, database, lens, guesses
        self.nb = min(n_brightest, len(det_xy))
        self.n_extra = min(n_extra, len(det_xy) - self.nb)
        self.n_check = min(n_check, len(det_xy))
        self.ctol, self.radius, self.min_matches, self.false_alarm = ctol, radius, min_matches, false_alarm
        self.max_candidates, self.min_side_px, self.refine = max_candidates, min_side_px, refine
        self.fit_mask, self.max_rms, self.blend_px, self.track_kw = fit_mask, max_rms, blend_px, track_kw
        self.t0, self.deadline = t0, deadline
        # the matching compares every pair for a few dozen detections (a tree only pays for many): built when
        # there are that many, else by the matching itself in the rare case it needs one
        self.tree = cKDTree(det_xy) if len(det_xy) >= _TREE_MIN_DETECTIONS else None
        self.area = float(shape[0] * shape[1])
        self.local_r = 0.04 * (shape[0] + shape[1])
        self.n_hyp = 0
        self.best = (0, 0, 1.0, "")
        self.timed_out = False
        self._cams = {}

    def _camera(self, fov):
        """Trial camera, normalised coordinates and unit vectors of the detections for a trial FOV."""
        c = self._cams.get(fov)
        if c is None:
            if self.lens is not None:
                cam = self.lens
                v = cam.pixels_to_vectors(self.det_xy)
                uv = v[:, :2] / v[:, 2:]
            else:
                cam = _trial_camera(float(fov), tuple(self.shape))
                uv = (self.det_xy - [cam.cx, cam.cy]) / cam.focal_length_px
                v = np.concatenate([uv, np.ones((len(uv), 1))], axis=1)
                v /= np.linalg.norm(v, axis=1, keepdims=True)
            c = (cam, uv, v)
            self._cams[fov] = c
        return c

    def run(self):
        for combos in _combo_groups(self.nb, self.n_extra):
            for fov, tol in self.guesses:
                if time.perf_counter() > self.deadline:
                    self.timed_out = True
                    return None
                res = self._try(combos, fov, tol)
                if res is not None:
                    return res
        return None

    def _geometry(self, combos, fov, tol):
        """The detected patterns `combos` at trial `fov` +- `tol`: (camera, normalised coordinates, usable
        combination mask, their chords (c, 6), longest chords, sorted edge ratios (c, 5), ratio tolerances)."""
        cam, uv, v = self._camera(fov)
        f0 = cam.focal_length_px
        dv = v[combos]  # (c, 4, 3)
        E = np.linalg.norm(dv[:, EDGES[:, 0]] - dv[:, EDGES[:, 1]], axis=2)  # (c, 6) chords
        Es = np.sort(E, axis=1)
        ok = Es[:, 0] * f0 >= self.min_side_px
        if not ok.any():
            return None
        E, Es = E[ok], Es[ok]
        L = Es[:, 5]
        ratios = Es[:, :5] / L[:, None]
        # tolerance: the centroid errors on the chords, and how a focal length off by `tol` bends the
        # ratios through the projection (second order in the off-axis angle theta: at most 0.52 |1 - (1 + tol)^-2|
        # theta^2 for any four points of the frame, by simulation, for tol in [-0.25, 0.25] and FOV 11-28 deg)
        theta = np.arctan(np.linalg.norm(uv[combos[ok]], axis=2).max(axis=1))
        e_c = 2.0 * np.sqrt(2.0) * self.ctol / (L * f0) + 0.6 * abs(1.0 - (1.0 + tol) ** -2) * theta**2 + 0.002
        return cam, uv, ok, E, L, ratios, e_c

    def _candidates(self, combos, fov, tol):
        """Catalogue patterns matching the detected `combos` at trial `fov` +- `tol`, with their attitudes."""
        geo = self._geometry(combos, fov, tol)
        if geo is None:
            return None
        cam, uv, ok, E, L, ratios, e_c = geo
        f0 = cam.focal_length_px
        db, cat_v = self.db, self.stars.vectors
        combos = combos[ok]
        row, keys = _query_keys(ratios, e_c, db.bin_width)
        qi, prow = db.lookup(keys)
        ci = row[qi]
        # the scale first (from the stored longest edge), then the stars' own edges
        keep = np.abs(db.longest[prow] / L[ci] - 1.0) <= tol + 2.0 * e_c[ci]
        ci, prow = ci[keep], prow[keep]
        if len(ci) == 0:
            return None
        pats = db.patterns[prow]
        pv = cat_v[pats]  # (m, 4, 3)
        Ec = np.linalg.norm(pv[:, EDGES[:, 0]] - pv[:, EDGES[:, 1]], axis=2)
        Ecs = np.sort(Ec, axis=1)
        Lc = Ecs[:, 5]
        s = Lc / L[ci]
        # scale within the tolerance, and the sorted ratios close (necessary for any assignment of the stars)
        keep = (np.abs(s - 1.0) <= tol + e_c[ci]) & (
            np.abs(Ecs[:, :5] / Lc[:, None] - ratios[ci]).max(axis=1) <= e_c[ci])
        if not keep.any():
            return None
        ci, pats, pv, Ec, Lc, s = ci[keep], pats[keep], pv[keep], Ec[keep], Lc[keep], s[keep]
        # the six edges under each assignment of catalogue to detected stars
        mis = np.abs(Ec[:, _PERM_EDGES] / Lc[:, None, None] - (E[ci] / L[ci, None])[:, None, :]).max(axis=2)
        best = np.argmin(mis, axis=1)
        mis = mis[np.arange(len(mis)), best]
        keep = mis <= e_c[ci]
        if not keep.any():
            return None
        ci, pats, pv, s, Lc, mis, best = ci[keep], pats[keep], pv[keep], s[keep], Lc[keep], mis[keep], best[keep]
        # best fit first within each detected pattern, at most max_candidates each, detected patterns in order
        order = np.lexsort((mis, ci))
        ci, pats, pv, s, Lc, best = ci[order], pats[order], pv[order], s[order], Lc[order], best[order]
        rank = np.arange(len(ci)) - np.searchsorted(ci, ci, side="left")
        keep = rank < self.max_candidates
        ci, pats, pv, s, Lc, best = ci[keep], pats[keep], pv[keep], s[keep], Lc[keep], best[keep]
        perm = _PERMS[best]
        ref = np.take_along_axis(pv, perm[:, :, None], axis=1)
        pats = np.take_along_axis(pats, perm, axis=1)
        # s = catalogue / measured chord: the true focal length is about f0 / s
        body = np.concatenate([uv[combos[ci]] * s[:, None, None], np.ones((len(s), 4, 1))], axis=2)
        body /= np.linalg.norm(body, axis=2, keepdims=True)
        R = wahba_batch(body, ref)
        resid = np.linalg.norm(np.einsum("mji,mnj->mni", R, body) - ref, axis=2).max(axis=1)
        good = resid <= 2.0 * e_c[ci] * Lc + 3.0 * self.ctol * s / f0
        # ci (sorted): the detected pattern of every candidate generated, for the trial count
        return cam, combos, ci[good], pats[good], s[good], R[good], ci

    def _try(self, combos, fov, tol):
        got = self._candidates(combos, fov, tol)
        if got is None:
            return None
        cam, combos, ci, pats, s, R_all, generated = got
        n_before = self.n_hyp
        self.n_hyp += len(generated)
        if len(ci) == 0:
            return None
        f0 = cam.focal_length_px
        stars = self.stars
        # a fifth distinct catalogue star among the brightest detections, for all candidates at once
        _, uv, _ = self._camera(fov)
        uv_b = uv[: self.n_check]
        vb = np.concatenate([uv_b[None] * s[:, None, None], np.ones((len(s), self.n_check, 1))], axis=2)
        vb /= np.linalg.norm(vb, axis=2, keepdims=True)
        sky = np.einsum("mji,mnj->mni", R_all, vb)
        chord = 2.0 * np.sin(0.5 * self.radius * s.max() / f0)
        d_sky, i_sky = stars.tree.query(sky.reshape(-1, 3), k=1, distance_upper_bound=chord)
        hit = np.where(np.isfinite(d_sky), i_sky, -1).reshape(len(s), self.n_check)
        hit = np.sort(hit, axis=1)
        n_hit = ((hit[:, 1:] != hit[:, :-1]) & (hit[:, 1:] >= 0)).sum(axis=1) + (hit[:, 0] >= 0)
        # hypotheses tested up to each candidate: those of the earlier and the same detected patterns
        n_trials_at = n_before + np.searchsorted(generated, ci, side="right")
        for m in np.flatnonzero(n_hit >= 5):
            n_trials = int(n_trials_at[m])
            if time.perf_counter() > self.deadline:
                self.timed_out = True
                return None
            lens = cam if self.lens is not None else cam.replace(focal_length_px=f0 / s[m])
            res = self._verify(R_all[m], lens, pats[m], n_trials)
            if res is not None:
                if log.isEnabledFor(logging.DEBUG):  # (its FOV is computed on access)
                    log.debug("accepted a hypothesis of %d: combination %s, FOV %.3f deg", n_trials, combos[ci[m]],
                              res.fov_deg)
                return res
        return None

    def _verify(self, R, lens, pattern, n_trials):
        """Verify one hypothesis on the whole field; the refined SolveResult, or None to go on searching."""
        det_xy, tree = self.det_xy, self.tree
        stars, rows_map = self.stars.blend(self.blend_px / lens.focal_length_px) if self.blend_px > 0 else (
            self.stars, np.arange(len(self.stars)))
        fixed_rows = rows_map[pattern]
        rows, pred = predict_stars(stars, R, lens)
        pi, dj, dd = match_stars(pred, det_xy, self.radius, det_tree=tree)
        if len(pi) < 5:
            return None
        first = (R, rows, pred, pi, dj)
        test = self._test(rows, pred, pi, dj, fixed_rows, n_trials, dd)
        if not test[0]:
            # re-solve on every match, with enough of them the focal length too (the pattern's scale is one
            # chord's: off by the centroid errors, which widens the residuals and with them the match radius of the
            # test), then verify again
            if self.lens is None and len(pi) >= self.min_matches:  # enough matches: the test failed on the radius
                R2, lens2, _, _ = fit_camera(det_xy[dj], stars.vectors[rows[pi]], R, lens, fit_focal=True,
                                             fit_distortion=False, clip=np.inf)
            else:
                R2, _, _ = solve_attitude(lens.pixels_to_vectors(det_xy[dj]), stars.vectors[rows[pi]], clip=np.inf)
                lens2 = lens
            rows2, pred2 = predict_stars(stars, R2, lens2)
            pi2, dj2, dd2 = match_stars(pred2, det_xy, self.radius, det_tree=tree)
            if len(pi2) >= len(pi):
                first, lens = (R2, rows2, pred2, pi2, dj2), lens2
                test = self._test(rows2, pred2, pi2, dj2, fixed_rows, n_trials, dd2)
        ok, k, n_pred, pf, why, radius, n_fixed, pi_r, dj_r = test
        R, rows, pred = first[:3]
        if (k, -pf) > (self.best[0], -self.best[2]):
            self.best = (k, n_pred, pf, why)
        if not ok:
            return None
        if not self.refine:
            inl = np.ones(k, dtype=bool)
            return result_from_fit(R, lens, det_xy[dj_r], self.det_index[dj_r], rows[pi_r], stars, inl,
                                   det_xy[dj_r] - pred[pi_r], radius, len(rows), len(det_xy), n_trials, n_fixed,
                                   self.min_matches, self.false_alarm, self.t0, self.n_hyp)
        mask = None if self.fit_mask is None else np.asarray(self.fit_mask, dtype=bool)
        if set(self.track_kw) <= set(_TRACK_DEFAULTS):
            out = self._refine(first, lens, stars, n_trials, mask)
        else:  # other options of `track`: let it refine
            out = self._track(R, lens, mask, n_trials)
        if out is None:
            return None
        res, rows_f, pred_f, pi_f, dj_f, r_f = out
        rms = float(np.hypot(*res.rms_px))
        pf_local = self._local_p(rows_f, pred_f, pi_f, dj_f, fixed_rows, n_trials, r_f)
        if rms > self.max_rms or pf_local > self.false_alarm:
            why = (f"RMS residual {rms:.3g} px above `max_rms_px`={self.max_rms:g}: chance matches, or centroids "
                   "noisier than that; streaked stars want a smear-aware estimator such as `mle` with `smear_px`"
                   if rms > self.max_rms else f"local false-match probability {pf_local:.3g}")
            log.debug("refined hypothesis rejected: %s", why)
            if res.n_matches >= self.best[0]:  # the best hypothesis so far failed here: say why
                self.best = (res.n_matches, res.n_predicted, max(pf_local, res.p_false), f" ({why})")
            return None
        return res

    def _test(self, rows, pred, pi, dj, fixed_rows, n_trials, dist):
        """The false-match tests of one match of a hypothesis: (passed, k, n_predicted, p, why, radius, n_fixed,
        pred_index, det_index) on the match at the radius the refinement will shrink to.

        (`pi`, `dj`, `dist`) is the match of `pred` at the full radius; the match at a smaller radius is its pairs
        closer than that (:func:`match_stars` pairs each prediction with its nearest detection and each
        detection with its nearest such prediction, neither of which depends on the radius)."""
        det_xy = self.det_xy
        k = len(pi)
        # the radius the refinement will shrink to (as :func:`track` does: 5 x the RMS residual, 1 px at least):
        # true matches stay inside it, chance matches spread over the whole match radius and do not
        rms = float(np.sqrt(np.mean(np.sum((det_xy[dj] - pred[pi]) ** 2, axis=1))))
        radius = min(self.radius, max(1.0, 5.0 * rms))
        if radius < self.radius:
            near = dist < radius
            pi, dj = pi[near], dj[near]
            k = len(pi)
        n_fixed = int(np.count_nonzero(_member(rows[pi], fixed_rows)))
        pf = false_match_probability(k, len(rows), len(det_xy), self.area, radius, n_fixed=n_fixed,
                                     n_trials=n_trials)
        why = ""
        if k >= self.min_matches and pf <= self.false_alarm:
            pf_local = self._local_p(rows, pred, pi, dj, fixed_rows, n_trials, radius)
            if pf_local > self.false_alarm:
                pf, why = pf_local, " (with the local detection density: stars clustered)"
        ok = k >= self.min_matches and pf <= self.false_alarm
        return ok, k, len(rows), pf, why, radius, n_fixed, pi, dj

    def _track(self, R, lens, mask, n_trials):
        """Refinement by :func:`track` (any of its options); the result and its final match, or None."""
        kw = dict(match_radius_px=self.radius, min_matches=self.min_matches, false_alarm=self.false_alarm,
                  blend_px=self.blend_px)
        kw.update(self.track_kw)
        cam = dict(lens=lens) if self.lens is not None else dict(focal_length_px=lens.focal_length_px)
        record = SearchRecord(n_trials=n_trials, n_fixed=4, n_hypotheses=self.n_hyp, t0=self.t0)
        res = track(self.xy, self.shape, R, stars=self.stars, fit_mask=mask, search=record, **cam, **kw)
        if not res.solved:
            log.debug("hypothesis refined but rejected: %s", res.reason)
            return None
        fl = res.lens
        stars_f = self.stars.blend(self.blend_px / fl.focal_length_px)[0] if self.blend_px > 0 else self.stars
        rows_f, pred_f = predict_stars(stars_f, res.rotation, fl)
        r_f = min(self.radius, max(1.0, 5.0 * float(np.hypot(*res.rms_px))))  # the radius of its last match
        pi_f, dj_f, _ = match_stars(pred_f, self.det_xy, r_f, det_tree=self.tree)
        return res, rows_f, pred_f, pi_f, dj_f, r_f

    def _refine(self, first, lens, stars, n_trials, mask):
        """:func:`track`'s predict-match-fit rounds (the same steps and options), started from the hypothesis'
        match `first` = (R, rows, pred, pred_index, det_index) at the full radius, which is its first round.

        Returns the SolveResult and the last match (rows, predicted xy, pred_index, det_index, radius), or None
        when it is not solved."""
        o = dict(_TRACK_DEFAULTS, **self.track_kw)
        det_xy, tree = self.det_xy, self.tree
        fit_focal, fit_distortion = bool(o["fit_focal"]), o["fit_distortion"]
        if self.lens is not None:
            fit_focal, fit_distortion = False, False
        elif not (lens.dist_coeffs is None and lens.pixel_pitch_um is None and lens.fx == lens.fy
                  and lens.shape == tuple(self.shape) and lens.cx == (self.shape[1] - 1) / 2.0
                  and lens.cy == (self.shape[0] - 1) / 2.0):  # as `track` builds it from the focal length alone
            lens = Camera(shape=tuple(self.shape), focal_length_px=float(lens.focal_length_px))
        mask = np.ones(len(det_xy), dtype=bool) if mask is None else mask[self.det_index]
        R, rows, pred, pi, dj = first
        radius = self.radius
        fit = last = dd = None
        for it in range(max(int(o["iterations"]), 1)):
            if it > 0:
                rows, pred = predict_stars(stars, R, lens)
                pi, dj, dd = match_stars(pred, det_xy, radius, det_tree=tree)
            if len(pi) < 3:
                return None
            order = np.argsort(dj)
            if last is not None and np.array_equal(dj[order], last[0]) and np.array_equal(rows[pi[order]], last[1]):
                at = last[2][np.searchsorted(last[0], dj)]
                fit = (rows, pi, dj, fit[3][at], fit[4][at], radius, pred)
                break
            last = (dj[order], rows[pi[order]], order)
            n = len(pi)
            ff = fit_focal and n >= o["min_focal"]
            fd = (n >= o["min_distortion"]) if fit_distortion is None else (
                bool(fit_distortion) and n >= o["min_distortion"])
            fm = mask[dj] if mask[dj].sum() >= 3 else None
            R, lens, inl, res = fit_camera(det_xy[dj], stars.vectors[rows[pi]], R, lens, fit_focal=ff,
                                           fit_distortion=fd, clip=o["clip"], clip_floor_px=o["clip_floor_px"],
                                           fit_mask=fm)
            fit = (rows, pi, dj, inl, res, radius, None)
            rms = float(np.sqrt(np.mean(np.sum(res[inl] ** 2, axis=1))))
            radius = min(self.radius, max(1.0, 5.0 * rms))
        rows, pi, dj, inl, res, radius, pred = fit
        out = result_from_fit(R, lens, det_xy[dj], self.det_index[dj], rows[pi], stars, inl, res, radius, len(rows),
                              len(det_xy), max(n_trials, 1), 4, self.min_matches, self.false_alarm, self.t0,
                              self.n_hyp)
        if not out.solved:
            log.debug("hypothesis refined but rejected: %s", out.reason)
            return None
        r_f = min(self.radius, max(1.0, 5.0 * float(np.hypot(*out.rms_px))))
        if pred is not None and r_f < radius:  # (rounding) the pairs of the last match closer than r_f (see _test)
            near = dd < r_f
            pi, dj, radius = pi[near], dj[near], r_f
        elif pred is None or r_f != radius:  # the rounds ran out: match the final solution
            rows, pred = predict_stars(stars, R, lens)
            pi, dj, _ = match_stars(pred, det_xy, r_f, det_tree=tree)
            radius = r_f
        return out, rows, pred, pi, dj, radius

    def _local_p(self, rows, pred, pi, dj, fixed_rows, n_trials, radius):
        matched = np.full(len(rows), -1, dtype=np.int64)
        matched[pi] = dj
        fixed = _member(rows, fixed_rows) & (matched >= 0)
        return local_false_match_probability(pred, self.det_xy, radius, self.local_r, matched_det=matched,
                                             fixed=fixed, area_px=self.area, n_trials=n_trials, det_tree=self.tree,
                                             threshold=self.false_alarm)
