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

__version__ = "0.1.0"

from .errors import (  # noqa: F401
    CalibrationError,
    CatalogError,
    FrameError,
    ParameterError,
    ShapeError,
    SolveError,
    StartrackError,
    StudyError,
)
from .flags import Flag  # noqa: F401
from .psf import PSF, Airy, ImagePSF, PixelGaussian  # noqa: F401
from .table import Table  # noqa: F401
from .centroid import CENTROIDERS, estimate_with_flags, get_centroider, register_centroider  # noqa: F401

#: public name -> module it lives in (loaded on first access, PEP 562)
_LAZY = {
    # stage 1: render
    "Detector": "detector",
    "render": "render",
    "random_stars": "render",
    "render_sky": "render",
    "rerender": "render",
    "read_bsc5": "catalog",
    "mag_to_electrons": "catalog",
    "Camera": "camera",
    "attitude_matrix": "camera",
    "radecroll_from_matrix": "camera",
    "read_frame": "io",
    "write_frame": "io",
    "to_tetra3_centroids": "io",
    "from_tetra3_centroids": "io",
    # stages 2-4: detect, centroid, angles
    "process_frame": "pipeline",
    "process_frames": "pipeline",
    "run_demo": "pipeline",
    "Lut": "calibration",
    "model_lut": "calibration",
    "measured_lut": "calibration",
    "blind_lut": "calibration",
    "load_lut": "calibration",
    "find_lut": "calibration",
    "estimate_sigma": "psf_fit",
    "read_real_frame": "realframe",
    "solve_frame": "attitude",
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
}

_SUBMODULES = {
    "theory", "pipeline", "detect", "render", "detector", "catalog", "camera", "calibration",
    "attitude", "study", "plots", "io", "psf_fit", "realframe", "centroid", "psf", "table",
    "errors", "flags", "cli",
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
