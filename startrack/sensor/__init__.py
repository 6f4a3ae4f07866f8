"""Real-sensor effects: pixel response, defects, non-uniformity, stray light and cosmic rays.

==================  ==========================================================================  ================
Sensor              every effect in one immutable, seeded description; ``expose`` a frame       ``model``
SensorFrame         one frame's mean electrons, its defects and hits, star flags                ``model``
PixelResponse       crosstalk kernel, intra-pixel sensitivity, charge diffusion                 ``response``
ResponseGaussian    stamps of a Gaussian optical PSF through a PixelResponse                    ``response``
crosstalk_kernel    the 3 x 3 kernel of nearest-neighbour alpha (or a checked explicit one)     ``response``
intrapixel_profile  sub-strip sensitivities of the parametric intra-pixel profile               ``response``
DefectMaps          PRNU, DSNU, hot / dead / low pixels and columns of one frame shape          ``defects``
draw_defect_maps    draw them from the sensor's seed                                            ``defects``
CosmicHits          one frame's cosmic-ray hits and their charge image                          ``cosmic``
draw_cosmic_hits    draw them (rate, tracks, Moyal charge)                                      ``cosmic``
expected_hits       mean hits per exposure: rate x area x exposure                              ``cosmic``
vignetting_map      cos^4 or radial-polynomial vignetting                                       ``illumination``
stray_light_map     linear stray-light ramp from a direction                                    ``illumination``
limb_glow_map       exponential limb glow from a direction                                      ``illumination``
==================  ==========================================================================  ================
"""

from __future__ import annotations

from startrack.sensor.cosmic import SAMPLES_PER_PX, CosmicHits, draw_cosmic_hits, expected_hits
from startrack.sensor.defects import DefectMaps, draw_defect_maps, map_stream
from startrack.sensor.illumination import VIGNETTING_MODELS, limb_glow_map, stray_light_map, vignetting_map
from startrack.sensor.model import Sensor, SensorFrame
from startrack.sensor.response import (
    CHARGE_TOLERANCE,
    PixelResponse,
    ResponseGaussian,
    crosstalk_kernel,
    intrapixel_profile,
)

__all__ = [
    "Sensor",
    "SensorFrame",
    "PixelResponse",
    "ResponseGaussian",
    "crosstalk_kernel",
    "intrapixel_profile",
    "CHARGE_TOLERANCE",
    "DefectMaps",
    "draw_defect_maps",
    "map_stream",
    "CosmicHits",
    "draw_cosmic_hits",
    "expected_hits",
    "SAMPLES_PER_PX",
    "vignetting_map",
    "stray_light_map",
    "limb_glow_map",
    "VIGNETTING_MODELS",
]
