"""A catalogue field: the stars a camera sees at an attitude (or along a trajectory), rendered into one frame."""

from __future__ import annotations

__all__ = ["render_sky"]

import numpy as np

from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.motion import Exposure, SkyPaths, Trajectory
from startrack.psf import PSF
from startrack.rendering.frame import render
from startrack.rendering.stars import stars_from_catalog
from startrack.sky.aberration import aberration_velocity, apparent_places
from startrack.table import Table


def _motion_margin(camera: Camera, trajectory: Trajectory, exposure: Exposure) -> float:
    """Largest image motion (px) of a 5 x 5 grid of frame points between mid-exposure and any row's window."""
    h, w = camera.shape
    gx, gy = np.meshgrid(np.linspace(-0.5, w - 0.5, 5), np.linspace(-0.5, h - 0.5, 5))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    ra, dec = camera.pixels_to_radec(grid, trajectory.at(exposure.mid_s).as_matrix())
    paths = SkyPaths(camera, trajectory, exposure, ra, dec)
    times = np.linspace(exposure.start_s, exposure.last_end_s(h), 9)
    idx = np.repeat(np.arange(len(grid)), len(times))
    pos = paths.positions(idx, np.tile(times, len(grid))).reshape(len(grid), len(times), 2)
    streak = pos[:, -1, :] - pos[:, 0, :]  # first row's start to last row's end, per grid point
    too_long = ~np.isfinite(pos).all(axis=(1, 2)) | (np.abs(streak[:, 0]) >= w) | (np.abs(streak[:, 1]) >= h)
    if too_long.any():
        rate = np.linalg.norm(trajectory.rate_deg_s(exposure.mid_s))
        i = int(np.flatnonzero(too_long)[0])
        what = (f"({streak[i, 0]:.4g}, {streak[i, 1]:.4g}) px" if np.isfinite(streak[i]).all()
                else "beyond the camera's field")
        raise ParameterError(
            f"the trajectory moves the image too far during the exposure: at {rate:.4g} deg/s for "
            f"{exposure.last_end_s(h) - exposure.start_s:.4g} s a streak of frame point ({grid[i, 0]:.1f}, "
            f"{grid[i, 1]:.1f}) reaches {what}, longer than the frame {(h, w)} (|dx| < W and |dy| < H); "
            "use a lower rate or a shorter exposure")
    move = np.hypot(*np.moveaxis(pos - grid[:, None, :], -1, 0))
    return float(np.nanmax(move))


