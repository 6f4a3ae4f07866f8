"""The full-frame pipeline: a detector frame in, a star table (pixels, flux, flags, angles) out.

:func:`process_frame` joins the four stages of ``ARCHITECTURE.md``:

1. background and noise (:mod:`startrack.detect`, global or local),
2. acquisition (maximum search and ROIs on the maxima) or tracking (ROIs on
   the pixels holding predicted positions),
3. centroiding of the ``(n, k, k)`` ROI batch with any registered estimator
   (default ``cog_lut``, the paper's full correction, Eq. 28),
4. pixels to angles and unit vectors with a :class:`~startrack.camera.Camera`.

With a truth table it also matches detections to true stars and reports the
errors in pixels and arcsec, the ROI offset (paper Fig. 6d) and completeness.

Units: positions (x, y) in pixels (column, row; 0-based, integers at pixel
centres); fluxes in electrons above background; angles in radians;
``err_arcsec`` in arcsec.
"""

from __future__ import annotations

__all__ = ['process_frame', 'process_frames', 'match_to_truth', 'accuracy', 'table_records', 'STAR_COLUMNS']

import inspect
import logging
import time

import numpy as np

from startrack._validate import check_choice, check_nonnegative, check_odd_roi, check_positive, check_sigma_psf
from startrack.acquire import core as detect
from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.flags import EXCLUDE_SCORING, Flag
from startrack.table import Table, to_jsonable
from startrack.units import ARCSEC_PER_RAD

log = logging.getLogger(__name__)

#: columns of every star table, in order (camera and truth columns follow when present)
STAR_COLUMNS = ("x", "y", "flux_e", "peak", "snr", "roi_sum_e", "roi_x", "roi_y", "flags")
CAMERA_COLUMNS = ("phi_x", "phi_y", "ux", "uy", "uz")
TRUTH_COLUMNS = ("truth_id", "truth_x", "truth_y", "truth_flux_e", "err_x", "err_y", "roi_offset")


_ESTIMATOR_CACHE: dict = {}
_ESTIMATOR_CACHE_SIZE = 32


# -- helpers ------------------------------------------------------------------------------
def _as_frame(frame):
    """A 2-D real frame; RGB(A) become grey by :func:`startrack.io.to_grey` (mean of R, G, B)."""
    from startrack.io.frames import to_grey

    arr = np.asarray(frame)
    orig_dtype = arr.dtype
    if arr.ndim == 3 and arr.shape[2] in (1, 3, 4):
        arr = to_grey(arr)
    if arr.ndim != 2:
        raise FrameError(
            f"`frame` must be 2-D, or an RGB/RGBA image (H, W, 3|4) that becomes grey; got shape {arr.shape}"
        )
    if arr.dtype == np.bool_:
        arr = arr.astype(np.uint8)
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise FrameError(f"`frame` must hold real numbers (integer or float), got dtype {arr.dtype}")
    return arr, orig_dtype


def _typical(value) -> float:
    """A scalar, or the median of a map on a 16-px grid (cheap; for the table's meta)."""
    if np.ndim(value) == 0:
        return float(value)
    return float(np.median(np.asarray(value)[8::16, 8::16]))


def _settings_key(name, settings):
    parts = []
    for k in sorted(settings):
        v = settings[k]
        if isinstance(v, (int, float, str, bool, type(None))):
            parts.append((k, v))
        elif isinstance(v, tuple) and all(isinstance(e, (int, float)) for e in v):  # e.g. (sigma_x, sigma_y)
            parts.append((k, v))
        else:
            parts.append((k, ("id", id(v))))
    return (name, tuple(parts))


