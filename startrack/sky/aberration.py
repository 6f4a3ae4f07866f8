"""Stellar aberration: the apparent direction of a star seen by a moving observer.

An observer moving with velocity **v** relative to the solar-system
barycentre sees a star of (astrometric, catalogue) direction **u** at the
apparent direction (special relativity, beta = v / c, gamma = 1 / sqrt(1 - beta^2))

    u' = (u / gamma + beta + gamma / (1 + gamma) (u . beta) beta) / (1 + u . beta),

shifted towards the direction of motion (the apex) by about
``|beta| sin(theta)`` (theta the angle from the apex): up to 20.5 arcsec for
the Earth's orbital velocity (annual aberration, about 30 km/s), plus up to
5 arcsec for a spacecraft's orbital velocity, 0.3 arcsec for the Earth's
rotation (diurnal aberration, not included in :func:`earth_velocity_kms`).
:func:`unaberrate` is the exact inverse (the same formula with -beta).

The Earth's barycentric velocity (:func:`earth_velocity_kms`) comes from the
Keplerian orbit of the Earth-Moon barycentre (J2000 mean elements and rates
of Standish, "Keplerian Elements for Approximate Positions of the Major
Planets", JPL), rotated from the J2000 ecliptic to ICRS axes. It leaves out
the Earth's monthly motion about the Earth-Moon barycentre (12 m/s) and the
Sun's motion about the barycentre (up to 15 m/s): the velocity is good to
about 0.03 km/s, the aberration to about 0.02 arcsec, between 1800 and 2050.

Velocities are km/s in ICRS axes (barycentric); epochs are decimal Julian
years (2000.0 = J2000.0, 2000-01-01 12:00 TT; the 69 s between UTC and TT do
not matter here).

References
----------
Klioner, S. A., "A practical relativistic model for microarcsecond
astrometry in space", AJ 125, 1580 (2003), Eq. (7) (aberration, without the
gravitational term). Urban, S. E. & Seidelmann, P. K. (eds.), *Explanatory
Supplement to the Astronomical Almanac*, 3rd ed. (2013), Sec. 7.2.3.
"""

from __future__ import annotations

__all__ = [
    "SPEED_OF_LIGHT_KMS",
    "check_velocity_kms",
    "earth_velocity_kms",
    "aberration_velocity",
    "aberrate",
    "unaberrate",
    "aberration_arcsec",
    "apparent_places",
]

import math

import numpy as np

from startrack._validate import as_real, check_finite
from startrack.errors import ParameterError, ShapeError
from startrack.sky.catalog import angular_separation, apply_proper_motion, radec_to_vectors, vectors_to_radec
from startrack.table import Table
from startrack.units import ARCSEC_PER_RAD, RAD_PER_DEG

#: speed of light, km/s (exact)
SPEED_OF_LIGHT_KMS = 299792.458
#: astronomical unit, km (IAU 2012, exact)
AU_KM = 149597870.7
#: mean obliquity of the ecliptic at J2000.0, degrees (IAU 2006: 84381.406 arcsec)
OBLIQUITY_J2000_DEG = 84381.406 / 3600.0

# Earth-Moon barycentre, J2000 ecliptic and equinox: value at J2000 and rate per Julian century
_A_AU = (1.00000261, 0.00000562)
_ECC = (0.01671123, -0.00004392)
_MEAN_LONGITUDE_DEG = (100.46457166, 35999.37244981)
_PERIHELION_DEG = (102.93768193, 0.32327364)


