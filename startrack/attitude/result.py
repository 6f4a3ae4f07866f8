"""The result of an identification or attitude solve (:class:`SolveResult`), and the catalogue it predicts."""

from __future__ import annotations

__all__ = ["SolveResult", "predict_catalogue", "not_solved", "result_from_fit"]

import dataclasses
import logging
import time

import numpy as np

from startrack.attitude.matching import false_match_probability, predict_stars
from startrack.attitude.reference import ReferenceStars, reference_stars
from startrack.attitude.wcs import check_solved, pixel_to_radec, radec_to_pixel, to_wcs
from startrack.camera import Camera
from startrack.sky import angular_separation
from startrack.sky.rotations import radecroll_from_matrix
from startrack.table import Table
from startrack.units import RAD_PER_ARCSEC

log = logging.getLogger(__name__)


class _Deferred:
    """A field value computed on first access: `fn()` (see :class:`_LazyField`)."""

    __slots__ = ("fn",)

    def __init__(self, fn):
        self.fn = fn


class _LazyField:
    """A dataclass field whose value may be given as a :class:`_Deferred`, computed (once) when first read.

    The value lives in the instance's ``__dict__`` under ``_lazy_<name>``; reading it before anything was set
    gives the default (`empty` is called for a fresh default, like a default factory). The dataclass passes
    the descriptor itself as the default to ``__init__``.
    """

    def __init__(self, default=None, empty=None):
        self.default, self.empty = default, empty

    def __set_name__(self, owner, name):
        self.key = "_lazy_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        d = obj.__dict__
        v = d.get(self.key, self)
        if v is self:
            v = self.empty() if self.empty is not None else self.default
            d[self.key] = v
        elif isinstance(v, _Deferred):
            v = v.fn()
            d[self.key] = v
        return v

    def __set__(self, obj, value):
        if value is self:  # the dataclass default: resolved on read
            obj.__dict__.pop(self.key, None)
        else:
            obj.__dict__[self.key] = value


def _lazy(default=None, empty=None):
    """A dataclass field with a :class:`_LazyField` (the default is the descriptor itself, resolved on read)."""
    return dataclasses.field(default=_LazyField(default, empty))


