"""Stellar aberration: the Earth's velocity and the aberration formula against ERFA (the IAU SOFA library
through pyerfa, an independent implementation), and a rendered sky frame solved with and without the correction."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError, ShapeError
from startrack.psf import PixelGaussian
from startrack.rendering import render_sky
from startrack.sky import angular_separation, apply_proper_motion, attitude_matrix, radec_to_vectors, read_bsc5
from startrack.sky.aberration import (
    AU_KM,
    SPEED_OF_LIGHT_KMS,
    aberrate,
    aberration_arcsec,
    aberration_velocity,
    apparent_places,
    check_velocity_kms,
    earth_velocity_kms,
    unaberrate,
)
from startrack.units import ARCSEC_PER_RAD

EPOCH = 2019.574  # the tetra3 frames' 2019-07-29


def _erfa():
    return pytest.importorskip("erfa")


@pytest.mark.parametrize("epoch", [1910.2, 1990.3, 2000.0, 2019.574, 2026.95, 2049.9])
def test_earth_velocity_matches_erfa(epoch):
    erfa = _erfa()
    jd = 2451545.0 + (epoch - 2000.0) * 365.25
    _, pvb = erfa.epv00(jd, 0.0)  # barycentric position and velocity, au and au/day
    v_ref = np.asarray(pvb[1]) * AU_KM / 86400.0
    v = earth_velocity_kms(epoch)
    assert np.linalg.norm(v - v_ref) < 0.05  # km/s: 0.03 arcsec of aberration
    assert 29.2 < np.linalg.norm(v) < 30.4


def test_aberration_matches_erfa_ab():
    erfa = _erfa()
    rng = np.random.default_rng(1)
    u = rng.normal(size=(200, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for v_kms in (earth_velocity_kms(EPOCH), earth_velocity_kms(EPOCH) + [3.0, -6.5, 2.0], [0.0, 0.0, 2.0e4]):
        v_kms = np.asarray(v_kms)
        beta = v_kms / SPEED_OF_LIGHT_KMS
        # far from the Sun: ERFA's gravitational term (2e-8 beta at 1 au) vanishes, the rest is special relativity
        ref = erfa.ab(u, beta, 1e12, np.sqrt(1.0 - beta @ beta))
        got = aberrate(u, v_kms)
        assert np.max(angular_separation(got, ref)) * ARCSEC_PER_RAD < 1e-4
        back = unaberrate(got, v_kms)
        assert np.max(angular_separation(back, u)) * ARCSEC_PER_RAD < 1e-9


def test_first_order_size_and_direction():
    # |shift| = beta sin(theta) to first order, towards the apex
    v = np.array([0.0, 0.0, 30.0])
    theta = np.radians([1.0, 30.0, 90.0, 150.0])
    u = np.column_stack([np.sin(theta), np.zeros(4), np.cos(theta)])
    shift = aberration_arcsec(u, v)
    expected = 30.0 / SPEED_OF_LIGHT_KMS * np.sin(theta) * ARCSEC_PER_RAD
    np.testing.assert_allclose(shift, expected, rtol=2e-4)
    moved = aberrate(u, v)
    assert np.all(moved[:, 2] > u[:, 2])  # closer to the apex (+z)


def test_apparent_places_moves_the_catalogue():
    cat = read_bsc5()[np.arange(50)]
    v = earth_velocity_kms(EPOCH)
    app = apparent_places(cat, v, epoch=EPOCH)
    moved = apply_proper_motion(cat, EPOCH)
    u = radec_to_vectors(moved["ra"], moved["dec"])
    shift = angular_separation(radec_to_vectors(app["ra"], app["dec"]), u) * ARCSEC_PER_RAD
    np.testing.assert_allclose(shift, aberration_arcsec(u, v), atol=1e-6)
    assert 5.0 < shift.min() and shift.max() < 20.6
    assert app.meta["aberration_velocity_kms"] == pytest.approx(list(v))


def test_bad_velocities_and_epochs():
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(ParameterError, match="finite"):
            check_velocity_kms("observer_velocity_kms", bad)
    for fast in ([SPEED_OF_LIGHT_KMS, 0, 0], [2.2e5, 2.2e5, 0]):
        with pytest.raises(ParameterError, match="speed of light"):
            aberrate([[0, 0, 1.0]], fast)
        with pytest.raises(ParameterError, match="speed of light"):
            aberration_velocity(None, None, fast)
    with pytest.raises(ShapeError, match="vx, vy, vz"):
        check_velocity_kms("v", [1.0, 2.0])
    with pytest.raises(ParameterError, match="`epoch`"):
        earth_velocity_kms(np.nan)
    with pytest.raises(ParameterError, match="`epoch`"):
        aberration_velocity(True, np.nan)
    with pytest.raises(ParameterError, match="`epoch`"):
        earth_velocity_kms(1e6)
    with pytest.raises(ParameterError, match="needs the observer's velocity"):
        aberration_velocity(True, None)
    with pytest.raises(ParameterError, match="`aberration` is False"):
        aberration_velocity(False, EPOCH, [1.0, 0, 0])
    with pytest.raises(ParameterError, match="True, False or None"):
        aberration_velocity("yes", EPOCH)
    assert aberration_velocity(None, EPOCH) is None and aberration_velocity(False, EPOCH) is None
    np.testing.assert_array_equal(aberration_velocity(True, EPOCH), earth_velocity_kms(EPOCH))


def test_solve_and_render_refuse_bad_aberration_input():
    from startrack.pipeline import solve_frame

    frame = np.zeros((50, 60), np.uint16)
    with pytest.raises(ParameterError, match="speed of light"):
        solve_frame(frame, 10.0, observer_velocity_kms=[0, 0, 4e5])
    with pytest.raises(ParameterError, match="`epoch`"):
        solve_frame(frame, 10.0, epoch=np.nan, aberration=True)
    cam = Camera.from_fov(10.0, (50, 60))
    with pytest.raises(ParameterError, match="finite"):
        render_sky(read_bsc5(), cam, (10.0, 20.0, 0.0), PixelGaussian(0.8), Detector((50, 60)), aperture_mm=20.0,
                   observer_velocity_kms=[np.nan, 0, 0])


@pytest.fixture(scope="module")
def aberrated_sky():
    """A BSC field at the tetra3 pointing rendered at its apparent places for the Earth's velocity in July 2019."""
    shape = (768, 1024)
    cam = Camera.from_fov(11.4, shape)
    det = Detector(shape, exposure_s=0.2, background_e=200.0, read_noise_e=10.0, offset_adu=100.0)
    R = attitude_matrix(172.37, 57.65, 303.42)
    frame, truth = render_sky(read_bsc5(), cam, R, PixelGaussian(1.0), det, aperture_mm=35.0 / 1.9, mag_limit=6.5,
                              epoch=EPOCH, aberration=True, rng=7)
    return frame, R


