"""Solving frames and star tables: detection and centroiding, then identification and attitude."""

from __future__ import annotations

__all__ = ['solve_stars', 'solve_frame', 'solved_star_table']

import numpy as np

from startrack.attitude import SolveResult, identify, reference_stars
from startrack.errors import ParameterError, ShapeError
from startrack.flags import EXCLUDE_ATTITUDE
from startrack.pipeline.process import process_frame
from startrack.pipeline.sigma import resolve_sigma
from startrack.sky.aberration import aberration_velocity
from startrack.table import Table


def solve_stars(stars: Table, shape, fov_deg=None, *, max_stars: int = 200, fit_exclude=None, aberration=None,
                observer_velocity_kms=None, **kwargs) -> SolveResult:
    """Lost-in-space solve from a star table (the output of :func:`startrack.pipeline.process_frame`).

    Parameters
    ----------
    stars : Table
        Columns ``x``, ``y`` (px) and optionally ``flux_e`` (rows are sorted
        brightest first by it) and ``flags``.
    shape : (int, int)
        Frame shape (H, W).
    fov_deg : float or None
        Nominal horizontal field of view, degrees; None when unknown (found from scale-free patterns, and
        reported in ``SolveResult.fov_deg``) or given by a calibrated ``lens=`` (see :func:`identify`).
    max_stars : int, optional
        Use at most this many of the brightest stars.
    fit_exclude : int, optional
        Flag bits that keep a star out of the attitude fit (default: saturated,
        edge, blended, hot pixel and unusable centroids). Such stars still
        count for identification.
    aberration : bool or None, optional
        Correct for stellar aberration (:mod:`startrack.sky.aberration`): the
        catalogue stars are moved to their apparent directions for the
        observer's velocity, `observer_velocity_kms` when given, else the
        Earth's at ``epoch`` (annual aberration; ``epoch`` is then needed).
        The attitude is then the camera's orientation in ICRS axes, about 20
        arcsec from the uncorrected one, which is the astrometric pointing
        tetra3 and astrometry.net report (``SolveResult.pixel_to_radec`` gives
        catalogue positions either way). Default None: on exactly when
        `observer_velocity_kms` is given. Off by default for ground-based
        frames: their refraction (35-70 arcsec at 60-40 deg altitude, not modelled) is larger.
    observer_velocity_kms : array_like (3,), optional
        Observer's barycentric velocity, km/s, ICRS axes (a spacecraft:
        ``earth_velocity_kms(epoch) + v_orbit``).
    **kwargs
        Passed to :func:`identify` (``lens``, ``fov_tolerance``, ``timeout_ms``, ``database``, ``epoch``, ...).

    Returns
    -------
    SolveResult
        ``matches["det_index"]`` refers to rows of `stars`; ``velocity_kms``
        the velocity aberration was corrected for (None: not corrected).

    Raises
    ------
    ParameterError
        Also a NaN epoch or velocity, a velocity at or above the speed of light.
    """
    for c in ("x", "y"):
        if c not in stars:
            raise ParameterError(f"`stars` needs columns 'x' and 'y'; it has {stars.colnames}")
    velocity = aberration_velocity(aberration, kwargs.get("epoch"), observer_velocity_kms)
    if velocity is not None:
        ref = kwargs.get("stars")
        if ref is None:
            ref = reference_stars(mag_limit=kwargs.get("mag_limit", 6.5), epoch=kwargs.get("epoch"))
        kwargs["stars"] = ref.aberrated(velocity)
    n = len(stars)
    order = np.arange(n)
    if "flux_e" in stars and n:
        flux = np.asarray(stars["flux_e"], dtype=float)
        order = np.argsort(-np.where(np.isfinite(flux), flux, -np.inf), kind="stable")
    order = order[: int(max_stars)]
    xy = np.column_stack([stars["x"], stars["y"]]).astype(float)[order]
    if "flags" in stars:
        excl = int(EXCLUDE_ATTITUDE) if fit_exclude is None else int(fit_exclude)
        mask = (np.asarray(stars["flags"]).astype(np.int64)[order] & excl) == 0
    else:
        mask = None
    res = identify(xy, shape, fov_deg, fit_mask=mask, **kwargs)
    if len(res.matches):
        res.matches["det_index"] = order[res.matches["det_index"]]
    return res


