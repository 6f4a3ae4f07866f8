"""Attitude trajectories and exposure timing: a moving spacecraft seen by the camera.

===============  ==================================================================  ==============
Trajectory       attitude against time: constant body rate, or quaternions + SLERP   ``trajectory``
Exposure         start, length and rolling-shutter readout of one frame              ``timing``
frame_times      frame start times at a frame rate                                   ``timing``
frame_exposures  one checked Exposure per frame at a frame rate                      ``timing``
StarPaths        where star images are at any time during an exposure (interface)    ``paths``
LinearPaths      uniform image motion (dx, dy) px per exposure                       ``paths``
SkyPaths         catalogue stars through a camera along a trajectory                 ``paths``
image_streaks    mid-exposure positions and streak vectors of sky directions         ``paths``
===============  ==================================================================  ==============

Conventions (attitude ``v_cam = R(t) @ v_icrs``, body rate on the camera
axes) are in :mod:`startrack.motion.trajectory`; row timing in
:mod:`startrack.motion.timing`.
"""

from __future__ import annotations

from startrack.motion.paths import LinearPaths, SkyPaths, StarPaths, image_streaks
from startrack.motion.timing import Exposure, frame_exposures, frame_times
from startrack.motion.trajectory import Trajectory

__all__ = [
    "Trajectory",
    "Exposure",
    "frame_times",
    "frame_exposures",
    "StarPaths",
    "LinearPaths",
    "SkyPaths",
    "image_streaks",
]
