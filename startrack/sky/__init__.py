"""The sky: star catalogues, proper motion, magnitudes, and attitude rotations.

=====================  ==========================================================  =============
read_bsc5              the Yale Bright Star Catalogue (packaged copy or a file)    ``catalog``
apply_proper_motion    catalogue positions moved to an epoch                       ``catalog``
radec_to_vectors, ...  (RA, Dec) to unit vectors and back; angular separation       ``catalog``
stars_in_cone          catalogue rows within a radius of a direction                ``catalog``
mag_to_electrons       magnitudes to photoelectrons through an aperture             ``catalog``
attitude_matrix, ...   (RA, Dec, roll) in the tetra3 convention, matrices,         ``rotations``
                       quaternions (scalar first)
=====================  ==========================================================  =============
"""

from __future__ import annotations

from startrack.sky.catalog import (
    V_ZERO_POINT_PHOTONS,
    angular_separation,
    apply_proper_motion,
    default_bsc5_path,
    mag_to_electrons,
    radec_to_vectors,
    read_bsc5,
    stars_in_cone,
    vectors_to_radec,
)
from startrack.sky.rotations import (
    as_attitude_matrix,
    attitude_matrix,
    matrix_to_quaternion,
    quaternion_to_matrix,
    radecroll_from_matrix,
)

__all__ = [
    "read_bsc5",
    "default_bsc5_path",
    "apply_proper_motion",
    "radec_to_vectors",
    "vectors_to_radec",
    "angular_separation",
    "stars_in_cone",
    "mag_to_electrons",
    "V_ZERO_POINT_PHOTONS",
    "attitude_matrix",
    "radecroll_from_matrix",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "as_attitude_matrix",
]