@dataclasses.dataclass
class SolveResult:
    """Result of a star identification / attitude solve. Failure is data: check `solved`.

    Attributes
    ----------
    solved : bool
        True when an attitude was found with a false-match probability below
        the threshold.
    reason : str
        Why not (or "solved").
    ra_deg, dec_deg, roll_deg : float
        Boresight RA, Dec (J2000 / ICRS) and roll (tetra3 convention), degrees; NaN if not solved.
    fov_deg : float
        True horizontal field of view (outer pixel edges, distortion included), degrees.
    focal_length_px, k1 : float
        Fitted focal length (px) and radial distortion term (OpenCV k1).
    rms_arcsec : float
        RMS angular residual of the stars in the fit, arcsec.
    rms_px : (float, float)
        RMS residual per axis (x, y) of the stars in the fit, pixels.
    n_matches : int
        Catalogue stars matched to a detection within the match radius.
    n_fit : int
        Matched stars in the final fit (not flagged, not rejected as outliers).
    n_detections, n_predicted : int
        Detections used; catalogue stars predicted on the frame.
    p_false : float
        False-match probability of the solution (binomial tail times trials).
    matches : Table
        One row per matched star: ``det_index`` (row of the input detections),
        ``cat_id``, ``mag``, ``x``, ``y`` (detected), ``x_pred``, ``y_pred``,
        ``dx_px``, ``dy_px`` (detected minus predicted), ``residual_arcsec``,
        ``inlier``.
    rotation : ndarray (3, 3) or None
        Attitude matrix, ``v_cam = R @ v_icrs``.
    shape : (int, int)
        Frame (H, W).
    principal_point : (float, float)
    epoch : float
        Catalogue epoch used.
    n_hypotheses : int
        Attitude hypotheses tested.
    time_s : float
        Solve time, seconds.
    ref_vectors : ndarray (n_matches, 3) or None
        ICRS unit vectors of the matched catalogue stars, rows as `matches`
        (what :func:`calibrate_camera` fits; not in :meth:`to_dict`).
    velocity_kms : tuple of 3 floats or None
        Observer's barycentric velocity (km/s, ICRS axes) for which the
        catalogue was moved to apparent directions (stellar aberration,
        :mod:`startrack.sky.aberration`); None when aberration was not
        corrected. With it, `rotation` is the camera's orientation and
        :meth:`pixel_to_radec` still gives catalogue (astrometric) positions.

    Notes
    -----
    A solve fills `ra_deg`, `dec_deg`, `roll_deg`, `fov_deg`, `rms_arcsec`
    and `matches` on first access (from the fit the result was made of; the
    same values), so a caller that needs only the attitude does not pay for
    them. Pickling and copying compute them first.
    """

    solved: bool
    reason: str
    ra_deg: float = _lazy(float("nan"))
    dec_deg: float = _lazy(float("nan"))
    roll_deg: float = _lazy(float("nan"))
    fov_deg: float = _lazy(float("nan"))
    focal_length_px: float = float("nan")
    k1: float = float("nan")
    rms_arcsec: float = _lazy(float("nan"))
    rms_px: tuple = (float("nan"), float("nan"))
    n_matches: int = 0
    n_fit: int = 0
    n_detections: int = 0
    n_predicted: int = 0
    p_false: float = 1.0
    matches: Table = _lazy(empty=lambda: Table({}))
    rotation: np.ndarray | None = None
    shape: tuple = (0, 0)
    principal_point: tuple = (float("nan"), float("nan"))
    epoch: float = 2000.0
    n_hypotheses: int = 0
    time_s: float = 0.0
    ref_vectors: np.ndarray | None = None
    velocity_kms: tuple | None = None

    def __bool__(self) -> bool:
        return bool(self.solved)

    def __getstate__(self):
        # the fields computed on access are computed for pickling and copying
        for f in _LAZY_FIELDS:
            getattr(self, f)
        return self.__dict__.copy()

    @property
    def lens(self) -> Camera | None:
        """The fitted camera (None if not solved).

        A :class:`startrack.camera.Camera` of the frame's shape with focal length
        `focal_length_px`, the principal point and OpenCV ``dist_coeffs``
        ``(k1, 0, 0, 0)``; it can be given back as ``lens=`` to
        :func:`identify`, :func:`track` or :func:`calibrate_camera`.
        """
        if not self.solved:
            return None
        return Camera(shape=tuple(self.shape), focal_length_px=self.focal_length_px,
                      principal_point=self.principal_point, dist_coeffs=[self.k1, 0.0, 0.0, 0.0])

    def camera(self) -> Camera | None:
        """The fitted camera (the same as :attr:`lens`; None if not solved)."""
        return self.lens

    def pixel_to_radec(self, x, y):
        """(RA, Dec), degrees, astrometric ICRS at the frame epoch, of pixels (x, y).

        See :func:`startrack.attitude.wcs.pixel_to_radec`; SolveError for a result that is not solved.
        """
        return pixel_to_radec(self, x, y)

    def radec_to_pixel(self, ra_deg, dec_deg):
        """Pixels (x, y) of sky positions (degrees); the inverse of :meth:`pixel_to_radec`.

        Raises SolveError for a result that is not solved.
        """
        return radec_to_pixel(self, ra_deg, dec_deg)

    def to_wcs(self, *, sip_order: int = 5):
        """The solution as an ``astropy.wcs.WCS`` (TAN-SIP; see :func:`startrack.attitude.wcs.to_wcs`; needs astropy).

        Raises SolveError for a result that is not solved.
        """
        check_solved(self)
        return to_wcs(self, sip_order=sip_order)

    def to_dict(self, *, matches: bool = True) -> dict:
        """Plain Python types for ``json.dumps``; NaN becomes None."""

        def num(v):
            v = float(v)
            return v if np.isfinite(v) else None

        d = {
            "solved": bool(self.solved),
            "reason": self.reason,
            "ra_deg": num(self.ra_deg),
            "dec_deg": num(self.dec_deg),
            "roll_deg": num(self.roll_deg),
            "fov_deg": num(self.fov_deg),
            "focal_length_px": num(self.focal_length_px),
            "k1": num(self.k1),
            "rms_arcsec": num(self.rms_arcsec),
            "rms_px": [num(self.rms_px[0]), num(self.rms_px[1])],
            "n_matches": int(self.n_matches),
            "n_fit": int(self.n_fit),
            "n_detections": int(self.n_detections),
            "n_predicted": int(self.n_predicted),
            "p_false": float(self.p_false),
            "shape": [int(s) for s in self.shape],
            "principal_point": [num(self.principal_point[0]), num(self.principal_point[1])],
            "epoch": float(self.epoch),
            "n_hypotheses": int(self.n_hypotheses),
            "time_s": float(self.time_s),
            "rotation": None if self.rotation is None else np.asarray(self.rotation).tolist(),
            "velocity_kms": None if self.velocity_kms is None else [float(c) for c in self.velocity_kms],
        }
        if matches:
            rows = []
            m = self.matches
            for i in range(len(m)):
                row = {}
                for c in m.colnames:
                    v = m[c][i]
                    if isinstance(v, (np.bool_, bool)):
                        row[c] = bool(v)
                    elif np.issubdtype(np.asarray(v).dtype, np.integer):
                        row[c] = int(v)
                    else:
                        row[c] = num(v)
                rows.append(row)
            d["matches"] = rows
        return d