def _make_estimator(estimator, *, sigma_psf, roi, read_noise_e, lut, extra):
    """An estimator from a name or callable, given only the settings it accepts.

    Names are looked up in the registry; ``sigma_psf``, ``roi``,
    ``read_noise_e`` and ``lut`` are passed when the estimator's factory takes
    them. Instances are cached per settings (building a model LUT is not free).
    """
    from startrack.centroid import CENTROIDERS, get_centroider

    if not isinstance(estimator, str):
        if callable(estimator) and hasattr(estimator, "with_flags"):
            return estimator
        return get_centroider(estimator)
    if estimator not in CENTROIDERS:
        return get_centroider(estimator)  # raises, listing the known names
    factory = CENTROIDERS[estimator]
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    takes_rois_first = bool(params) and next(iter(params)) == "rois"
    settings = {}
    if isinstance(sigma_psf, tuple) and not getattr(factory, "accepts_sigma_pair", False):
        sigma_psf = _round_sigma(sigma_psf)  # estimators without an elliptical model get the geometric mean
    if not takes_rois_first:
        offered = {"sigma_psf": sigma_psf, "roi": roi, "read_noise_e": read_noise_e}
        if lut is not None:
            offered["lut"] = lut
        for k, v in offered.items():
            if k in params and v is not None:
                settings[k] = v
    if lut is not None and "lut" not in settings:
        raise ParameterError(f"`lut` was given but estimator {estimator!r} takes no LUT")
    settings.update(extra or {})
    key = _settings_key(estimator, settings)
    est = _ESTIMATOR_CACHE.get(key)
    if est is None:
        est = get_centroider(estimator, **settings)
        if len(_ESTIMATOR_CACHE) >= _ESTIMATOR_CACHE_SIZE:
            _ESTIMATOR_CACHE.pop(next(iter(_ESTIMATOR_CACHE)))
        _ESTIMATOR_CACHE[key] = est
    return est


def _resolve_lut(lut, sigma_psf=None):
    """A LUT object as given, or loaded from a file path / shipped name by ``calibration.load_lut``.

    For a LUT family (e.g. the shipped ``cog_roi3``) the member for `sigma_psf` is taken.
    """
    if lut is None or not isinstance(lut, (str, bytes)) and not hasattr(lut, "__fspath__"):
        return lut
    from startrack import lut as calibration

    loader = getattr(calibration, "load_lut", None)
    if loader is None:  # pragma: no cover - older calibration module
        raise ParameterError(f"`lut` {str(lut)!r}: loading LUT files needs startrack.calibration.load_lut")
    try:
        takes_sigma = "sigma_psf" in inspect.signature(loader).parameters
    except (TypeError, ValueError):  # pragma: no cover
        takes_sigma = False
    return loader(lut, sigma_psf=sigma_psf) if takes_sigma and sigma_psf is not None else loader(lut)


def _round_sigma(sigma):
    """A float sigma: the geometric mean sqrt(sigma_x sigma_y) of a pair, a float as it is (None stays None)."""
    if isinstance(sigma, tuple):
        return float(np.sqrt(sigma[0] * sigma[1]))
    return sigma


def _resolve_sigma(sigma_psf, frame, saturation=None, elliptical=False):
    """sigma_psf as a float, a pair (sigma_x, sigma_y), or None, fitting it on the frame for "auto".

    "auto" (``psf_fit.estimate_sigma``) gives the geometric mean of the fitted
    sigma_x and sigma_y, or with `elliptical` the pair itself.
    """
    if isinstance(sigma_psf, str):
        if sigma_psf != "auto":
            raise ParameterError(f"`sigma_psf` must be a number > 0 or 'auto', got {sigma_psf!r}")
        try:
            from startrack.pipeline.sigma import estimate_sigma
        except ImportError:  # pragma: no cover - psf_fit is part of the package
            raise ParameterError("`sigma_psf`='auto' needs startrack.psf_fit.estimate_sigma, which is not available") from None
        sx, sy, info = estimate_sigma(frame, saturation=saturation)
        s = float(np.sqrt(sx * sy))
        if not np.isfinite(s) or s <= 0:
            raise ParameterError(f"`sigma_psf`='auto' could not estimate the PSF width from this frame (got {s!r})")
        keep = {k: info[k] for k in ("n_fit", "n_candidates", "spread_x", "spread_y", "elongation") if k in info}
        if elliptical:
            s = check_sigma_psf("sigma_psf", (sx, sy))
        return s, {"sigma_x": float(sx), "sigma_y": float(sy), **keep}
    if sigma_psf is not None:
        return check_sigma_psf("sigma_psf", sigma_psf), None
    return None, None


def _check_truth(truth):
    if truth is None:
        return None
    if not isinstance(truth, Table):
        try:
            truth = Table(dict(truth))
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"`truth` must be a Table with columns x, y, got {type(truth).__name__}") from exc
    missing = [c for c in ("x", "y") if c not in truth]
    if missing:
        raise ParameterError(f"`truth` table lacks required column(s) {missing}; it has {truth.colnames}")
    return truth