def test_rendered_aberration_is_found_by_the_solve(aberrated_sky):
    from startrack.pipeline import solve_frame

    frame, R = aberrated_sky
    expected = float(aberration_arcsec(R[2], earth_velocity_kms(EPOCH))[0])  # at the boresight
    assert 19.0 < expected < 20.6
    plain, _ = solve_frame(frame, 11.4, epoch=EPOCH)
    fixed, _ = solve_frame(frame, 11.4, epoch=EPOCH, aberration=True)
    assert plain.solved and fixed.solved
    off_plain = angular_separation(plain.rotation[2], R[2]) * ARCSEC_PER_RAD
    off_fixed = angular_separation(fixed.rotation[2], R[2]) * ARCSEC_PER_RAD
    # without the correction the boresight is off by the aberration there (the field's mean shift differs from
    # the boresight's by its gradient over the field, well under an arcsecond at 11 deg)
    assert off_plain == pytest.approx(expected, abs=1.0)
    apex = earth_velocity_kms(EPOCH) / np.linalg.norm(earth_velocity_kms(EPOCH))
    assert plain.rotation[2] @ apex < R[2] @ apex  # the astrometric pointing: away from the apex
    assert off_fixed < 1.0
    assert fixed.velocity_kms is not None and plain.velocity_kms is None
    # either way, pixel_to_radec gives the same (astrometric) sky position of a pixel, to the centroid noise
    ra1, dec1 = plain.pixel_to_radec(300.0, 200.0)
    ra2, dec2 = fixed.pixel_to_radec(300.0, 200.0)
    sep = angular_separation(radec_to_vectors(np.radians(ra1), np.radians(dec1)),
                             radec_to_vectors(np.radians(ra2), np.radians(dec2))) * ARCSEC_PER_RAD
    assert float(np.ravel(sep)[0]) < 1.5