def render_sky(
    catalog: Table,
    camera,
    attitude,
    psf: PSF,
    detector: Detector,
    *,
    aperture_mm: float,
    mag_limit=None,
    epoch=None,
    zero_point_photons=None,
    throughput: float = 1.0,
    rng=None,
    noise: bool = True,
    stamp_size=None,
    trajectory: Trajectory | None = None,
    exposure: Exposure | None = None,
    sensor=None,
    aberration=None,
    observer_velocity_kms=None,
):
    """Render a catalogue field seen by `camera` at `attitude`, or moving along `trajectory`.

    Stars are projected (:func:`stars_from_catalog`), given electrons by
    :func:`startrack.sky.mag_to_electrons` (zero point, aperture, the
    detector's exposure and QE, throughput) and rendered by :func:`render`.

    Parameters
    ----------
    trajectory : startrack.motion.Trajectory, optional
        The attitude against time (then `attitude` must be None). Each star's
        image follows the trajectory through the camera during the exposure;
        the PSF is integrated along that path at the exact node positions
        (:mod:`startrack.rendering.streaks`; curved paths are followed).
    exposure : startrack.motion.Exposure, optional
        With `trajectory`: start, length and rolling-shutter readout;
        default ``Exposure(detector.exposure_s)`` (global shutter from t = 0).
        Its length must be the detector's exposure (which sets the flux).
    sensor : startrack.sensor.Sensor, optional
        Passed to :func:`render`.
    aberration : bool or None, optional
        Render the stars at their apparent places (stellar aberration,
        :func:`startrack.sky.aberration.apparent_places`) for
        `observer_velocity_kms`, or with True and no velocity the Earth's at
        `epoch`; `attitude` is then the camera's orientation. Default None:
        on exactly when `observer_velocity_kms` is given.
    observer_velocity_kms : array_like (3,), optional
        Observer's barycentric velocity, km/s, ICRS axes.

    Returns
    -------
    frame : ndarray (H, W)
    truth : Table
        As :func:`render`, with ``id`` the catalogue id (HR number for
        BSC5), ``mag``, ``ra``, ``dec`` (the apparent places with
        aberration); brightest first. With a
        trajectory, ``x``, ``y`` are each star's position at its own
        mid-exposure time ``t_mid_s`` (its row's, with a rolling shutter) and
        ``dx``, ``dy`` its streak (px, end minus start of its exposure); the
        meta holds ``trajectory`` and ``exposure``.
    """
    velocity = aberration_velocity(aberration, epoch, observer_velocity_kms)
    if velocity is not None:  # proper motion to the epoch, then aberration
        catalog, epoch = apparent_places(catalog, velocity, epoch=epoch), None
    k = psf.stamp_size() if stamp_size is None else stamp_size
    kwargs = dict(aperture_mm=aperture_mm, mag_limit=mag_limit, epoch=epoch, zero_point_photons=zero_point_photons,
                  throughput=throughput)
    if trajectory is None:
        if exposure is not None:
            raise ParameterError("`exposure` describes a moving camera: give it with `trajectory`")
        stars = stars_from_catalog(catalog, camera, attitude, detector, margin=-k, **kwargs)
        return render(stars, psf, detector, rng=rng, noise=noise, stamp_size=stamp_size, sensor=sensor)
    if attitude is not None:
        raise ParameterError("give `attitude` (a still camera) or `trajectory` (a moving one), not both; "
                             "pass attitude=None with a trajectory")
    if not isinstance(trajectory, Trajectory):
        raise ParameterError(f"`trajectory` must be a startrack.motion.Trajectory, got {type(trajectory).__name__}")
    if not isinstance(detector, Detector):
        raise ParameterError(f"`detector` must be a Detector, got {type(detector).__name__}")
    if not isinstance(camera, Camera):
        raise ParameterError(f"`camera` must be a Camera, got {type(camera).__name__}")
    exposure = Exposure(detector.exposure_s) if exposure is None else exposure
    if not isinstance(exposure, Exposure):
        raise ParameterError(f"`exposure` must be a startrack.motion.Exposure, got {type(exposure).__name__}")
    if not np.isclose(exposure.length_s, detector.exposure_s, rtol=1e-12, atol=0.0):
        raise ParameterError(f"`exposure.length_s` = {exposure.length_s!r} s differs from the detector's exposure "
                             f"{detector.exposure_s!r} s (which sets the stars' electrons)")
    SkyPaths(camera, trajectory, exposure, [], [])  # the exposure lies within the trajectory's times
    margin = _motion_margin(camera, trajectory, exposure)
    R_mid = trajectory.at(exposure.mid_s).as_matrix()
    stars = stars_from_catalog(catalog, camera, R_mid, detector, margin=-(k + margin + 1.0), **kwargs)
    paths = SkyPaths(camera, trajectory, exposure, stars["ra"], stars["dec"])
    _, xy = paths.mid_exposure(detector.shape[0])
    stars = stars.copy()
    stars["x"], stars["y"] = xy[:, 0], xy[:, 1]
    frame, truth = render(stars, psf, detector, rng=rng, noise=noise, stamp_size=stamp_size, paths=paths,
                          sensor=sensor)
    truth.meta.update(trajectory=trajectory.describe(), exposure=exposure.describe())
    return frame, truth