def _empty_table(camera, truth, mode, meta):
    cols = {c: np.zeros(0) for c in STAR_COLUMNS}
    for c in ("roi_x", "roi_y", "flags"):
        cols[c] = np.zeros(0, dtype=np.int64)
    if mode == "tracking":
        cols["pred_index"] = np.zeros(0, dtype=np.int64)
    if camera is not None:
        cols.update({c: np.zeros(0) for c in CAMERA_COLUMNS})
    if truth is not None:
        cols.update({c: np.zeros(0) for c in TRUTH_COLUMNS})
        cols["truth_id"] = np.zeros(0, dtype=np.int64)
        cols["roi_offset"] = np.zeros(0, dtype=np.int64)
        if camera is not None:
            cols["err_arcsec"] = np.zeros(0)
    t = Table(cols, meta)
    if truth is not None:
        n_truth = int(np.count_nonzero(_truth_in_frame(truth, meta.get("shape"))))
        t.meta.update({"n_truth": n_truth, "n_matched": 0, "completeness": 0.0 if n_truth else float("nan")})
    return t


def _truth_in_frame(truth, shape):
    tx = np.asarray(truth["x"], dtype=float)
    ty = np.asarray(truth["y"], dtype=float)
    ok = np.isfinite(tx) & np.isfinite(ty)
    if shape is not None:
        h, w = shape
        with np.errstate(invalid="ignore"):
            ok &= (tx >= -0.5) & (tx <= w - 0.5) & (ty >= -0.5) & (ty <= h - 0.5)
    if "flags" in truth:
        ok &= (np.asarray(truth["flags"]).astype(np.int64) & int(Flag.OUTSIDE_FRAME)) == 0
    return ok


# -- truth ----------------------------------------------------------------------------------
def match_to_truth(xy, truth, *, radius: float = 2.0, shape=None):
    """Mutual-nearest matching of measured positions to true ones.

    Parameters
    ----------
    xy : ndarray of shape (n, 2)
        Measured (x, y) positions, pixels (NaN rows never match).
    truth : Table
        With columns ``x``, ``y`` (pixels).
    radius : float
        Largest distance of a match, pixels.
    shape : (H, W), optional
        Only truth stars whose centre is on a frame of this shape count.

    Returns
    -------
    det_to_truth : ndarray of int64 (n,)
        Row of `truth` matched to each measurement, -1 for none.
    found : ndarray of bool (len(truth),)
        True for truth rows that were matched.
    usable : ndarray of bool (len(truth),)
        Truth rows that count for completeness (on the frame, not OUTSIDE_FRAME).
    """
    from scipy.spatial import cKDTree

    truth = _check_truth(truth)
    check_positive("radius", radius)
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = len(xy)
    usable = _truth_in_frame(truth, shape)
    tidx = np.flatnonzero(usable)
    det_to_truth = np.full(n, -1, dtype=np.int64)
    found = np.zeros(len(truth), dtype=bool)
    fin = np.all(np.isfinite(xy), axis=1)
    if n == 0 or len(tidx) == 0 or not fin.any():
        return det_to_truth, found, usable
    txy = np.stack([np.asarray(truth["x"], float)[tidx], np.asarray(truth["y"], float)[tidx]], axis=1)
    didx = np.flatnonzero(fin)
    dtree = cKDTree(xy[didx])
    ttree = cKDTree(txy)
    d1, near_t = ttree.query(xy[didx], distance_upper_bound=radius)  # detection -> truth
    d2, near_d = dtree.query(txy, distance_upper_bound=radius)  # truth -> detection
    ok = np.isfinite(d1)
    mutual = np.zeros(len(didx), dtype=bool)
    mutual[ok] = near_d[near_t[ok]] == np.flatnonzero(ok)
    det_to_truth[didx[mutual]] = tidx[near_t[mutual]]
    found[det_to_truth[det_to_truth >= 0]] = True
    return det_to_truth, found, usable