def check_velocity_kms(name: str, velocity) -> np.ndarray:
    """`velocity` as a float array (3,), km/s; ParameterError unless finite and slower than light."""
    v = as_real(name, velocity, copy=True)
    if v.shape != (3,):
        raise ShapeError(f"`{name}` must be a velocity vector (vx, vy, vz) in km/s, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"`{name}` must be finite (km/s), got {v.tolist()}")
    speed = float(np.linalg.norm(v))
    if speed >= SPEED_OF_LIGHT_KMS:
        raise ParameterError(f"`{name}` has a speed of {speed:.6g} km/s; it must be below the speed of light "
                             f"({SPEED_OF_LIGHT_KMS:.9g} km/s)")
    return v


def earth_velocity_kms(epoch) -> np.ndarray:
    """Barycentric velocity of the Earth at `epoch`, km/s, ICRS axes (accuracy about 0.03 km/s, 1800-2050).

    Parameters
    ----------
    epoch : float
        Decimal Julian year (e.g. 2019.574).

    Returns
    -------
    ndarray (3,)
        (vx, vy, vz), km/s; its length is 29.3-30.3 km/s over the year.

    Examples
    --------
    >>> v = earth_velocity_kms(2000.0)
    >>> 29.0 < float(np.linalg.norm(v)) < 31.0
    True
    """
    check_finite("epoch", epoch)
    epoch = float(epoch)
    if not 1000.0 <= epoch <= 3000.0:
        raise ParameterError(f"`epoch` must be a decimal year in 1000-3000 (the orbit's elements hold near J2000), "
                             f"got {epoch!r}")
    t = (epoch - 2000.0) / 100.0  # Julian centuries
    a = _A_AU[0] + _A_AU[1] * t
    e = _ECC[0] + _ECC[1] * t
    peri = (_PERIHELION_DEG[0] + _PERIHELION_DEG[1] * t) * RAD_PER_DEG
    mean_anomaly = (_MEAN_LONGITUDE_DEG[0] + _MEAN_LONGITUDE_DEG[1] * t) * RAD_PER_DEG - peri
    # mean motion of the anomaly, rad/day
    n = (_MEAN_LONGITUDE_DEG[1] - _PERIHELION_DEG[1]) * RAD_PER_DEG / 36525.0
    m = math.remainder(mean_anomaly, 2.0 * math.pi)
    ecc_anomaly = m + e * math.sin(m)
    for _ in range(20):  # Kepler's equation E - e sin E = M by Newton's method
        step = (ecc_anomaly - e * math.sin(ecc_anomaly) - m) / (1.0 - e * math.cos(ecc_anomaly))
        ecc_anomaly -= step
        if abs(step) < 1e-15:
            break
    rate = n / (1.0 - e * math.cos(ecc_anomaly))
    vx = -a * math.sin(ecc_anomaly) * rate
    vy = a * math.sqrt(1.0 - e * e) * math.cos(ecc_anomaly) * rate
    # orbit plane (x to perihelion) -> J2000 ecliptic (inclination below 1e-4 deg: left out) -> ICRS
    ce, se = math.cos(peri), math.sin(peri)
    v_ecl = np.array([ce * vx - se * vy, se * vx + ce * vy, 0.0])
    eps = OBLIQUITY_J2000_DEG * RAD_PER_DEG
    v_eq = np.array([v_ecl[0], math.cos(eps) * v_ecl[1] - math.sin(eps) * v_ecl[2],
                     math.sin(eps) * v_ecl[1] + math.cos(eps) * v_ecl[2]])
    return v_eq * AU_KM / 86400.0


def aberration_velocity(aberration=None, epoch=None, velocity_kms=None):
    """The observer velocity an aberration switch asks for, km/s (3,), or None when it is off.

    Parameters
    ----------
    aberration : bool or None
        True: correct for aberration, with `velocity_kms` if given, else the
        Earth's velocity at `epoch` (annual aberration). False: off. None
        (default): on exactly when `velocity_kms` is given.
    epoch : float, optional
        Decimal Julian year.
    velocity_kms : array_like (3,), optional
        The observer's barycentric velocity, km/s, ICRS axes (a spacecraft:
        ``earth_velocity_kms(epoch) + v_orbit``).

    Raises
    ------
    ParameterError
        A NaN epoch or velocity, a velocity at or above the speed of light,
        `aberration` True without an epoch or velocity, or a velocity with
        `aberration` False.
    """
    if aberration not in (None, True, False):
        raise ParameterError(f"`aberration` must be True, False or None, got {aberration!r}")
    if epoch is not None:
        check_finite("epoch", epoch)
    if velocity_kms is not None:
        v = check_velocity_kms("observer_velocity_kms", velocity_kms)
        if aberration is False:
            raise ParameterError("`observer_velocity_kms` is given but `aberration` is False; give one or the other")
        return v
    if not aberration:
        return None
    if epoch is None:
        raise ParameterError("`aberration`=True needs the observer's velocity: an `epoch` (annual aberration) or "
                             "`observer_velocity_kms`")
    return earth_velocity_kms(epoch)


def _unit_rows(vectors):
    u = as_real("vectors", vectors, copy=True)
    if u.ndim == 1:
        u = u[None, :]
    if u.ndim != 2 or u.shape[1] != 3:
        raise ShapeError(f"`vectors` must have shape (n, 3), got {np.shape(vectors)}")
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def _shift(u, beta):
    b2 = float(beta @ beta)
    gamma = 1.0 / math.sqrt(1.0 - b2)
    ub = u @ beta
    out = (u / gamma + beta[None, :] + (gamma / (1.0 + gamma)) * ub[:, None] * beta[None, :]) / (1.0 + ub)[:, None]
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def aberrate(vectors, velocity_kms) -> np.ndarray:
    """Apparent directions (n, 3) of astrometric unit vectors `vectors` (n, 3) seen at `velocity_kms` (km/s)."""
    v = check_velocity_kms("velocity_kms", velocity_kms)
    return _shift(_unit_rows(vectors), v / SPEED_OF_LIGHT_KMS)


def unaberrate(vectors, velocity_kms) -> np.ndarray:
    """Astrometric directions (n, 3) of apparent unit vectors (n, 3) seen at `velocity_kms` (inverse of aberrate)."""
    v = check_velocity_kms("velocity_kms", velocity_kms)
    return _shift(_unit_rows(vectors), -v / SPEED_OF_LIGHT_KMS)


def aberration_arcsec(vectors, velocity_kms) -> np.ndarray:
    """Angle (n,) between the astrometric and the apparent direction of each vector, arcsec."""
    u = _unit_rows(vectors)
    return angular_separation(u, aberrate(u, velocity_kms)) * ARCSEC_PER_RAD


def apparent_places(catalog: Table, velocity_kms, *, epoch=None) -> Table:
    """A catalogue moved to `epoch` by proper motion, then to its apparent directions for `velocity_kms`.

    Parameters
    ----------
    catalog : Table
        ``ra``, ``dec`` (rad; and ``pm_ra``, ``pm_dec`` for `epoch`).
    velocity_kms : array_like (3,)
        Observer's barycentric velocity, km/s.
    epoch : float, optional
        Apply proper motion to this epoch first.

    Returns
    -------
    Table
        A copy with the apparent ``ra``, ``dec`` and ``meta["aberration_velocity_kms"]``.
    """
    v = check_velocity_kms("velocity_kms", velocity_kms)
    cat = apply_proper_motion(catalog, epoch) if epoch is not None else catalog.copy()
    ra, dec = vectors_to_radec(aberrate(radec_to_vectors(cat["ra"], cat["dec"]), v))
    cat["ra"] = ra
    cat["dec"] = dec
    cat.meta["aberration_velocity_kms"] = v.tolist()
    return cat
