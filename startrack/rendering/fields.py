"""Reproducible renders: fields made from an integer seed, their settings sidecar, re-rendering and saving.

:func:`render_field` (random stars) and :func:`render_sky_field` (a
catalogue) take an integer seed and return, beside frame and truth, the
settings dict that :func:`rerender` turns back into the same frame;
:func:`save_render` writes frame, truth CSV and JSON sidecar.
"""

from __future__ import annotations

__all__ = ["render_field", "render_sky_field", "rerender", "save_render"]

from pathlib import Path

import numpy as np

from startrack._validate import check_frame_shape
from startrack._version import __version__
from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError
from startrack.io import sidecar_paths, write_frame, write_sidecar, write_truth
from startrack.psf import PSF, psf_from_dict
from startrack.rendering.frame import check_render_memory, render
from startrack.rendering.skyfield import render_sky
from startrack.rendering.stars import random_stars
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
):
    """Random field, rendered reproducibly from an integer `seed`.

    The seed is split with ``SeedSequence(seed).spawn(2)`` into the star
    field's and the noise's streams.

    Returns
    -------
    frame, truth, settings
        `settings` (plain JSON types) holds every setting and the seed;
        ``rerender(settings)`` returns the same frame and truth.
    """
    if tuple(check_frame_shape("shape", shape)) != tuple(detector.shape):
        raise ShapeError(f"`shape` {tuple(shape)} differs from the detector shape {detector.shape}")
    star_rng, noise_rng = _seed(seed)
    check_render_memory(n_stars, detector.shape, psf, stamp_size)  # before the star table is made
    stars = random_stars(n_stars, shape, flux_range_e, star_rng, margin=margin, min_separation=min_separation)
    frame, truth = render(stars, psf, detector, rng=noise_rng, noise=noise, stamp_size=stamp_size)
    settings = {
        **_sidecar_base("random", seed, psf, detector, stamp_size, noise, frame),
        "stars": {"n": int(n_stars), "flux_range_e": [float(v) for v in flux_range_e], "margin": float(margin),
                  "min_separation": float(min_separation)},
    }
    return frame, truth, settings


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
):
    """A catalogue field rendered reproducibly; like :func:`render_field` for :func:`render_sky`.

    `catalog` is ``"bsc5"`` (the packaged copy) or a path to a BSC5-format
    file; `attitude` is (ra_deg, dec_deg, roll_deg) or a dict/matrix/quaternion.
    """
    cat = read_bsc5(None if catalog == "bsc5" else catalog)
    R = as_attitude_matrix(attitude)
    _, noise_rng = _seed(seed)
    frame, truth = render_sky(
        cat, camera, R, psf, detector, aperture_mm=aperture_mm, mag_limit=mag_limit, epoch=epoch,
        zero_point_photons=zero_point_photons, throughput=throughput, rng=noise_rng, noise=noise,
        stamp_size=stamp_size,
    )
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
            stamp_size=settings.get("stamp_size"),
        )
    if settings["kind"] == "sky":
        sky = settings["sky"]
        att = settings["attitude"]
        return render_sky_field(
            Camera.from_dict(settings["camera"]), np.asarray(att["matrix"]), psf, det, settings["seed"],
            aperture_mm=sky["aperture_mm"], catalog=settings["catalog"], mag_limit=sky["mag_limit"],
            epoch=sky["epoch"], zero_point_photons=sky["zero_point_photons"], throughput=sky["throughput"],
            noise=settings["noise"], stamp_size=settings.get("stamp_size"),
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
    write_frame(path, frame)
    write_truth(truth_path, truth)
    write_sidecar(side_path, settings)
    return path, truth_path, side_path