def solve_frame(frame, fov_deg=None, *, estimator="cog", roi: int = 5, sigma_psf=None, threshold: float = 5.0,
                background: str = "local", epoch=None, saturation=None, process_kw=None, elliptical_psf: bool = False,
                aberration=None, observer_velocity_kms=None, **kwargs):
    """Detect, centroid and solve a frame: :func:`startrack.pipeline.process_frame` then :func:`solve_stars`.

    Parameters
    ----------
    frame : ndarray (H, W)
        The frame (see :func:`startrack.io.read_real_frame` to read real ones).
    fov_deg : float or None
        Nominal horizontal field of view, degrees. None: unknown (found from
        scale-free patterns), or given by a calibrated camera as ``lens=``
        (passed to :func:`identify`: identification through it, then only the
        attitude is fitted).
    estimator, roi, sigma_psf, threshold, background :
        Passed to ``process_frame``. ``sigma_psf="auto"`` estimates it from
        the frame (:func:`startrack.pipeline.sigma.resolve_sigma`): the geometric
        mean of sigma_x and sigma_y, or with `elliptical_psf` the pair
        (sigma_x, sigma_y), which the estimators with an elliptical model
        use (``mle``, ``lsq``, ``cog_lut``; the others get the mean). A pair
        may also be given directly.
    epoch : float, optional
        Frame epoch for proper motion (and annual aberration), decimal years.
    saturation : float, optional
        Saturation level of the frame (ADU), passed to ``process_frame`` when given.
    process_kw : dict, optional
        More ``process_frame`` settings.
    aberration, observer_velocity_kms :
        Stellar aberration correction, see :func:`solve_stars` (default off unless a velocity is given).
    **kwargs
        Passed to :func:`identify` (``lens``, ``mag_limit``, ``min_matches``, ``timeout_ms``, ...).

    Returns
    -------
    result : SolveResult
    stars : Table
        The star table the solve used.
    """
    aberration_velocity(aberration, epoch, observer_velocity_kms)  # bad switches fail before any work
    frame = np.asarray(frame)
    if frame.ndim != 2:
        raise ShapeError(f"`frame` must be a 2-D (H, W) array, got shape {frame.shape}")
    pk = dict(process_kw or {})
    # "auto" is fitted here, before process_frame: a frame without stars to fit is an error, not an empty table
    sigma_psf, _ = resolve_sigma(sigma_psf, frame, saturation=saturation, elliptical=elliptical_psf)
    if saturation is not None:
        pk.setdefault("saturation", saturation)
    if sigma_psf is not None:
        pk["sigma_psf"] = sigma_psf
    stars = process_frame(frame, estimator=estimator, roi=roi, threshold=threshold, background=background, **pk)
    res = solve_stars(stars, frame.shape, fov_deg, epoch=epoch, aberration=aberration,
                      observer_velocity_kms=observer_velocity_kms, **kwargs)
    return res, stars


def solved_star_table(stars: Table, result: SolveResult) -> Table:
    """The star table of a solve with each detection's sky position and catalogue match.

    Parameters
    ----------
    stars : Table
        The star table the solve used (``x``, ``y``, ...).
    result : SolveResult
        Its solution (``matches["det_index"]`` rows of `stars`).

    Returns
    -------
    Table
        A copy of `stars` plus ``ra_deg``, ``dec_deg`` (astrometric ICRS at
        the frame epoch, :meth:`SolveResult.pixel_to_radec`; NaN when not
        solved or without a position), ``cat_id`` (catalogue id of the
        matched star, -1 for none), ``cat_mag``, ``residual_arcsec`` (NaN
        for unmatched stars) and ``inlier`` (in the attitude fit).
    """
    out = stars.copy()
    n = len(out)
    ra = np.full(n, np.nan)
    dec = np.full(n, np.nan)
    if result.solved and n:
        ra, dec = result.pixel_to_radec(np.asarray(out["x"], float), np.asarray(out["y"], float))
    cat_id = np.full(n, -1, dtype=np.int64)
    mag = np.full(n, np.nan)
    resid = np.full(n, np.nan)
    inlier = np.zeros(n, dtype=bool)
    m = result.matches
    if len(m):
        rows = np.asarray(m["det_index"], dtype=np.int64)
        cat_id[rows] = np.asarray(m["cat_id"], dtype=np.int64)
        mag[rows] = m["mag"]
        resid[rows] = m["residual_arcsec"]
        inlier[rows] = np.asarray(m["inlier"], dtype=bool)
    out["ra_deg"] = ra
    out["dec_deg"] = dec
    out["cat_id"] = cat_id
    out["cat_mag"] = mag
    out["residual_arcsec"] = resid
    out["inlier"] = inlier
    return out