def _add_truth(stars, truth, camera, radius, shape):
    xy = stars.xy()
    fallback = ~np.all(np.isfinite(xy), axis=1)
    xy[fallback] = np.stack([stars["roi_x"], stars["roi_y"]], axis=1)[fallback]
    d2t, found, usable = match_to_truth(xy, truth, radius=radius, shape=shape)
    m = d2t >= 0
    n = len(stars)
    tx = np.full(n, np.nan)
    ty = np.full(n, np.nan)
    tf = np.full(n, np.nan)
    tid = np.full(n, -1, dtype=np.int64)
    tx[m] = np.asarray(truth["x"], float)[d2t[m]]
    ty[m] = np.asarray(truth["y"], float)[d2t[m]]
    if "flux_e" in truth:
        tf[m] = np.asarray(truth["flux_e"], float)[d2t[m]]
    ids = np.asarray(truth["id"]) if "id" in truth else np.arange(len(truth))
    tid[m] = ids[d2t[m]].astype(np.int64)
    stars["truth_id"] = tid
    stars["truth_x"] = tx
    stars["truth_y"] = ty
    stars["truth_flux_e"] = tf
    stars["err_x"] = stars["x"] - tx
    stars["err_y"] = stars["y"] - ty
    off = np.full(n, -1, dtype=np.int64)
    off[m] = detect.roi_offsets(stars["roi_x"][m], stars["roi_y"][m], tx[m], ty[m])
    stars["roi_offset"] = off
    if camera is not None:
        err = np.full(n, np.nan)
        good = m & np.all(np.isfinite(stars.xy()), axis=1)
        if good.any():
            ang = camera.angle_between(stars.xy()[good], np.stack([tx[good], ty[good]], axis=1))
            err[good] = ang * ARCSEC_PER_RAD
        stars["err_arcsec"] = err
    stars["flags"] = stars["flags"] | np.where(m, 0, int(Flag.UNMATCHED))
    n_truth = int(np.count_nonzero(usable))
    stars.meta["n_truth"] = n_truth
    stars.meta["n_matched"] = int(np.count_nonzero(found))
    stars.meta["completeness"] = float(np.count_nonzero(found) / n_truth) if n_truth else float("nan")
    stars.meta["truth_found"] = found
    stars.meta["truth_usable"] = usable
    return stars


def accuracy(stars, *, flux_range=None, exclude_flags=int(EXCLUDE_SCORING)):
    """Summary of a star table made with truth: RMS errors, completeness, ROI offsets.

    Parameters
    ----------
    stars : Table
        Output of :func:`process_frame` with `truth`.
    flux_range : (float, float), optional
        Only stars whose true flux (e-) lies in [lo, hi) (needs ``truth_flux_e``).
    exclude_flags : int
        Matched stars with any of these bits are left out of the RMS.

    Returns
    -------
    dict
        ``n`` (stars in the RMS), ``rms_x``, ``rms_y`` (px, per axis),
        ``rms_arcsec`` (radial, when the table has ``err_arcsec``),
        ``completeness`` (whole frame, from the table's meta), ``wrong_roi``
        (fraction of matches with ROI offset >= 1).
    """
    if "err_x" not in stars:
        raise ParameterError("`stars` has no truth columns (err_x ...); run process_frame with `truth`")
    m = np.asarray(stars["truth_id"]) >= 0
    m &= (np.asarray(stars["flags"]).astype(np.int64) & int(exclude_flags)) == 0
    if flux_range is not None:
        f = np.asarray(stars["truth_flux_e"], float)
        m &= (f >= flux_range[0]) & (f < flux_range[1])
    ex = np.asarray(stars["err_x"])[m]
    ey = np.asarray(stars["err_y"])[m]
    fin = np.isfinite(ex) & np.isfinite(ey)
    ex, ey = ex[fin], ey[fin]
    out = {
        "n": int(len(ex)),
        "rms_x": float(np.sqrt(np.mean(ex**2))) if len(ex) else float("nan"),
        "rms_y": float(np.sqrt(np.mean(ey**2))) if len(ey) else float("nan"),
        "completeness": float(stars.meta.get("completeness", float("nan"))),
        "wrong_roi": float(np.mean(np.asarray(stars["roi_offset"])[m][fin] >= 1)) if len(ex) else float("nan"),
    }
    if "err_arcsec" in stars:
        ea = np.asarray(stars["err_arcsec"])[m][fin]
        out["rms_arcsec"] = float(np.sqrt(np.mean(ea**2))) if len(ea) else float("nan")
    return out