_LAZY_FIELDS = ("ra_deg", "dec_deg", "roll_deg", "fov_deg", "rms_arcsec", "matches")


def predict_catalogue(result: SolveResult, stars: ReferenceStars | None = None, *, mag_limit=None) -> Table:
    """Catalogue stars that land on the frame under a solution: ``cat_id``, ``mag``, ``x``, ``y`` (px).

    `stars` defaults to the BSC at the result's epoch (V <= `mag_limit`, default 6.5).
    """
    if not result.solved:
        return Table({"cat_id": np.zeros(0, np.int64), "mag": np.zeros(0), "x": np.zeros(0), "y": np.zeros(0)})
    if stars is None:
        stars = reference_stars(mag_limit=6.5 if mag_limit is None else mag_limit, epoch=result.epoch)
        if result.velocity_kms is not None:
            stars = stars.aberrated(result.velocity_kms)
    rows, xy = predict_stars(stars, np.asarray(result.rotation), result.lens)
    return Table({"cat_id": stars.ids[rows], "mag": stars.mag[rows], "x": xy[:, 0], "y": xy[:, 1]})


def not_solved(reason: str, **kw) -> SolveResult:
    """A :class:`SolveResult` that says "not solved" and why (`reason`; `kw` sets the other fields); logged at INFO."""
    log.info("not solved: %s", reason)
    return SolveResult(False, reason, **kw)


