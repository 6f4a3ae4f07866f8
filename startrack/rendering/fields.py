"""Reproducible renders: fields made from an integer seed, their settings sidecar, re-rendering and saving.

:func:`render_field` (random stars) and :func:`render_sky_field` (a
catalogue) take an integer seed and return, beside frame and truth, the
settings dict that :func:`rerender` turns back into the same frame;
:func:`save_render` writes frame, truth CSV and JSON sidecar.
"""

from __future__ import annotations

__all__ = ["render_field", "render_sky_field", "rerender", "save_render", "sensor_events_path"]

from pathlib import Path

import numpy as np

from startrack._validate import check_frame_shape
from startrack._version import __version__
from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError
from startrack.io import sidecar_paths, write_frame, write_sidecar, write_truth
from startrack.motion import Exposure, Trajectory
from startrack.psf import PSF, psf_from_dict
from startrack.rendering.frame import check_render_memory, render
from startrack.rendering.skyfield import render_sky
from startrack.rendering.stars import random_stars
from startrack.sensor import Sensor
from startrack.sky import as_attitude_matrix, matrix_to_quaternion, radecroll_from_matrix, read_bsc5
from startrack.table import Table


def _seed(seed):
    """(star rng, noise rng) from an integer seed >= 0, via ``SeedSequence(seed).spawn(2)``."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"`seed` must be an integer >= 0 (so the render can be repeated), got {seed!r}")
    stars_ss, noise_ss = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(stars_ss), np.random.default_rng(noise_ss)


def _sidecar_base(kind, seed, psf, detector, stamp_size, noise, frame) -> dict:
    """The sidecar settings every rendered frame carries (plain JSON types).

    ``adc_clipped_fraction`` (frames with noise): the fractions of pixels at
    0 ADU and at full scale (:meth:`Detector.adc_clipping`); more than
    :data:`~startrack.detector.ADC_CLIP_WARN_FRACTION` at 0 means the
    read-noise distribution was cut (the detector logged a warning).
    """
    clip = None
    if noise:
        clip = {k: round(float(v), 9) for k, v in detector.adc_clipping(frame).items()}
    return {
        "startrack_version": __version__,
        "kind": kind,
        "seed": int(seed),
        "shape": list(detector.shape),
        "psf": psf.describe(),
        "detector": detector.describe(),
        "stamp_size": None if stamp_size is None else int(stamp_size),
        "noise": bool(noise),
        "frame_dtype": str(frame.dtype),
        "adc_clipped_fraction": clip,
    }


def render_field(
    shape,
    n_stars: int,
    psf: PSF,
    detector: Detector,
    seed: int,
    *,
    flux_range_e=(1e3, 1e5),
    margin: float = 5.0,
    min_separation: float = 0.0,
    noise: bool = True,
    stamp_size=None,
    sensor=None,
    smear_px=None,
):
    """Random field, rendered reproducibly from an integer `seed`.

    The seed is split with ``SeedSequence(seed).spawn(2)`` into the star
    field's and the noise's streams. A non-ideal `sensor`
    (:class:`~startrack.sensor.Sensor`) is recorded in the settings
    (``"sensor"``), so :func:`rerender` makes the same frame, maps and hits.
    `smear_px` ((dx, dy) px, or one row per star) streaks the stars as in
    :func:`render`; it is recorded as ``"smear_px"``.

    Returns
    -------
    frame, truth, settings
        `settings` (plain JSON types) holds every setting and the seed;
        ``rerender(settings)`` returns the same frame and truth.
    """
    if tuple(check_frame_shape("shape", shape)) != tuple(detector.shape):
        raise ShapeError(f"`shape` {tuple(shape)} differs from the detector shape {detector.shape}")
    star_rng, noise_rng = _seed(seed)
    # before the star table is made
    check_render_memory(n_stars, detector.shape, psf, stamp_size, smear_length_px=_longest(smear_px))
    stars = random_stars(n_stars, shape, flux_range_e, star_rng, margin=margin, min_separation=min_separation)
    frame, truth = render(stars, psf, detector, rng=noise_rng, noise=noise, stamp_size=stamp_size, sensor=sensor,
                          smear_px=smear_px)
    settings = {
        **_sidecar_base("random", seed, psf, detector, stamp_size, noise, frame),
        "stars": {"n": int(n_stars), "flux_range_e": [float(v) for v in flux_range_e], "margin": float(margin),
                  "min_separation": float(min_separation)},
        **_sensor_settings(truth),
        **({} if smear_px is None else {"smear_px": np.asarray(smear_px, dtype=float).tolist()}),
    }
    return frame, truth, settings


def _longest(smear_px) -> float:
    """Longest streak of a `smear_px` argument, px (0 when absent or not numbers: render names the problem)."""
    try:
        arr = np.asarray(smear_px, dtype=float).reshape(-1, 2)
        length = float(np.max(np.hypot(arr[:, 0], arr[:, 1]))) if arr.size else 0.0
    except (TypeError, ValueError):
        return 0.0
    return length if np.isfinite(length) else 0.0


def _sensor_settings(truth) -> dict:
    """``{"sensor": description}`` when the render applied a sensor, else nothing (settings as without one)."""
    return {"sensor": truth.meta["sensor"]} if "sensor" in truth.meta else {}


def _sensor(settings):
    return Sensor.from_dict(settings["sensor"]) if settings.get("sensor") else None


def render_sky_field(
    camera,
    attitude,
    psf: PSF,
    detector: Detector,
    seed: int,
    *,
    aperture_mm: float,
    catalog: str = "bsc5",
    mag_limit=None,
    epoch=None,
    zero_point_photons=None,
    throughput: float = 1.0,
    noise: bool = True,
    stamp_size=None,
    sensor=None,
    trajectory=None,
    exposure=None,
):
    """A catalogue field rendered reproducibly; like :func:`render_field` for :func:`render_sky`.

    `catalog` is ``"bsc5"`` (the packaged copy) or a path to a BSC5-format
    file; `attitude` is (ra_deg, dec_deg, roll_deg) or a dict/matrix/quaternion.
    A moving camera: `attitude` None and a :class:`~startrack.motion.Trajectory`
    (with an optional :class:`~startrack.motion.Exposure`), as for
    :func:`render_sky`; the settings then hold ``"trajectory"`` and
    ``"exposure"`` (and ``"attitude"`` is the one at the first row's
    mid-exposure, for reference).
    """
    cat = read_bsc5(None if catalog == "bsc5" else catalog)
    R = None if trajectory is not None and attitude is None else as_attitude_matrix(attitude)
    _, noise_rng = _seed(seed)
    frame, truth = render_sky(
        cat, camera, R, psf, detector, aperture_mm=aperture_mm, mag_limit=mag_limit, epoch=epoch,
        zero_point_photons=zero_point_photons, throughput=throughput, rng=noise_rng, noise=noise,
        stamp_size=stamp_size, sensor=sensor, trajectory=trajectory, exposure=exposure,
    )
    motion = {}
    if trajectory is not None:
        motion = {"trajectory": truth.meta["trajectory"], "exposure": truth.meta["exposure"]}
        R = trajectory.at(Exposure.from_dict(truth.meta["exposure"]).mid_s).as_matrix()
    ra, dec, roll = radecroll_from_matrix(R)
    settings = {
        **_sidecar_base("sky", seed, psf, detector, stamp_size, noise, frame),
        "catalog": str(catalog),
        "attitude": {"ra_deg": ra, "dec_deg": dec, "roll_deg": roll, "quaternion": matrix_to_quaternion(R).tolist(),
                     "matrix": R.tolist(),
                     "convention": "tetra3: roll = angle of north from image up, counter-clockwise"},
        "camera": camera.describe(),
        "sky": {"aperture_mm": float(aperture_mm), "mag_limit": None if mag_limit is None else float(mag_limit),
                "epoch": None if epoch is None else float(epoch),
                "zero_point_photons": None if zero_point_photons is None else float(zero_point_photons),
                "throughput": float(throughput)},
        **_sensor_settings(truth),
        **motion,
    }
    return frame, truth, settings


def rerender(settings: dict):
    """Render again from a settings dict (or sidecar) of :func:`render_field` / :func:`render_sky_field`.

    Returns
    -------
    frame, truth, settings
    """
    if not isinstance(settings, dict) or "kind" not in settings:
        raise ParameterError("`settings` must be a render settings dict with a 'kind' key (from a sidecar)")
    psf = psf_from_dict(settings["psf"])
    det = Detector.from_dict(settings["detector"])
    if settings["kind"] == "random":
        s = settings["stars"]
        return render_field(
            settings["shape"], s["n"], psf, det, settings["seed"], flux_range_e=s["flux_range_e"],
            margin=s["margin"], min_separation=s["min_separation"], noise=settings["noise"],
            stamp_size=settings.get("stamp_size"), sensor=_sensor(settings), smear_px=settings.get("smear_px"),
        )
    if settings["kind"] == "sky":
        sky = settings["sky"]
        att = settings["attitude"]
        moving = settings.get("trajectory") is not None
        motion = ({"trajectory": Trajectory.from_dict(settings["trajectory"]),
                   "exposure": Exposure.from_dict(settings["exposure"])} if moving else {})
        return render_sky_field(
            Camera.from_dict(settings["camera"]), None if moving else np.asarray(att["matrix"]), psf, det,
            settings["seed"],
            aperture_mm=sky["aperture_mm"], catalog=settings["catalog"], mag_limit=sky["mag_limit"],
            epoch=sky["epoch"], zero_point_photons=sky["zero_point_photons"], throughput=sky["throughput"],
            noise=settings["noise"], stamp_size=settings.get("stamp_size"), sensor=_sensor(settings), **motion,
        )
    raise ParameterError(f"`settings['kind']` must be 'random' or 'sky', got {settings['kind']!r}")


def save_render(path, frame, truth: Table, settings: dict):
    """Write the frame, its truth CSV and JSON sidecar beside it (each atomically).

    ``field.png`` -> ``field.png``, ``field.truth.csv``, ``field.json``
    (see :func:`startrack.io.sidecar_paths`). Everything is rendered before
    anything is written; each file goes through a temporary file and a rename.

    Returns
    -------
    (frame_path, truth_path, sidecar_path)
    """
    path = Path(path)
    truth_path, side_path = sidecar_paths(path)
    settings = dict(settings, frame=path.name, truth=truth_path.name)
    events = truth.meta.get("sensor_events")
    if events is not None:
        settings["sensor_events"] = sensor_events_path(path).name
    write_frame(path, frame)
    write_truth(truth_path, truth)
    if events is not None:
        write_truth(sensor_events_path(path), events)
    write_sidecar(side_path, settings)
    return path, truth_path, side_path


def sensor_events_path(path) -> Path:
    """The sensor's defects-and-hits table beside a frame: ``field.png`` -> ``field.sensor.csv``."""
    truth_path, _ = sidecar_paths(path)
    return truth_path.with_name(truth_path.name[: -len(".truth.csv")] + ".sensor.csv")
