"""startrack: star-tracker image processing close to the Cramer-Rao limit.

Render synthetic detector frames, acquire and track stars, centroid them with
unbiased estimators (Hechenblaikner, "Unbiased centroiding of point targets
close to the Cramer Rao limit"), calibrate lookup tables, and turn pixels into
angles and attitude.
"""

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
from .psf import PixelGaussian  # noqa: F401
from .centroid import CENTROIDERS, get_centroider, register_centroider  # noqa: F401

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
    "PixelGaussian",
    "CENTROIDERS",
    "get_centroider",
    "register_centroider",
]
