"""The frame pipeline: a detector frame in, a star table (pixels, flux, flags, angles) out.

:func:`process_frame` checks its settings once (:class:`PipelineSettings`)
and runs the named stages of :mod:`startrack.pipeline.stages` in order:

1. frame checks: 2-D real frame, colour to grey, bad pixels;
2. background and noise (:mod:`startrack.acquire`, global or local);
3. ROI centres: the maximum search (acquisition) or the pixels holding the
   predicted positions (tracking);
4. the PSF width, fitted on the frame for ``sigma_psf="auto"``
   (:func:`startrack.pipeline.sigma.resolve_sigma`);
5. ROIs in electrons above background, with their flags;
6. centroids of the ``(n, k, k)`` ROI batch with any registered estimator
   (default ``cog_lut``, the paper's full correction, Eq. 28);
7. photometry: flux, peak and SNR (:mod:`startrack.pipeline.photometry`);
8. pixels to angles and unit vectors with a :class:`~startrack.camera.Camera`;
9. with a truth table: matching, errors in pixels and arcsec, the ROI offset
   (paper Fig. 6d) and completeness (:mod:`startrack.pipeline.truth`).

Units: positions (x, y) in pixels (column, row; 0-based, integers at pixel
centres); fluxes in electrons above background; angles in radians;
``err_arcsec`` in arcsec.
"""

from __future__ import annotations

__all__ = ["process_frame", "process_frames", "run_pipeline"]

from pathlib import Path

import numpy as np

from startrack.errors import ParameterError
from startrack.io import read_frame
from startrack.pipeline.settings import PipelineSettings
from startrack.pipeline.sigma import resolve_sigma
from startrack.pipeline.stages import StageClock, camera_columns, find_stars, measure_stars
from startrack.pipeline.star_table import empty_star_table, star_table
from startrack.pipeline.truth import add_truth_columns, check_truth
from startrack.table import Table

