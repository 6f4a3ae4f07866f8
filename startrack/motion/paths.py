"""Image-plane paths of stars during an exposure: uniform streaks, or catalogue stars seen along a trajectory.

A :class:`StarPaths` answers "where is the image of star i at time t" for
many (i, t) at once (:meth:`StarPaths.positions`), and from that gives each
star's mid-exposure position and streak (:meth:`StarPaths.streaks`).

Mid-exposure, rolling shutter included: a star at row coordinate y is
exposed around ``t_mid(y) = exposure.row_mid_s(y, n_rows)`` (see
:mod:`startrack.motion.timing`), so its mid-exposure position solves
``(x, y) = p(t_mid(y))``; the fixed point is found by iteration (it
contracts by ``|dy/dt| * line_time``, far below 1 for any real tracker). The
streak is ``p(t_mid + T/2) - p(t_mid - T/2)`` with T the exposure length.
"""

from __future__ import annotations

__all__ = ["StarPaths", "LinearPaths", "SkyPaths", "image_streaks"]

import numpy as np

from startrack._validate import as_real, check_count, check_finite
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError
from startrack.motion.timing import Exposure
from startrack.motion.trajectory import Trajectory
from startrack.sky import radec_to_vectors
from startrack.table import Table

#: samples along the exposure for the path length (a polyline through them)
_LENGTH_SAMPLES = 9
#: fixed-point iterations for the rolling-shutter mid-exposure position, and their tolerance (px)
_MID_ITERATIONS = 50
_MID_TOL_PX = 1e-10


class StarPaths:
    """Where the images of `n` stars are during one :class:`~startrack.motion.Exposure`.

    Subclasses implement :meth:`positions`; the rest follows from it.
    """

    #: number of stars
    n: int
    #: the exposure the paths belong to
    exposure: Exposure

    def positions(self, star, t_s) -> np.ndarray:
        """Image positions (N, 2) = (x, y) px of stars `star` (N,) at times `t_s` (N,), s; NaN behind the camera."""
        raise NotImplementedError

    def describe(self) -> dict:
        """Plain-JSON description of the paths (for sidecars)."""
        raise NotImplementedError

    def mid_exposure(self, n_rows: int):
        """Each star's mid-exposure time (n,) s and position (n, 2) px on a frame of `n_rows` rows.

        With a global shutter every star has ``exposure.mid_s``; with a
        rolling shutter, the fixed point of the module docstring.
        """
        n_rows = check_count("n_rows", n_rows)
        idx = np.arange(self.n)
        t = np.full(self.n, self.exposure.mid_s)
        xy = self.positions(idx, t)
        if not self.exposure.rolling or self.n == 0:
            return t, xy
        for _ in range(_MID_ITERATIONS):
            y = xy[:, 1]
            t = np.where(np.isfinite(y), self.exposure.row_mid_s(np.nan_to_num(y), n_rows), t)
            new = self.positions(idx, t)
            step = np.nanmax(np.abs(new - xy)) if np.isfinite(new).any() else 0.0
            xy = new
            if not step > _MID_TOL_PX:
                break
        return t, xy

    def streaks(self, n_rows: int) -> Table:
        """Mid-exposure positions and streaks of all stars, one row per star.

        Columns: ``x``, ``y`` (px at mid-exposure), ``t_mid_s`` (s),
        ``x_start``, ``y_start``, ``x_end``, ``y_end`` (px at ``t_mid_s -/+
        T/2``), ``dx``, ``dy`` (px, end minus start) and ``length_px`` (the
        path length, px: a polyline through 9 instants, >= hypot(dx, dy)).
        """
        t_mid, xy = self.mid_exposure(n_rows)
        half = 0.5 * self.exposure.length_s
        idx = np.arange(self.n)
        frac = np.linspace(-0.5, 0.5, _LENGTH_SAMPLES)
        tt = t_mid[:, None] + 2 * half * frac[None, :]
        pts = self.positions(np.repeat(idx, len(frac)), tt.ravel()).reshape(self.n, len(frac), 2)
        start, end = pts[:, 0], pts[:, -1]
        length = np.hypot(*np.moveaxis(np.diff(pts, axis=1), -1, 0)).sum(axis=1) if self.n else np.zeros(0)
        return Table({"x": xy[:, 0], "y": xy[:, 1], "t_mid_s": t_mid, "x_start": start[:, 0], "y_start": start[:, 1],
                      "x_end": end[:, 0], "y_end": end[:, 1], "dx": end[:, 0] - start[:, 0],
                      "dy": end[:, 1] - start[:, 1], "length_px": length})


def _column(name, value, n):
    arr = as_real(name, value)
    arr = np.broadcast_to(arr, (n,)) if arr.ndim == 0 else arr
    if arr.shape != (n,):
        raise ShapeError(f"`{name}` must have shape ({n},), got {arr.shape}")
    check_finite(name, arr)
    return np.array(arr, dtype=float)