# -- the pipeline -------------------------------------------------------------------------------
def process_frame(
    frame,
    *,
    estimator="cog_lut",
    roi: int = 3,
    sigma_psf=None,
    read_noise_e=None,
    camera=None,
    background: str = "global",
    threshold: float = 5.0,
    mode: str = "acquisition",
    predicted=None,
    lut=None,
    truth=None,
    gain_e_per_adu: float = 1.0,
    saturation=None,
    mask=None,
    estimator_settings=None,
    search_radius: int = 2,
    edge_margin: int = 0,
    match_radius: float = 2.0,
    hot_fraction: float = 0.05,
    background_options=None,
    elliptical_psf: bool = False,
) -> Table:
    """Find, centroid and measure every star of a frame.

    Parameters
    ----------
    frame : ndarray of shape (H, W), or (H, W, 3|4)
        Detector frame in ADU: uint8, uint16, other integers or float. An
        RGB or RGBA image becomes grey as the unweighted mean of R, G and B
        (:func:`startrack.io.to_grey`; alpha ignored). NaN and inf pixels are
        masked (stars touching them carry MASKED). Never modified.
    estimator : str or callable
        Registered estimator name (``sorted(startrack.CENTROIDERS)``), or an
        estimator object/callable keeping the contract. Default ``"cog_lut"``
        (CoG with full systematic-error correction, paper Eq. 28).
    roi : int
        ROI side k, odd >= 3 (default 3).
    sigma_psf : float, (float, float) or "auto", optional
        PSF radius sigma_g, pixels, for the estimators that need it and for
        the total-flux estimate; ``"auto"`` fits it on the frame's bright
        isolated stars (:func:`startrack.psf_fit.estimate_sigma`; the
        geometric mean of its sigma_x and sigma_y, or the pair with
        `elliptical_psf`; ``meta["sigma_psf_fit"]`` has the details). A pair
        (sigma_x, sigma_y) describes an elliptical, axis-aligned PSF: it goes
        to the estimators that model one (``mle``, ``lsq``, ``ilsqf``,
        ``cog_lut``: class attribute ``accepts_sigma_pair``); the others, and
        the flux estimate, get the geometric mean.
    read_noise_e : float, optional
        Pixel noise for the estimators that model it (e.g. ``mle``), e- RMS.
        Default: the measured background noise (read noise and background
        shot noise together, which is what remains after the background is
        subtracted).
    camera : Camera, optional
        Adds the angles ``phi_x``, ``phi_y`` (rad) and unit vectors ``ux``,
        ``uy``, ``uz`` of each star, and ``err_arcsec`` with `truth`.
    background : {"global", "local"}
        Median of the frame (:func:`startrack.detect.global_background`) or
        a smooth map of block medians (:func:`startrack.detect.local_background`)
        for frames with gradients.
    threshold : float
        Detection threshold: a maximum must exceed background + `threshold`
        x noise (default 5).
    mode : {"acquisition", "tracking"}
        Search the frame for maxima, or cut ROIs on the pixels that contain
        the `predicted` positions (no search).
    predicted : ndarray of shape (n, 2) or Table with x, y
        Predicted (x, y) positions for tracking, pixels.
    lut : Lut or str, optional
        LUT for ``cog_lut``: a :class:`~startrack.calibration.Lut`, or a
        file path / shipped name loaded by ``calibration.load_lut``.
    truth : Table, optional
        True stars (columns ``x``, ``y``; optional ``id``, ``flux_e``,
        ``flags``): adds matching, errors and completeness.
    gain_e_per_adu : float
        Electrons per ADU (default 1).
    saturation : float, optional
        Saturation level in ADU; default the dtype maximum of integer frames,
        none for float frames. ROIs with a pixel at or above it are SATURATED.
    mask : ndarray of bool of shape (H, W), optional
        True where a pixel must be ignored.
    estimator_settings : dict, optional
        More settings for the named estimator (override the ones above).
    search_radius : int
        Half-size of the maximum filter, px (default 2: a 5 x 5 window).
    edge_margin : int
        Drop maxima closer than this to the border, px (default 0: keep them,
        flag EDGE when the ROI is cut).
    match_radius : float
        Largest distance of a match to truth, px (default 2).
    hot_fraction : float
        See :func:`startrack.detect.hot_pixel_flags`.
    background_options : dict, optional
        Passed to the background function (e.g. ``{"block_size": 32}``).
    elliptical_psf : bool
        With ``sigma_psf="auto"``: keep the fitted (sigma_x, sigma_y) pair
        instead of its geometric mean (default False).

    Returns
    -------
    Table
        One row per star, sorted by ``flux_e``, brightest first:

        - ``x``, ``y``: position, px (frame coordinates); NaN when the
          estimator failed (see ``flags``);
        - ``flux_e``: total electrons, the ROI sum divided by the fraction of
          a ``PixelGaussian(sigma_psf)`` at the estimated position that falls
          on the ROI's kept pixels (paper Eq. 31; floored at half the
          fraction of a centred star); the plain ROI sum without `sigma_psf`
          or when the estimate left the ROI;
        - ``peak``: brightest ROI pixel above background, e-;
        - ``snr``: Eq. 29, N'_p / sqrt(n_pix sigma^2 + N'_p) with N'_p the ROI
          sum and sigma the background noise (e-);
        - ``roi_sum_e``: sum of the kept ROI pixels, e-;
        - ``roi_x``, ``roi_y``: the ROI centre pixel (the maximum, or the
          pixel holding the prediction);
        - ``flags``: :class:`~startrack.flags.Flag` bits (EDGE, SATURATED,
          MASKED, HOT_PIXEL, BLENDED, estimator bits, UNMATCHED);
        - tracking: ``pred_index``, the row of `predicted`;
        - camera: ``phi_x``, ``phi_y`` (rad), ``ux``, ``uy``, ``uz``;
        - truth: ``truth_id`` (-1 unmatched), ``truth_x``, ``truth_y``,
          ``truth_flux_e``, ``err_x``, ``err_y`` (px), ``roi_offset``
          (Chebyshev distance, px, between the ROI centre and the pixel
          holding the true centre; -1 unmatched), and ``err_arcsec``
          with a camera.

        ``meta`` holds ``timings_ms`` (background, search, rois, centroid,
        photometry, angles, truth, total), ``background_adu``, ``noise_adu``,
        ``noise_e``, ``threshold_adu``, the settings, and with truth
        ``n_truth``, ``n_matched``, ``completeness``.

    Raises
    ------
    FrameError
        A frame that is not 2-D (or RGB/RGBA), not real-valued, or smaller
        than the ROI.
    ParameterError
        Bad settings; a `truth` table without ``x``/``y`` (the message names
        the missing columns); tracking without `predicted`.

    Notes
    -----
    A constant frame, an empty (0-pixel) frame or a frame without usable
    pixels gives an empty table, not an error.

    Examples
    --------
    >>> import numpy as np
    >>> f = np.random.default_rng(0).normal(100, 5, (64, 64))
    >>> f[20:23, 30:33] += 1000 * np.outer([0.2, 0.6, 0.2], [0.2, 0.6, 0.2])
    >>> t = process_frame(f, estimator="cog")
    >>> len(t), int(t["roi_x"][0]), int(t["roi_y"][0])
    (1, 31, 21)
    """
    t_start = time.perf_counter()
    timings = {}
    check_choice("mode", mode, ("acquisition", "tracking"))
    check_choice("background", background, ("global", "local"))
    roi = check_odd_roi("roi", roi, minimum=3)
    check_nonnegative("threshold", threshold)
    check_positive("gain_e_per_adu", gain_e_per_adu)
    if read_noise_e is not None:
        check_nonnegative("read_noise_e", read_noise_e)
    truth = _check_truth(truth)
    frame, orig_dtype = _as_frame(frame)
    h, w = frame.shape
    meta = {
        "estimator": estimator if isinstance(estimator, str) else repr(estimator),
        "roi": roi,
        "mode": mode,
        "background": background,
        "threshold": float(threshold),
        "shape": (h, w),
        "gain_e_per_adu": float(gain_e_per_adu),
    }
    if mode == "tracking":
        if predicted is None:
            raise ParameterError("`predicted` positions are required in mode='tracking', got None")
        if isinstance(predicted, Table):
            predicted = predicted.xy()
    if frame.size == 0:
        meta["timings_ms"] = {"total": (time.perf_counter() - t_start) * 1e3}
        return _empty_table(camera, truth, mode, meta)
    if h < roi or w < roi:
        raise FrameError(f"`frame` of shape {frame.shape} is smaller than the {roi}x{roi} ROI (`roi`={roi})")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != frame.shape:
            raise ShapeError(f"`mask` must have the frame's shape {frame.shape}, got {mask.shape}")
    if saturation is None:
        saturation = detect.default_saturation(orig_dtype)
    elif saturation is not None:
        saturation = float(saturation)
    meta["saturation_adu"] = saturation

    # 1. background and noise ---------------------------------------------------------------
    t0 = time.perf_counter()
    bad = None
    if np.issubdtype(frame.dtype, np.floating):
        fin = np.isfinite(frame)
        if not fin.all():
            bad = ~fin
    if mask is not None:
        bad = mask if bad is None else (bad | mask)
    bg = detect.estimate_background(frame, background, mask=bad, **(background_options or {}))
    timings["background"] = (time.perf_counter() - t0) * 1e3
    noise_adu = bg.noise
    meta.update({"noise_adu": float(noise_adu), "noise_e": float(noise_adu * gain_e_per_adu),
                 "n_bad_pixels": int(np.count_nonzero(bad)) if bad is not None else 0})
    meta["background_adu"] = _typical(bg.level)
    if not np.isfinite(noise_adu) or not np.all(np.isfinite(meta["background_adu"])):
        meta["timings_ms"] = dict(timings, total=(time.perf_counter() - t_start) * 1e3)
        log.info("frame has no usable pixels: empty star table")
        return _empty_table(camera, truth, mode, meta)
    noise_e = noise_adu * gain_e_per_adu
    if isinstance(sigma_psf, str) and sigma_psf != "auto":
        raise ParameterError(f"`sigma_psf` must be a number > 0 or 'auto', got {sigma_psf!r}")
    if sigma_psf is not None and not isinstance(sigma_psf, str):
        check_sigma_psf("sigma_psf", sigma_psf)
    rn = float(read_noise_e) if read_noise_e is not None else float(noise_e)
    meta["read_noise_e"] = rn
    meta["sigma_psf"] = sigma_psf

    # 2. acquisition or tracking ---------------------------------------------------------------
    t0 = time.perf_counter()
    level = detect.threshold_level(bg, threshold)
    meta["threshold_adu"] = _typical(level)
    pred_index = None
    if mode == "acquisition":
        search = frame
        if bad is not None:
            # Bad pixels take the background level for the search (a copy; the frame is never written).
            search = frame.copy() if frame.dtype in detect._NATIVE_SEARCH_DTYPES else frame.astype(np.float32)
            search[bad] = bg.level if np.ndim(bg.level) == 0 else np.asarray(bg.level)[bad]
        peaks = detect.find_maxima(search, level, radius=search_radius, edge_margin=edge_margin)
        cx, cy = peaks.x, peaks.y
    else:
        cx, cy = detect.tracking_centres(predicted)
        pred_index = np.arange(len(cx))
    timings["search"] = (time.perf_counter() - t0) * 1e3
    meta["n_candidates"] = int(len(cx))
    if len(cx) == 0:
        meta["timings_ms"] = dict(timings, total=(time.perf_counter() - t_start) * 1e3)
        return _empty_table(camera, truth, mode, meta)

    # the PSF width, fitted on the frame for sigma_psf="auto" (once there is something to fit)
    t0 = time.perf_counter()
    sigma_val, sigma_info = _resolve_sigma(sigma_psf, frame, saturation, elliptical_psf)
    if sigma_info is not None:
        meta["sigma_psf_fit"] = sigma_info
        timings["sigma_fit"] = (time.perf_counter() - t0) * 1e3
    meta["sigma_psf"] = sigma_val

    # 3. ROIs in electrons above background ---------------------------------------------------
    t0 = time.perf_counter()
    rois_adu, outside, origin, flags = detect.extract_rois(frame, cx, cy, roi)
    if np.ndim(bg.level) == 0:
        rois_e = rois_adu.astype(np.float64)
        rois_e -= bg.level
    else:
        rois_e = rois_adu.astype(np.float64) - detect.extract_rois(bg.level, cx, cy, roi)[0]
    if gain_e_per_adu != 1.0:
        rois_e *= gain_e_per_adu
    roi_mask = outside
    if bad is not None:
        roi_mask = roi_mask | detect.extract_rois(bad, cx, cy, roi)[0]
    flags = flags | detect.saturation_flags(rois_adu, saturation, outside)
    kept = ~roi_mask & np.isfinite(rois_e)
    rois_k = np.where(kept, rois_e, np.nan) if not kept.all() else rois_e
    flags = flags | detect.hot_pixel_flags(rois_k, hot_fraction)
    if mode == "acquisition":
        flags = flags | detect.blend_flags(cx, cy, roi)
    timings["rois"] = (time.perf_counter() - t0) * 1e3

    # 4. centroids -------------------------------------------------------------------------------
    t0 = time.perf_counter()
    from startrack.centroid import estimate_with_flags

    est = _make_estimator(estimator, sigma_psf=sigma_val, roi=roi, read_noise_e=rn, lut=_resolve_lut(lut, _round_sigma(sigma_val)),
                          extra=estimator_settings)
    est_mask = roi_mask if roi_mask.any() else None
    off, eflags = estimate_with_flags(est, rois_e, est_mask)
    off = np.asarray(off, dtype=np.float64)
    flags = flags | np.asarray(eflags, dtype=np.int64)
    x = cx + off[:, 0]
    y = cy + off[:, 1]
    timings["centroid"] = (time.perf_counter() - t0) * 1e3

    # 5. photometry ---------------------------------------------------------------------------------
    t0 = time.perf_counter()
    data = np.where(kept, rois_e, 0.0)
    n_kept = kept.reshape(len(cx), -1).sum(axis=1)
    roi_sum = data.reshape(len(cx), -1).sum(axis=1)
    with np.errstate(invalid="ignore"):
        peak = np.where(n_kept > 0, np.where(kept, rois_e, -np.inf).reshape(len(cx), -1).max(axis=1), np.nan)
        snr = roi_sum / np.sqrt(n_kept * noise_e**2 + np.maximum(roi_sum, 0.0))
    snr = np.where(n_kept > 0, snr, np.nan)
    flux = roi_sum.copy()
    if sigma_val is not None:
        from startrack.psf.models import PixelGaussian

        okp = np.all(np.isfinite(off), axis=1) & (n_kept > 0) & ((flags & int(Flag.LEFT_ROI)) == 0)
        if okp.any():
            psf = PixelGaussian(_round_sigma(sigma_val))  # a pair: its geometric mean (flux to ~0.2%)
            # The fraction at the estimated offset, floored at half the centred one so
            # that a wild estimate of a faint detection cannot inflate its flux.
            frac = (psf.stamp(off[okp, 0], off[okp, 1], roi) * kept[okp]).sum(axis=(1, 2))
            floor = 0.5 * float(psf.box_fraction(roi)[0])
            flux[okp] = roi_sum[okp] / np.maximum(frac, floor)
    timings["photometry"] = (time.perf_counter() - t0) * 1e3

    cols = {
        "x": x,
        "y": y,
        "flux_e": flux,
        "peak": peak,
        "snr": snr,
        "roi_sum_e": roi_sum,
        "roi_x": cx.astype(np.int64),
        "roi_y": cy.astype(np.int64),
        "flags": flags.astype(np.int64),
    }
    if pred_index is not None:
        cols["pred_index"] = pred_index

    # 6. angles ---------------------------------------------------------------------------------------
    t0 = time.perf_counter()
    if camera is not None:
        xy = np.stack([x, y], axis=1)
        phi = camera.pixels_to_angles(xy)
        u = camera.pixels_to_vectors(xy)
        cols.update({"phi_x": phi[:, 0], "phi_y": phi[:, 1], "ux": u[:, 0], "uy": u[:, 1], "uz": u[:, 2]})
    timings["angles"] = (time.perf_counter() - t0) * 1e3
    stars = Table(cols, meta).sorted("flux_e", descending=True)

    # 7. truth -------------------------------------------------------------------------------------------
    if truth is not None:
        t0 = time.perf_counter()
        stars = _add_truth(stars, truth, camera, match_radius, (h, w))
        timings["truth"] = (time.perf_counter() - t0) * 1e3
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    stars.meta["timings_ms"] = timings
    return stars


