"""A catalogue field: the stars a camera sees at an attitude, rendered into one frame."""

from __future__ import annotations

__all__ = ["render_sky"]

from startrack.detector import Detector
from startrack.psf import PSF
from startrack.rendering.frame import render
from startrack.rendering.stars import stars_from_catalog
from startrack.table import Table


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
):
    """Render a catalogue field seen by `camera` at `attitude`.

    Stars are projected (:func:`stars_from_catalog`), given electrons by
    :func:`startrack.sky.mag_to_electrons` (zero point, aperture, the
    detector's exposure and QE, throughput) and rendered by :func:`render`.

    Returns
    -------
    frame : ndarray (H, W)
    truth : Table
        As :func:`render`, with ``id`` the catalogue id (HR number for
        BSC5), ``mag``, ``ra``, ``dec``; brightest first.
    """
    stars = stars_from_catalog(
        catalog, camera, attitude, detector, aperture_mm=aperture_mm, mag_limit=mag_limit, epoch=epoch,
        zero_point_photons=zero_point_photons, throughput=throughput,
        margin=-(psf.stamp_size() if stamp_size is None else stamp_size),
    )
    return render(stars, psf, detector, rng=rng, noise=noise, stamp_size=stamp_size)
