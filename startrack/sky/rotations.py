"""Attitude as rotations: (RA, Dec, roll) in the tetra3 convention, matrices and quaternions."""

from __future__ import annotations

__all__ = [
    "attitude_matrix",
    "radecroll_from_matrix",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "as_attitude_matrix",
]

import numpy as np

from startrack._validate import check_finite
from startrack.errors import ParameterError, ShapeError
from startrack.sky.catalog import radec_to_vectors, vectors_to_radec


def _east_north(ra, dec):
    ra = float(ra)
    dec = float(dec)
    east = np.array([-np.sin(ra), np.cos(ra), 0.0])
    north = np.array([-np.sin(dec) * np.cos(ra), -np.sin(dec) * np.sin(ra), np.cos(dec)])
    return east, north


def attitude_matrix(ra_deg: float, dec_deg: float, roll_deg: float) -> np.ndarray:
    """Rotation matrix ICRS -> camera from boresight RA, Dec and roll (tetra3 convention), degrees.

    Parameters
    ----------
    ra_deg, dec_deg : float
        Boresight right ascension and declination, J2000, degrees.
    roll_deg : float
        Angle of celestial north from image up (towards y = 0), positive
        counter-clockwise on the displayed image, degrees.

    Returns
    -------
    ndarray of shape (3, 3)
        ``R`` with ``v_cam = R @ v_icrs``. Rows: camera x, y, z axes in ICRS.

    Notes
    -----
    With e, n the local east and north unit vectors at the boresight b and
    r the roll, north appears in the image along (x, y) = (-sin r, -cos r)
    and east along (-cos r, sin r) (east is 90 deg counter-clockwise of north
    for an unmirrored sky). Hence x_cam = -cos r e - sin r n,
    y_cam = sin r e - cos r n, z_cam = b.

    Examples
    --------
    >>> R = attitude_matrix(10.0, 20.0, 30.0)
    >>> [round(v, 9) for v in radecroll_from_matrix(R)]
    [10.0, 20.0, 30.0]
    """
    for name, v in (("ra_deg", ra_deg), ("dec_deg", dec_deg), ("roll_deg", roll_deg)):
        check_finite(name, v)
    if abs(dec_deg) > 90:
        raise ParameterError(f"`dec_deg` must be in [-90, 90], got {dec_deg!r}")
    ra, dec, r = np.radians([ra_deg, dec_deg, roll_deg])
    e, n = _east_north(ra, dec)
    b = radec_to_vectors(ra, dec)[0]
    x = -np.cos(r) * e - np.sin(r) * n
    y = np.sin(r) * e - np.cos(r) * n
    return np.stack([x, y, b])


def radecroll_from_matrix(R) -> tuple:
    """Boresight (RA, Dec, roll) in degrees from an attitude matrix (inverse of :func:`attitude_matrix`).

    RA and roll are in [0, 360). At the celestial poles the east/north
    directions are undefined; there RA = atan2 of the boresight (0) and roll
    follows from it consistently.
    """
    R = _check_rotation(R)
    b = R[2]
    ra, dec = vectors_to_radec(b[None, :])
    e, n = _east_north(ra[0], dec[0])
    x = R[0]
    roll = np.arctan2(-x @ n, -x @ e)
    return (float(np.degrees(ra[0])), float(np.degrees(dec[0])), float(np.mod(np.degrees(roll), 360.0)))


def _check_rotation(R, name="R"):
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ShapeError(f"`{name}` must be a 3x3 rotation matrix, got shape {R.shape}")
    check_finite(name, R)
    err = np.abs(R @ R.T - np.eye(3)).max()
    if err > 1e-6 or np.linalg.det(R) < 0:
        raise ParameterError(
            f"`{name}` must be a proper rotation matrix (orthonormal, det +1); |R R^T - I| = {err:.2g}, "
            f"det = {np.linalg.det(R):.6g}"
        )
    return R


def quaternion_to_matrix(q, *, scalar_first: bool = True) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion.

    Parameters
    ----------
    q : array_like of shape (4,)
        (w, x, y, z) with `scalar_first` (default), else (x, y, z, w). It is
        normalised; q and -q give the same matrix. The quaternion represents
        the same rotation as the attitude matrix: ``v_cam = R(q) @ v_icrs``.
    scalar_first : bool
        Order of the components of `q`.

    Returns
    -------
    ndarray of shape (3, 3)
        The rotation matrix (``scipy.spatial.transform.Rotation``, the same
        convention as :func:`matrix_to_quaternion`).
    """
    from scipy.spatial.transform import Rotation  # heavy: loaded on first use

    q = np.asarray(q, dtype=float)
    if q.shape != (4,):
        raise ShapeError(f"`q` must have shape (4,), got {q.shape}")
    check_finite("q", q)
    if np.linalg.norm(q) < 1e-12:
        raise ParameterError(f"`q` must be a non-zero quaternion, got {q.tolist()}")
    xyzw = np.roll(q, -1) if scalar_first else q  # scipy: scalar last
    return Rotation.from_quat(xyzw).as_matrix()


def matrix_to_quaternion(R, *, scalar_first: bool = True) -> np.ndarray:
    """Unit quaternion (4,) of a rotation matrix, with a non-negative scalar part.

    (w, x, y, z) with `scalar_first` (default), else (x, y, z, w); the inverse
    of :func:`quaternion_to_matrix`.

    Examples
    --------
    >>> q = matrix_to_quaternion(attitude_matrix(10.0, 20.0, 30.0))
    >>> bool(np.allclose(quaternion_to_matrix(q), attitude_matrix(10.0, 20.0, 30.0)))
    True
    """
    from scipy.spatial.transform import Rotation  # heavy: loaded on first use

    R = _check_rotation(R)
    x, y, z, w = Rotation.from_matrix(R).as_quat()  # scipy: scalar last
    q = np.array([w, x, y, z])
    if q[0] < 0:
        q = -q
    return q if scalar_first else np.roll(q, -1)


def as_attitude_matrix(attitude) -> np.ndarray:
    """An attitude matrix from a (3, 3) matrix, a quaternion (w, x, y, z), or (ra_deg, dec_deg, roll_deg).

    Also accepts a dict with keys ``ra_deg``, ``dec_deg``, ``roll_deg`` or ``quaternion``.
    """
    if isinstance(attitude, dict):
        if "quaternion" in attitude:
            return quaternion_to_matrix(attitude["quaternion"])
        try:
            return attitude_matrix(attitude["ra_deg"], attitude["dec_deg"], attitude["roll_deg"])
        except KeyError as exc:
            raise ParameterError(
                f"`attitude` dict needs ra_deg, dec_deg, roll_deg or quaternion; got keys {sorted(attitude)}"
            ) from exc
    a = np.asarray(attitude, dtype=float)
    if a.shape == (3, 3):
        return _check_rotation(a, "attitude")
    if a.shape == (4,):
        return quaternion_to_matrix(a)
    if a.shape == (3,):
        return attitude_matrix(*a)
    raise ShapeError(
        f"`attitude` must be a 3x3 matrix, a quaternion (4,) or (ra_deg, dec_deg, roll_deg), got shape {a.shape}"
    )