def process_frames(frames, *, truths=None, **settings) -> list:
    """Run :func:`process_frame` on each frame (arrays or file paths) with the same settings.

    Parameters
    ----------
    frames : iterable of ndarray or path
        Frames; paths are read with :func:`startrack.io.read_frame`.
    truths : iterable of Table, optional
        One truth table per frame.
    **settings
        Keyword arguments of :func:`process_frame`.

    Returns
    -------
    list of Table
        One star table per frame, in order. Frames are processed one after
        the other (a loop over frames is inherently per item; the work inside
        each is vectorised).
    """
    from pathlib import Path

    from startrack.io.frames import read_frame

    frames = list(frames)
    truths = [None] * len(frames) if truths is None else list(truths)
    if len(truths) != len(frames):
        raise ParameterError(f"`truths` must have one table per frame ({len(frames)}), got {len(truths)}")
    out = []
    for f, t in zip(frames, truths):
        if isinstance(f, (str, Path)):
            f = read_frame(f)
        out.append(process_frame(f, truth=t, **settings))
    return out


# -- estimator comparison and the demo ----------------------------------------------------------


def _json_null(obj):
    """Plain JSON types with NaN/inf as None (for star tables read by other tools)."""
    return to_jsonable(obj, nonfinite="null")


def table_records(table) -> list:
    """Rows of a Table as a list of dicts of plain JSON types (NaN -> None)."""
    cols = table.colnames
    data = [_json_null(np.asarray(table[c])) for c in cols]
    return [dict(zip(cols, vals)) for vals in zip(*data)] if cols else []
