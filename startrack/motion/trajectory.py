"""Attitude as a function of time: a constant body rate, or a sampled quaternion series interpolated by SLERP.

Convention
----------
The attitude at time t is the rotation ``R(t)`` with ``v_cam = R(t) @ v_icrs``
(as :func:`startrack.sky.attitude_matrix`); as a
:class:`scipy.spatial.transform.Rotation` ``r``, ``r.as_matrix() == R`` and
``r.apply(v_icrs) == v_cam``.

The body rate ``w`` (deg/s, components on the camera axes x, y, z) is the
angular velocity of the camera frame: the camera turns by ``+w``, so a fixed
star's camera-frame direction turns the other way,

    d v_cam / dt = -w x v_cam,      R(t) = exp(-[w]x (t - t0)) R(t0).

Seen on the image (x right, y down, z the boresight into the scene) with a
focal length f px, near the boresight:

* ``w = (0, wy, 0)`` turns the boresight towards +x: stars move along -x at
  ``f * wy`` px/s (wy in rad/s);
* ``w = (wx, 0, 0)`` turns the boresight towards -y: stars move along +y at
  ``f * wx`` px/s;
* ``w = (0, 0, wz)`` rolls the image counter-clockwise as displayed (y down)
  at wz: the tetra3 roll (angle of north from image up, counter-clockwise)
  grows at ``wz`` deg/s while RA and Dec stay.
"""

from __future__ import annotations

__all__ = ["Trajectory"]

import math

import numpy as np

from startrack._validate import as_real, check_finite
from startrack.errors import ParameterError, ShapeError
from startrack.sky import as_attitude_matrix, radecroll_from_matrix

#: largest deviation of |q| from 1 accepted for a sampled quaternion
QUATERNION_NORM_TOL = 1e-6


def _rotation_cls():
    from scipy.spatial.transform import Rotation  # heavy: loaded on first use

    return Rotation


def _quat_list(q_wxyz) -> list:
    return [float(v) for v in np.asarray(q_wxyz, dtype=float).ravel()]


def _from_wxyz(q_wxyz):
    """Rotation(s) from stored scalar-first quaternions (the one path both constructors and from_dict take)."""
    q = np.asarray(q_wxyz, dtype=float)
    return _rotation_cls().from_quat(np.roll(q, -1, axis=-1))


def _as_wxyz(rot) -> np.ndarray:
    q = np.roll(np.asarray(rot.as_quat(), dtype=float), 1, axis=-1)
    return q


def _times(name, t_s):
    t = as_real(name, t_s)
    check_finite(name, t)
    return t


