"""``startrack demo``: render a random field, process it with several estimators, compare with the CRLB."""

from __future__ import annotations

__all__ = ['run_demo']

import json
from pathlib import Path

import numpy as np

from startrack._validate import check_frame_shape
from startrack.camera import Camera
from startrack.detector import Detector
from startrack.limits import array_bytes, check_memory
from startrack.pipeline import DEMO_ESTIMATORS, compare_estimators
from startrack.plots import error_vs_flux, overlay
from startrack.psf import PixelGaussian
from startrack.rendering import render_field
from startrack.rendering.frame import render_memory
from startrack.table import atomic_write_text, to_jsonable
from startrack.theory import crlb

#: peak bytes per frame pixel of the pipeline runs (float copy, search frame, background maps, masks)
_PIPELINE_BYTES_PER_PIXEL = 64


def run_demo(*, shape=(1024, 1024), n_stars: int = 100, sigma_psf: float = 0.6, read_noise_e: float = 10.0,
             seed: int = 1, flux_range_e=(1e3, 1e5), fov_deg: float = 10.0, offset_adu: float = 100.0,
             estimators=DEMO_ESTIMATORS, repeats: int = 3, out_dir=None) -> dict:
    """Render a random field, process it with several estimators, score them; optionally write figures.

    The field: `n_stars` stars with log-uniform fluxes in `flux_range_e`
    (default 1e3 to 1e5 e-, all well above the 5-sigma detection threshold),
    a ``PixelGaussian(sigma_psf)`` PSF, a 16-bit detector with
    `read_noise_e` and no background (the paper's noise model: shot noise
    plus Gaussian pixel noise), an offset of `offset_adu`; a camera with a
    `fov_deg` horizontal field of view for errors in arcsec. Stars are at
    least 8 px apart.

    Parameters
    ----------
    estimators : sequence of (name, roi)
        Registered estimator names and their ROI sizes (an unknown name
        raises ParameterError).
    repeats : int
        Timed runs of the pipeline per estimator (the median is reported).
    out_dir : path, optional
        Folder for the figures, tables and summary; nothing is written without it.

    Returns
    -------
    dict
        ``rows`` (see :func:`startrack.pipeline.compare_estimators`), ``tables``,
        ``frame``, ``truth``, ``camera``, ``settings`` (the render settings),
        ``files`` (paths written: ``overlay.png``, ``error_vs_flux.png``,
        ``stars_<estimator>.csv``, ``truth.csv``, ``summary.json``).

    Raises
    ------
    ParameterError
        A bad setting, or a frame and star count whose render and processing
        would not fit the memory limit of :mod:`startrack.limits` (checked
        before anything is rendered).
    """
    shape = check_frame_shape("shape", shape)
    psf = PixelGaussian(sigma_psf)
    try:
        n_est = int(n_stars) if int(n_stars) == n_stars else 0
    except (TypeError, ValueError, OverflowError):
        n_est = 0  # random_stars names the bad value
    check_memory(
        f"the demo on a frame of `shape`={shape} with `n_stars`={n_stars}",
        max(render_memory(max(n_est, 0), shape, psf.stamp_size()),
            array_bytes(*shape, itemsize=_PIPELINE_BYTES_PER_PIXEL)),
        hint="use a smaller frame or fewer stars",
    )
    det = Detector(shape, read_noise_e=read_noise_e, offset_adu=offset_adu, bit_depth=16)
    frame, truth, settings = render_field(tuple(shape), n_stars, psf, det, seed, flux_range_e=flux_range_e,
                                          min_separation=8.0)
    camera = Camera.from_fov(fov_deg, tuple(shape))
    rows, tables = compare_estimators(frame, truth, estimators, sigma_psf=sigma_psf, camera=camera,
                                      repeats=repeats, saturation=det.saturation_adu)
    files = {}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        best = next((t for key, t in tables.items() if key.startswith("cog_lut")), next(iter(tables.values()), None))
        if best is not None:
            k = best.meta["roi"]
            overlay(frame, best, truth=truth, path=out / "overlay.png",
                    title=f"startrack demo: {best.meta['estimator']} {k}x{k}, {len(best)} detections")
            files["overlay"] = str(out / "overlay.png")
        fgrid = np.geomspace(flux_range_e[0], flux_range_e[1], 30)
        crlb_curve = (fgrid, np.asarray(crlb(fgrid, sigma_psf, read_noise_e), float))
        error_vs_flux(tables, crlb=crlb_curve, path=out / "error_vs_flux.png",
                      title=f"sigma_psf {sigma_psf} px, read noise {read_noise_e} e-")
        files["error_vs_flux"] = str(out / "error_vs_flux.png")
        for key, t in tables.items():
            p = out / f"stars_{key.replace(' ', '_')}.csv"
            t.to_csv(p)
            files[f"stars {key}"] = str(p)
        truth.to_csv(out / "truth.csv")
        files["truth"] = str(out / "truth.csv")
        summary = {"settings": settings, "camera": camera.describe(), "results": rows}
        atomic_write_text(out / "summary.json", json.dumps(to_jsonable(summary, nonfinite="null"), indent=2))
        files["summary"] = str(out / "summary.json")
    return {"rows": rows, "tables": tables, "frame": frame, "truth": truth, "camera": camera,
            "settings": settings, "files": files}