def result_from_fit(R, lens: Camera, det_xy, det_index, ref_rows, stars: ReferenceStars, inl, res, radius, n_pred,
                    n_det, n_trials, n_fixed, min_matches, false_alarm, t0, n_hyp) -> SolveResult:
    """Assemble a :class:`SolveResult` from a fit of matched stars, with its false-match probability and verdict.

    Parameters
    ----------
    R : ndarray (3, 3)
        Fitted attitude.
    lens : Camera
        Fitted camera.
    det_xy : ndarray (n, 2)
        Detected (x, y) of the matched stars, px.
    det_index : ndarray of int (n,)
        Their rows in the caller's detections.
    ref_rows : ndarray of int (n,)
        Their rows in `stars`.
    stars : ReferenceStars
    inl : ndarray of bool (n,)
        Stars in the final fit.
    res : ndarray (n, 2)
        Detected minus predicted, px.
    radius : float
        Match radius, px.
    n_pred, n_det : int
        Catalogue stars predicted on the frame; detections.
    n_trials, n_fixed : int
        Hypotheses tested and matches true by construction (:func:`false_match_probability`).
    min_matches : int
        Fewest matches for a solution.
    false_alarm : float
        Largest accepted false-match probability.
    t0 : float
        ``time.perf_counter()`` at the start of the solve.
    n_hyp : int
        Hypotheses tested, as reported.
    """
    ref_vectors = stars.vectors[ref_rows]
    memo = {}

    def angles():  # the matched stars' angular residuals, arcsec (on first access of a field that needs them)
        if "ang" not in memo:
            memo["ang"] = angular_separation(lens.pixels_to_vectors(det_xy), ref_vectors @ R.T) / RAD_PER_ARCSEC
        return memo["ang"]

    def match_table():
        pred_xy = det_xy - res
        return Table(
            {
                "det_index": np.asarray(det_index, dtype=np.int64),
                "cat_id": stars.ids[ref_rows],
                "mag": stars.mag[ref_rows],
                "x": det_xy[:, 0],
                "y": det_xy[:, 1],
                "x_pred": pred_xy[:, 0],
                "y_pred": pred_xy[:, 1],
                "dx_px": res[:, 0],
                "dy_px": res[:, 1],
                "residual_arcsec": angles(),
                "inlier": np.asarray(inl, dtype=bool),
            }
        )

    n_in = int(np.count_nonzero(inl))
    n_match = len(det_xy)
    p_false = false_match_probability(n_match, n_pred, n_det, lens.shape[0] * lens.shape[1], radius,
                                      n_fixed=n_fixed, n_trials=n_trials)

    def radecroll(i):
        if "radecroll" not in memo:
            memo["radecroll"] = radecroll_from_matrix(R)
        return memo["radecroll"][i]

    solved = n_match >= min_matches and p_false <= false_alarm and n_in >= 3
    if solved:
        reason = "solved"
    elif n_match < min_matches:
        reason = f"only {n_match} catalogue stars matched; at least `min_matches`={min_matches} are needed"
    elif n_in < 3:
        reason = f"only {n_in} matched stars are usable for the fit (the others are flagged or outliers)"
    else:
        reason = f"false-match probability {p_false:.3g} is above `false_alarm`={false_alarm:g}"
    rms_px = (float(np.sqrt(np.mean(res[inl, 0] ** 2))), float(np.sqrt(np.mean(res[inl, 1] ** 2)))) if n_in else (
        float("nan"), float("nan"))
    rms_arcsec = _Deferred(lambda: float(np.sqrt(np.mean(angles()[inl] ** 2)))) if n_in else float("nan")
    kw = dict(
        ra_deg=_Deferred(lambda: radecroll(0)), dec_deg=_Deferred(lambda: radecroll(1)),
        roll_deg=_Deferred(lambda: radecroll(2)), fov_deg=_Deferred(lambda: lens.fov_deg(distortion=True)),
        focal_length_px=lens.focal_length_px, k1=lens.k1, rms_arcsec=rms_arcsec, rms_px=rms_px,
        n_matches=n_match, n_fit=n_in, n_detections=n_det, n_predicted=int(n_pred), p_false=p_false,
        matches=_Deferred(match_table),
        rotation=R, shape=tuple(lens.shape), principal_point=(lens.cx, lens.cy), epoch=stars.epoch,
        n_hypotheses=n_hyp, time_s=time.perf_counter() - t0, ref_vectors=ref_vectors,
        velocity_kms=getattr(stars, "velocity_kms", None),
    )
    if not solved:
        log.info("not solved: %s", reason)
    return SolveResult(solved, reason, **kw)
