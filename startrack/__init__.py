"""startrack: star-tracker image processing close to the Cramer-Rao limit.

Render synthetic detector frames, acquire and track stars, centroid them with
unbiased estimators (Hechenblaikner, "Unbiased centroiding of point targets
close to the Cramer Rao limit"), calibrate lookup tables, and turn pixels into
angles and attitude.

The light-weight names (errors, flags, PSFs, the estimator registry) are
imported at once; the stage functions (``process_frame``, ``render``,
``solve_frame``, ...) and the modules (``startrack.theory``, ...) load on first
use, so that ``import startrack`` and the command line start quickly.
"""

from __future__ import annotations

import importlib

from startrack._version import __version__
from startrack.centroid import CENTROIDERS, estimate_with_flags, get_centroider, register_centroider
from startrack.errors import (
    CalibrationError,
    CatalogError,
    FrameError,
    ParameterError,
    ShapeError,
    SolveError,
    StartrackError,
    StudyError,
)
from startrack.flags import Flag
from startrack.psf import PSF, Airy, ImagePSF, PixelGaussian
from startrack.table import Table

#: public name -> module it lives in (loaded on first access, PEP 562)
_LAZY = {
    # stage 1: render
    "Detector": "detector",
    "render": "rendering",
    "random_stars": "rendering",
    "render_sky": "rendering",
    "rerender": "rendering",
    "read_bsc5": "sky",
    "mag_to_electrons": "sky",
    "Camera": "camera",
    "Trajectory": "motion",
    "Exposure": "motion",
    "Sensor": "sensor",
    "attitude_matrix": "sky",
    "radecroll_from_matrix": "sky",
    "read_frame": "io",
    "write_frame": "io",
    "to_tetra3_centroids": "io",
    "from_tetra3_centroids": "io",
    # stages 2-4: detect, centroid, angles
    "process_frame": "pipeline",
    "process_frames": "pipeline",
    "run_demo": "demo",
    "Lut": "lut",
    "model_lut": "lut",
    "measured_lut": "lut",
    "blind_lut": "lut",
    "load_lut": "lut",
    "find_lut": "lut",
    "estimate_sigma": "pipeline",
    "read_real_frame": "io",
    "solve_frame": "pipeline",
    "identify": "attitude",
    "track": "attitude",
    "wahba": "attitude",
    "SolveResult": "attitude",
    "calibrate_camera": "attitude",
    "CameraCalibration": "attitude",
    # around them
    "crlb": "theory",
    "centroid_error": "theory",
    "optimum_sigma": "theory",
    "StudyConfig": "study",
    "run_study": "study",
    "load_study": "study",
    "EstimatorSpec": "study",
    "find_minima": "study",
    "Tracker": "sequence",
}

_SUBMODULES = {
    "errors", "flags", "table", "units", "limits", "registry", "psf", "detector", "sky", "camera", "theory", "io",
    "rendering", "acquire", "lut", "centroid", "attitude", "pipeline", "study", "paper", "plots", "demo", "cli",
}


def __getattr__(name):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'startrack' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | _SUBMODULES)


__all__ = [
    "__version__",
    "StartrackError",
    "ParameterError",
    "ShapeError",
    "CalibrationError",
    "FrameError",
    "CatalogError",
    "StudyError",
    "SolveError",
    "Flag",
    "PSF",
    "PixelGaussian",
    "Airy",
    "ImagePSF",
    "Table",
    "CENTROIDERS",
    "get_centroider",
    "register_centroider",
    "estimate_with_flags",
    *_LAZY,
]
