"""Several estimators on one frame, scored against its truth and the Cramer-Rao bound."""

from __future__ import annotations

__all__ = ['compare_estimators', 'DEMO_ESTIMATORS']

import numpy as np

from startrack.flags import EXCLUDE_SCORING
from startrack.pipeline.process import process_frame
from startrack.pipeline.truth import accuracy
from startrack.theory import crlb

#: estimators of ``startrack demo``: (registry name, ROI size)
DEMO_ESTIMATORS = (("cog", 3), ("cog_lut", 3), ("iwcog", 5), ("gauss_regression", 7), ("mle", 3))


def compare_estimators(frame, truth, estimators=DEMO_ESTIMATORS, *, sigma_psf, read_noise_e=None, camera=None,
                       repeats: int = 3, **settings):
    """Process one frame with several estimators and score each against truth.

    Parameters
    ----------
    frame : ndarray of shape (H, W)
        Detector frame (ADU).
    truth : Table
        True stars (``x``, ``y``, ``flux_e``).
    estimators : sequence of (name, roi)
        Registered estimator names and their ROI sizes; an unknown name
        raises ParameterError (from :func:`process_frame`).
    sigma_psf : float
        PSF radius, px.
    read_noise_e : float, optional
        Pixel noise sigma_eta, e-, for the CRLB and the estimators (default:
        the measured background noise).
    camera : Camera, optional
        For errors in arcsec.
    repeats : int
        Time `repeats` runs of :func:`process_frame` (without truth, after
        one untimed warm-up run) and report the median, ms.
    **settings
        More :func:`process_frame` keywords.

    Returns
    -------
    rows : list of dict
        Per estimator: ``estimator``, ``roi``, ``n``, ``rms_x``, ``rms_y`` (px),
        ``rms_arcsec`` (radial, with a camera), ``crlb_x`` (px: the RMS over
        the matched stars of the Cramer-Rao bound at their true flux,
        :func:`startrack.theory.crlb`), ``crlb_arcsec`` (sqrt 2 crlb_x times
        the plate scale), ``completeness``, ``time_ms``.
    tables : dict of str -> Table
        The star tables (with truth columns), keyed ``"name kxk"``.
    """
    rows, tables = [], {}
    for name, k in estimators:
        kw = dict(settings, estimator=name, roi=k, sigma_psf=sigma_psf, read_noise_e=read_noise_e, camera=camera)
        process_frame(frame, **kw)  # warm-up, untimed: one-off costs (a model LUT is built and cached)
        times = []
        for _ in range(max(1, int(repeats))):
            t = process_frame(frame, **kw)
            times.append(t.meta["timings_ms"]["total"])
        stars = process_frame(frame, truth=truth, **kw)
        acc = accuracy(stars)
        row = {"estimator": name, "roi": int(k), **acc, "time_ms": float(np.median(times))}
        row.update(_crlb_summary(stars, sigma_psf, stars.meta["read_noise_e"], camera))
        rows.append(row)
        tables[f"{name} {k}x{k}"] = stars
    return rows, tables


def _crlb_summary(stars, sigma_psf, read_noise_e, camera):
    """RMS over the matched, unflagged stars of the CRLB at their true flux (px, and arcsec with a camera)."""
    f = np.asarray(stars["truth_flux_e"], float)
    m = (np.asarray(stars["truth_id"]) >= 0) & np.isfinite(f) & (f > 0)
    m &= (np.asarray(stars["flags"]).astype(np.int64) & int(EXCLUDE_SCORING)) == 0
    if not m.any():
        return {"crlb_x": float("nan")}
    c = np.asarray(crlb(f[m], sigma_psf, read_noise_e), float)
    out = {"crlb_x": float(np.sqrt(np.mean(c**2)))}
    if camera is not None:
        out["crlb_arcsec"] = float(np.sqrt(2.0) * out["crlb_x"] * camera.plate_scale_arcsec())
    return out
