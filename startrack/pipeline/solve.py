"""Solving frames and star tables: detection and centroiding, then identification and attitude."""

from __future__ import annotations

__all__ = ['solve_stars', 'solve_frame']

import numpy as np

from startrack.attitude import SolveResult, identify
from startrack.errors import ParameterError, ShapeError
from startrack.flags import EXCLUDE_ATTITUDE
from startrack.pipeline.process import process_frame
from startrack.pipeline.sigma import resolve_sigma
from startrack.table import Table


def solve_stars(stars: Table, shape, fov_deg=None, *, max_stars: int = 200, fit_exclude=None,
                **kwargs) -> SolveResult:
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
    **kwargs
        Passed to :func:`identify` (``lens``, ``fov_tolerance``, ``timeout_ms``, ``database``, ...).

    Returns
    -------
    SolveResult
        ``matches["det_index"]`` refers to rows of `stars`.
    """
    for c in ("x", "y"):
        if c not in stars:
            raise ParameterError(f"`stars` needs columns 'x' and 'y'; it has {stars.colnames}")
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
                **kwargs):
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
        Frame epoch for proper motion, decimal years.
    saturation : float, optional
        Saturation level of the frame (ADU), passed to ``process_frame`` when given.
    process_kw : dict, optional
        More ``process_frame`` settings.
    **kwargs
        Passed to :func:`identify` (``lens``, ``mag_limit``, ``min_matches``, ``timeout_ms``, ...).

    Returns
    -------
    result : SolveResult
    stars : Table
        The star table the solve used.
    """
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
    res = solve_stars(stars, frame.shape, fov_deg, epoch=epoch, **kwargs)
    return res, stars