class LinearPaths(StarPaths):
    """Uniform image motion: star i moves by (dx_i, dy_i) px during the exposure.

    Parameters
    ----------
    x, y : (n,) float
        Positions at each star's own mid-exposure time, px.
    dx, dy : (n,) float or float
        Image motion during the exposure, px (end minus start); a single
        value applies to every star.
    exposure : Exposure, optional
        Default: a 1 s global-shutter exposure (the motion is given in px
        per exposure, so only a rolling shutter makes the timing matter).
    n_rows : int, optional
        Rows of the frame (needed with a rolling shutter for the row times).
    """

    def __init__(self, x, y, dx, dy, exposure: Exposure | None = None, n_rows: int | None = None):
        x = np.atleast_1d(as_real("x", x))
        if x.ndim != 1:
            raise ShapeError(f"`x` must be 1-D, got shape {x.shape}")
        n = self.n = len(x)
        self.x = _column("x", x, n)
        self.y = _column("y", y, n)
        self.dx = _column("dx", dx, n)
        self.dy = _column("dy", dy, n)
        self.exposure = Exposure(1.0) if exposure is None else exposure
        if not isinstance(self.exposure, Exposure):
            raise ParameterError(f"`exposure` must be an Exposure, got {type(exposure).__name__}")
        if self.exposure.rolling and n_rows is None:
            raise ParameterError("`n_rows` is needed with a rolling-shutter exposure (readout_s > 0)")
        self.n_rows = None if n_rows is None else check_count("n_rows", n_rows)
        if self.exposure.rolling:
            self._t_mid = self.exposure.row_mid_s(self.y, self.n_rows)
        else:
            self._t_mid = np.full(n, self.exposure.mid_s)

    def positions(self, star, t_s) -> np.ndarray:
        star = np.asarray(star, dtype=np.int64)
        f = (np.asarray(t_s, dtype=float) - self._t_mid[star]) / self.exposure.length_s
        return np.column_stack([self.x[star] + f * self.dx[star], self.y[star] + f * self.dy[star]])

    def describe(self) -> dict:
        return {"type": "linear", "exposure": self.exposure.describe()}


class SkyPaths(StarPaths):
    """Catalogue stars seen through `camera` along `trajectory` during `exposure`.

    Parameters
    ----------
    camera : Camera
    trajectory : Trajectory
    exposure : Exposure
    ra, dec : (n,) float
        Star directions, radians (ICRS).
    """

    def __init__(self, camera: Camera, trajectory: Trajectory, exposure: Exposure, ra, dec):
        if not isinstance(camera, Camera):
            raise ParameterError(f"`camera` must be a Camera, got {type(camera).__name__}")
        if not isinstance(trajectory, Trajectory):
            raise ParameterError(f"`trajectory` must be a Trajectory, got {type(trajectory).__name__}")
        if not isinstance(exposure, Exposure):
            raise ParameterError(f"`exposure` must be an Exposure, got {type(exposure).__name__}")
        ra = np.atleast_1d(as_real("ra", ra))
        dec = np.atleast_1d(as_real("dec", dec))
        if ra.shape != dec.shape or ra.ndim != 1:
            raise ShapeError(f"`ra` and `dec` must be 1-D of the same length, got {ra.shape} and {dec.shape}")
        check_finite("ra", ra)
        check_finite("dec", dec)
        self.camera, self.trajectory, self.exposure = camera, trajectory, exposure
        self.n = len(ra)
        self.vectors = radec_to_vectors(ra, dec).reshape(-1, 3)
        lo, hi = trajectory.t_range_s
        last = exposure.last_end_s(camera.shape[0])
        if exposure.start_s < lo or last > hi:
            raise ParameterError(
                f"`exposure` [{exposure.start_s!r}, {last!r}] s is not within the trajectory's times "
                f"[{lo!r}, {hi!r}] s")

    def positions(self, star, t_s) -> np.ndarray:
        star = np.asarray(star, dtype=np.int64).ravel()
        t = np.asarray(t_s, dtype=float).ravel()
        if len(t) == 0:
            return np.zeros((0, 2))
        times, inv = np.unique(t, return_inverse=True)
        mats = self.trajectory.matrices(times)
        v_cam = np.einsum("nij,nj->ni", mats[inv.ravel()], self.vectors[star])
        return self.camera.vectors_to_pixels(v_cam)

    def describe(self) -> dict:
        return {"type": "sky", "trajectory": self.trajectory.describe(), "exposure": self.exposure.describe()}


def image_streaks(camera: Camera, trajectory: Trajectory, exposure: Exposure, ra, dec) -> Table:
    """Mid-exposure positions and streak vectors of sky directions seen along a trajectory.

    Parameters
    ----------
    camera : Camera
        Its rows set the rolling-shutter line time.
    trajectory : Trajectory
    exposure : Exposure
    ra, dec : (n,) float
        Directions, radians (ICRS).

    Returns
    -------
    Table
        As :meth:`StarPaths.streaks`: ``x``, ``y``, ``t_mid_s``, ``x_start``,
        ``y_start``, ``x_end``, ``y_end``, ``dx``, ``dy``, ``length_px``
        (NaN for directions behind the camera).

    Examples
    --------
    >>> from startrack.camera import Camera
    >>> cam = Camera.from_fov(10.0, (512, 512))
    >>> tr = Trajectory.constant_rate((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    >>> s = image_streaks(cam, tr, Exposure(0.1), [0.0], [0.0])
    >>> round(float(s["dx"][0] / (cam.focal_length_px * np.radians(0.1))), 4)   # -f * wy * T
    -1.0
    """
    return SkyPaths(camera, trajectory, exposure, ra, dec).streaks(camera.shape[0])