class Trajectory:
    """Attitude of the camera against time (immutable).

    Build with :meth:`constant_rate` or :meth:`from_quaternions` (or
    :meth:`from_dict` from a sidecar); see the module docstring for the
    rotation and body-rate conventions.

    Examples
    --------
    >>> tr = Trajectory.constant_rate((10.0, 20.0, 30.0), (0.0, 0.0, 1.0))
    >>> [round(float(v), 6) for v in tr.radecroll(2.0)[0]]
    [10.0, 20.0, 32.0]
    """

    __slots__ = ("_kind", "_q", "_rate", "_t0", "_t", "_rot", "_slerp")

    def __init__(self, *_args, **_kwargs):
        raise TypeError("build a Trajectory with Trajectory.constant_rate(), .from_quaternions() or .from_dict()")

    def __setattr__(self, name, value):
        raise AttributeError("Trajectory is immutable")

    def __delattr__(self, name):
        raise AttributeError("Trajectory is immutable")

    @classmethod
    def _make(cls, **fields):
        obj = object.__new__(cls)
        for k, v in fields.items():
            object.__setattr__(obj, k, v)
        return obj

    # -- constructors -----------------------------------------------------------------
    @classmethod
    def constant_rate(cls, attitude0, rate_deg_s, t0_s: float = 0.0) -> Trajectory:
        """A constant body rate from an initial attitude.

        Parameters
        ----------
        attitude0 : scipy Rotation, (ra_deg, dec_deg, roll_deg), 3x3 matrix, quaternion (w, x, y, z) or dict
            The attitude at `t0_s` (ICRS -> camera); anything
            :func:`startrack.sky.as_attitude_matrix` takes, or a single
            :class:`~scipy.spatial.transform.Rotation`.
        rate_deg_s : (3,) float
            Body rate (wx, wy, wz) on the camera axes, deg/s.
        t0_s : float
            Time of `attitude0`, s.
        """
        Rotation = _rotation_cls()
        if isinstance(attitude0, Rotation):
            if not attitude0.single:
                raise ParameterError(f"`attitude0` must be a single Rotation, got a stack of {len(attitude0)}")
            q = _as_wxyz(attitude0)
        else:
            q = _as_wxyz(Rotation.from_matrix(as_attitude_matrix(attitude0)))
        rate = as_real("rate_deg_s", rate_deg_s)
        if rate.shape != (3,):
            raise ShapeError(f"`rate_deg_s` must be three numbers (wx, wy, wz) deg/s, got shape {rate.shape}")
        check_finite("rate_deg_s", rate)
        t0 = as_real("t0_s", t0_s)
        if t0.ndim != 0 or not math.isfinite(float(t0)):
            raise ParameterError(f"`t0_s` must be one finite time in s, got {t0_s!r}")
        return cls._constant(_quat_list(q), [float(v) for v in rate], float(t0))

    @classmethod
    def _constant(cls, q, rate, t0):
        return cls._make(_kind="constant_rate", _q=tuple(q), _rate=np.array(rate, float), _t0=t0, _t=None,
                         _rot=_from_wxyz(q), _slerp=None)

    @classmethod
    def from_quaternions(cls, t_s, q_wxyz) -> Trajectory:
        """A sampled attitude series, interpolated by SLERP (constant body rate between samples).

        Parameters
        ----------
        t_s : (m,) float
            Sample times, s, finite and strictly increasing, m >= 2.
        q_wxyz : (m, 4) float
            Unit quaternions (w, x, y, z) of the attitude ICRS -> camera
            (``v_cam = R(q) @ v_icrs``), |q| within 1e-6 of 1; q and -q are
            the same attitude (SLERP takes the shorter arc).
        """
        t = as_real("t_s", t_s)
        q = as_real("q_wxyz", q_wxyz)
        if t.ndim != 1:
            raise ShapeError(f"`t_s` must be a 1-D array of sample times, got shape {t.shape}")
        if len(t) < 2:
            raise ParameterError(f"`t_s` must hold at least 2 samples to interpolate, got {len(t)}")
        if q.shape != (len(t), 4):
            raise ShapeError(f"`q_wxyz` must have shape ({len(t)}, 4) (one (w, x, y, z) per time), got {q.shape}")
        check_finite("t_s", t)
        check_finite("q_wxyz", q)
        steps = np.diff(t)
        if not np.all(steps > 0):
            i = int(np.flatnonzero(steps <= 0)[0])
            raise ParameterError(
                f"`t_s` must be strictly increasing, got t[{i}] = {t[i]!r} then t[{i + 1}] = {t[i + 1]!r}"
            )
        norm = np.linalg.norm(q, axis=1)
        bad = np.abs(norm - 1.0) > QUATERNION_NORM_TOL
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ParameterError(
                f"`q_wxyz` must be unit quaternions (|q| within {QUATERNION_NORM_TOL:g} of 1), got |q[{i}]| = "
                f"{norm[i]:.9g}"
            )
        return cls._sampled([float(v) for v in t], [_quat_list(row) for row in q])

    @classmethod
    def _sampled(cls, t, q):
        from scipy.spatial.transform import Slerp  # heavy: loaded on first use

        rot = _from_wxyz(q)
        return cls._make(_kind="quaternions", _q=tuple(tuple(r) for r in q), _rate=None, _t0=None,
                         _t=np.array(t, float), _rot=rot, _slerp=Slerp(np.array(t, float), rot))

    @classmethod
    def from_dict(cls, d: dict) -> Trajectory:
        """The trajectory of a :meth:`describe` dict (the same rotations, bit for bit)."""
        if not isinstance(d, dict) or d.get("type") not in ("constant_rate", "quaternions"):
            raise ParameterError(f"`d` must be a Trajectory.describe() dict with type 'constant_rate' or "
                                 f"'quaternions', got {d!r:.80}")
        if d["type"] == "constant_rate":
            q = np.asarray(d["quaternion_wxyz"], float)
            if q.shape != (4,):
                raise ShapeError(f"`quaternion_wxyz` must have 4 components, got shape {q.shape}")
            check_finite("quaternion_wxyz", q)
            check_finite("rate_deg_s", d["rate_deg_s"])
            return cls._constant(_quat_list(q), [float(v) for v in d["rate_deg_s"]], float(d["t0_s"]))
        return cls.from_quaternions(d["t_s"], d["quaternion_wxyz"])

    # -- queries ------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        """``"constant_rate"`` or ``"quaternions"``."""
        return self._kind

    @property
    def t_range_s(self) -> tuple:
        """(first, last) time the trajectory is defined at, s (infinite for a constant rate)."""
        if self._kind == "constant_rate":
            return (-math.inf, math.inf)
        return (float(self._t[0]), float(self._t[-1]))

    def _check_times(self, t):
        lo, hi = self.t_range_s
        if t.size and (t.min() < lo or t.max() > hi):
            bad = t.min() if t.min() < lo else t.max()
            raise ParameterError(f"`t_s` = {float(bad)!r} s lies outside the trajectory's samples [{lo!r}, {hi!r}] s")

    def at(self, t_s):
        """Attitude(s) at time(s) `t_s` (s): a single Rotation for a scalar, a stack of len(t) for an array."""
        t = _times("t_s", t_s)
        self._check_times(t)
        flat = np.atleast_1d(t).ravel()
        if self._kind == "constant_rate":
            step = _rotation_cls().from_rotvec(-np.radians(self._rate)[None, :] * (flat - self._t0)[:, None])
            out = step * self._rot
        else:
            out = self._slerp(flat)
        return out[0] if t.ndim == 0 else out

    def matrices(self, t_s) -> np.ndarray:
        """Attitude matrices (n, 3, 3) (``v_cam = R @ v_icrs``) at times `t_s` (s)."""
        r = self.at(np.atleast_1d(_times("t_s", t_s)).ravel())
        return r.as_matrix().reshape(-1, 3, 3)

    def rate_deg_s(self, t_s) -> np.ndarray:
        """Body rate (n, 3), deg/s on the camera axes, at times `t_s` (s).

        For a sampled series, the constant rate of the SLERP interval that
        holds t (at a sample time, the interval that starts there; at the last
        sample, the interval that ends there).
        """
        t = np.atleast_1d(_times("t_s", t_s)).ravel()
        self._check_times(t)
        if self._kind == "constant_rate":
            return np.tile(self._rate, (len(t), 1))
        i = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._t) - 2)
        rel = self._rot[i + 1] * self._rot[i].inv()
        dt = (self._t[i + 1] - self._t[i])[:, None]
        return -np.degrees(rel.as_rotvec().reshape(-1, 3)) / dt

    def radecroll(self, t_s) -> np.ndarray:
        """(n, 3) boresight RA, Dec and roll (tetra3 convention), deg, at times `t_s` (s)."""
        return np.array([radecroll_from_matrix(m) for m in self.matrices(t_s)], dtype=float).reshape(-1, 3)

    def describe(self) -> dict:
        """Plain-JSON description; :meth:`from_dict` rebuilds the same rotations bit for bit."""
        conv = "v_cam = R(t) v_icrs; body rate on camera axes, R(t) = exp(-[w]x (t - t0)) R(t0)"
        if self._kind == "constant_rate":
            return {"type": "constant_rate", "quaternion_wxyz": list(self._q), "rate_deg_s": self._rate.tolist(),
                    "t0_s": self._t0, "convention": conv}
        return {"type": "quaternions", "t_s": self._t.tolist(), "quaternion_wxyz": [list(r) for r in self._q],
                "interpolation": "slerp", "convention": conv}

    def __reduce__(self):  # pickling (process pools, dask) rebuilds through the sidecar form, bit for bit
        return (Trajectory.from_dict, (self.describe(),))

    def __eq__(self, other):
        return isinstance(other, Trajectory) and self.describe() == other.describe()

    def __hash__(self):
        return hash(repr(self.describe()))

    def __repr__(self):
        if self._kind == "constant_rate":
            ra, dec, roll = radecroll_from_matrix(self._rot.as_matrix())
            return (f"Trajectory.constant_rate(radecroll_deg=({ra:.6g}, {dec:.6g}, {roll:.6g}), "
                    f"rate_deg_s={tuple(round(float(v), 9) for v in self._rate)}, t0_s={self._t0!r})")
        return f"Trajectory.from_quaternions(<{len(self._t)} samples in [{self._t[0]!r}, {self._t[-1]!r}] s>)"