#: process_frame's keywords that are per-frame inputs, not settings
FRAME_INPUTS = ("predicted", "truth", "mask")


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
    min_snr: float = 3.5,
    psf_check: bool = True,
    smear_px=None,
    dark=None,
    flat=None,
    defect_map=None,
    cosmic_rays=None,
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
        isolated stars (:func:`startrack.pipeline.estimate_sigma`; the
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
        Median of the frame (:func:`startrack.acquire.global_background`) or
        a smooth map of block medians (:func:`startrack.acquire.local_background`)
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
        LUT for ``cog_lut``: a :class:`~startrack.lut.Lut`, or a
        file path / shipped name loaded by :func:`startrack.lut.load_lut`.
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
        See :func:`startrack.acquire.hot_pixel_flags`.
    background_options : dict, optional
        Passed to the background function (e.g. ``{"block_size": 32}``).
    elliptical_psf : bool
        With ``sigma_psf="auto"``: keep the fitted (sigma_x, sigma_y) pair
        instead of its geometric mean (default False).
    min_snr : float
        Detections whose SNR over the 3 x 3 pixels around the ROI centre
        (Eq. 29) is below this carry LOW_SNR (default 3.5; 0: none). Most
        noise peaks that pass the threshold have an SNR of 1 to 3
        (``docs/blending.md``).
    psf_check : bool
        Fit a single PSF to every ROI and flag PSF_MISMATCH where it does not
        fit, the sign of an unresolved close pair (default True; about 2-4 ms
        per frame of 100-200 stars). False skips it.
    smear_px : (float, float) or "auto", optional
        The image motion during the exposure, (dx, dy) px, for streaked
        frames: the search correlates the frame with the expected streak
        (a matched filter, :func:`startrack.acquire.streaks.find_streaks`;
        threshold `threshold` x the filtered noise), the ROIs grow to cover
        the streak and its PSF wings
        (:func:`startrack.acquire.rois.streak_roi_size`) and are centred on
        the mid-exposure position, STREAK_CUT flags streaks that
        leave the frame, and estimators that take ``smear_px`` get it.
        ``"auto"``: a bank of lengths and directions, its threshold raised
        for the bank's trials; each star's streak is the best kernel's and
        the estimators get the median streak. The PSF-shape test and the
        second-maximum part of BLENDED are off for streaks. Default None:
        static spots, as without it. ``docs/streaks.md`` has the measured
        completeness.
    dark : ndarray (H, W) or MasterDark, optional
        Master dark (bias + dark signal at the frame's exposure), ADU,
        subtracted first (:func:`startrack.acquire.calibration.master_dark`
        makes one from a stack; its hot and telegraphic pixels join
        `defect_map`). An integer dark must have the frame's dtype.
    flat : ndarray (H, W) or MasterFlat, optional
        Relative pixel response (PRNU and vignetting), float, > 0 and finite,
        divided after the dark (:func:`~startrack.acquire.calibration.master_flat`;
        its dead and deviant pixels join `defect_map`). With strong
        vignetting, ``background="local"`` follows the noise that the division
        raises towards the corners.
    defect_map : ndarray (H, W) bool, optional
        Known defect pixels (hot, dead, bad columns): masked like `mask`, but
        a star whose brightest pixel is one is still found (the search fills
        them from their neighbours), and every star whose ROI touches one
        carries DEFECT (and MASKED). Never dropped.
    cosmic_rays : {None, "reject", "sharpness", "lacosmic"}
        Single-frame cosmic-ray rejection before the search
        (:mod:`startrack.acquire.cosmics`): "reject" (= "sharpness", the
        measured default) masks pixels sharper than any star of radius
        0.8 `sigma_psf` (0.4 px when `sigma_psf` is None or "auto");
        "lacosmic" runs L.A.Cosmic through the optional astroscrappy. Stars
        whose ROI touches a rejected pixel carry COSMIC_RAY (and MASKED).
        ``docs/robustness.md`` has the measurements. Default None: off.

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
          MASKED, HOT_PIXEL, BLENDED, LOW_SNR, DEFECT, COSMIC_RAY, estimator
          bits, UNMATCHED);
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
    settings = PipelineSettings(
        estimator=estimator, roi=roi, sigma_psf=sigma_psf, read_noise_e=read_noise_e, camera=camera,
        background=background, threshold=threshold, mode=mode, lut=lut, gain_e_per_adu=gain_e_per_adu,
        saturation=saturation, estimator_settings=estimator_settings, search_radius=search_radius,
        edge_margin=edge_margin, match_radius=match_radius, hot_fraction=hot_fraction,
        background_options=background_options, elliptical_psf=elliptical_psf, min_snr=min_snr,
        psf_check=psf_check, smear_px=smear_px, dark=dark, flat=flat, defect_map=defect_map,
        cosmic_rays=cosmic_rays,
    )
    return run_pipeline(frame, settings, predicted=predicted, truth=truth, mask=mask)


def run_pipeline(frame, settings: PipelineSettings, *, predicted=None, truth=None, mask=None) -> Table:
    """:func:`process_frame` with its settings already made: the stages in order.

    Parameters
    ----------
    frame : ndarray
        As for :func:`process_frame`.
    settings : PipelineSettings
    predicted, truth, mask :
        The per-frame inputs of :func:`process_frame`.

    Returns
    -------
    Table
        The star table (see :func:`process_frame`).
    """
    clock = StageClock()
    truth = check_truth(truth)
    found = find_stars(frame, settings, predicted=predicted, mask=mask, clock=clock)
    if found.empty:
        found.meta["timings_ms"] = clock.timings()
        empty = empty_star_table(settings, truth, found.meta)
        if settings.smear_px is not None:  # the streak columns, as on a frame with stars
            for c in ("smear_dx", "smear_dy", "streak_snr"):
                empty[c] = np.zeros(0)
        return empty
    sigma = _psf_width(found, settings, clock)
    cols = measure_stars(found, settings, sigma, clock)
    with clock.stage("angles"):
        cols.update(camera_columns(settings.camera, cols["x"], cols["y"]))
    stars = star_table(cols, found.meta)
    if truth is not None:
        with clock.stage("truth"):
            stars = add_truth_columns(stars, truth, settings.camera, settings.match_radius, found.frame.shape)
    stars.meta["timings_ms"] = clock.timings()
    return stars


def _psf_width(found, settings, clock):
    """The PSF radius for the estimator and the flux: as set, or fitted on the frame for "auto" (recorded in meta)."""
    if isinstance(settings.sigma_psf, str):
        with clock.stage("sigma_fit"):
            sigma, info = resolve_sigma(settings.sigma_psf, found.frame, saturation=found.saturation,
                                        elliptical=settings.elliptical_psf)
            found.meta["sigma_psf_fit"] = info
    else:
        sigma = settings.sigma_psf
    found.meta["sigma_psf"] = sigma
    return sigma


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
    frames = list(frames)
    truths = [None] * len(frames) if truths is None else list(truths)
    if len(truths) != len(frames):
        raise ParameterError(f"`truths` must have one table per frame ({len(frames)}), got {len(truths)}")
    inputs = {k: settings.pop(k) for k in FRAME_INPUTS if k in settings}
    if "truth" in inputs:
        raise TypeError("process_frames() takes one truth table per frame as `truths`, not `truth`")
    config = PipelineSettings(**settings)
    out = []
    for f, t in zip(frames, truths):
        if isinstance(f, (str, Path)):
            f = read_frame(f)
        out.append(run_pipeline(f, config, truth=t, **inputs))
    return out
