"""World coordinates of a solved frame: pixel <-> (RA, Dec) and the TAN-SIP WCS, read back by astropy.

Real frames through the `real_dir` fixture (tests/conftest.py; skipped when absent): the WCS maps the matched
stars' pixels to their catalogue positions (BSC at the frame epoch) as well as the solve's own residual says.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from startrack.attitude import SolveResult, reference_stars
from startrack.attitude.result import not_solved
from startrack.attitude.wcs import pixel_to_radec, radec_to_pixel, to_wcs, wcs_fits_bytes
from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError, SolveError
from startrack.io.real import read_real_frame
from startrack.pipeline import solve_frame
from startrack.sky import angular_separation, attitude_matrix, radec_to_vectors
from startrack.sky.aberration import earth_velocity_kms
from startrack.units import ARCSEC_PER_RAD

pytest.importorskip("astropy")

TETRA3 = {
    "Alt40_Azi-45": "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff",
    "Alt60_Azi-45": "tetra3_2019-07-29T204726_Alt60_Azi-45_Try1.tiff",
    "Alt60_Azi45": "tetra3_2019-07-29T204726_Alt60_Azi45_Try1.tiff",
    "Alt60_Azi135": "tetra3_2019-07-29T204726_Alt60_Azi135_Try1.tiff",
}


def synthetic_result(k1=-0.08, pp=(500.3, 390.7), velocity=None, shape=(768, 1024)):
    """A solved result made by hand: 11 deg camera with k1 and an off-centre principal point."""
    cam = Camera.from_fov(11.4, shape).replace(k1=k1, principal_point=pp)
    R = attitude_matrix(172.37, 57.65, 303.42)
    return SolveResult(True, "solved", ra_deg=172.37, dec_deg=57.65, roll_deg=303.42, fov_deg=11.4,
                       focal_length_px=cam.focal_length_px, k1=k1, rms_arcsec=1.0, n_fit=10, rotation=R,
                       shape=shape, principal_point=pp, epoch=2019.5, velocity_kms=velocity)


def sky_error_arcsec(ra1, dec1, ra2, dec2):
    a = radec_to_vectors(np.radians(ra1), np.radians(dec1))
    b = radec_to_vectors(np.radians(ra2), np.radians(dec2))
    return angular_separation(a, b) * ARCSEC_PER_RAD


@pytest.mark.parametrize("velocity", [None, "earth"])
def test_synthetic_wcs_agrees_with_the_camera_model(velocity):
    vel = tuple(earth_velocity_kms(2019.5)) if velocity else None
    res = synthetic_result(velocity=vel)
    w = to_wcs(res)
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.5, 1023.5, 500)
    y = rng.uniform(-0.5, 767.5, 500)
    ra, dec = res.pixel_to_radec(x, y)
    ra_w, dec_w = w.all_pix2world(x, y, 0)
    assert np.max(sky_error_arcsec(ra, dec, ra_w, dec_w)) < 1e-3  # 1e-3 arcsec = 4e-5 px
    # astropy's inverse (SIP AP, BP as the first guess, then iterated) gives the pixels back
    px, py = w.all_world2pix(ra, dec, 0, tolerance=1e-10)
    assert np.max(np.hypot(px - x, py - y)) < 1e-4
    # pixel -> sky -> pixel through our own model: to 1e-6 px
    bx, by = res.radec_to_pixel(ra, dec)
    assert np.max(np.hypot(bx - x, by - y)) < 1e-6
    # FITS header: 1-based CRPIX at the principal point, TAN-SIP, ICRS
    hdr = w.to_header(relax=True)
    assert hdr["CTYPE1"] == "RA---TAN-SIP" and hdr["CTYPE2"] == "DEC--TAN-SIP" and hdr["RADESYS"] == "ICRS"
    assert hdr["CRPIX1"] == pytest.approx(501.3) and hdr["CRPIX2"] == pytest.approx(391.7)


def test_pixel_to_radec_matches_the_camera_projection():
    # an independent path: Camera.pixels_to_radec with the attitude (no aberration)
    res = synthetic_result()
    xy = np.array([[0.0, 0.0], [1023.0, 767.0], [512.0, 100.0], [np.nan, 5.0]])
    ra, dec = res.pixel_to_radec(xy[:, 0], xy[:, 1])
    ra2, dec2 = res.lens.pixels_to_radec(xy[:3], res.rotation)
    np.testing.assert_allclose(np.radians(ra[:3]), ra2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.radians(dec[:3]), dec2, rtol=0, atol=1e-12)
    assert np.isnan(ra[3]) and np.isnan(dec[3])
    # scalars and broadcasting
    r, d = res.pixel_to_radec(10.0, [1.0, 2.0])
    assert r.shape == (2,)
    x, y = res.radec_to_pixel(float(ra[2]), float(dec[2]))
    assert float(x) == pytest.approx(512.0, abs=1e-6) and float(y) == pytest.approx(100.0, abs=1e-6)


def test_aberration_corrected_solution_maps_to_catalogue_positions():
    # with a velocity, rotation is the camera's orientation: the boresight sits ~20 arcsec from the astrometric
    # position of the principal point, and pixel_to_radec undoes the aberration exactly
    vel = tuple(earth_velocity_kms(2019.574))
    res = synthetic_result(velocity=vel)
    plain = synthetic_result()
    ra, dec = res.pixel_to_radec(*res.principal_point)
    ra0, dec0 = plain.pixel_to_radec(*plain.principal_point)
    shift = float(sky_error_arcsec(np.atleast_1d(ra), np.atleast_1d(dec), np.atleast_1d(ra0), np.atleast_1d(dec0))[0])
    assert 15.0 < shift < 20.6
    x, y = res.radec_to_pixel(ra0, dec0)
    off_px = np.hypot(float(x) - res.principal_point[0], float(y) - res.principal_point[1])
    assert off_px == pytest.approx(shift / res.lens.plate_scale_arcsec(), rel=0.01)  # 40 arcsec/px: half a pixel


def test_unsolved_result_has_no_wcs(tmp_path):
    res = not_solved("only 3 stars detected")
    for call in (lambda: res.to_wcs(), lambda: res.pixel_to_radec(1.0, 2.0), lambda: res.radec_to_pixel(1.0, 2.0),
                 lambda: wcs_fits_bytes(res), lambda: pixel_to_radec(res, 1, 1), lambda: radec_to_pixel(res, 1, 1)):
        with pytest.raises(SolveError, match="not solved.*only 3 stars detected"):
            call()
    with pytest.raises(ParameterError, match="sip_order"):
        to_wcs(synthetic_result(), sip_order=1)


def test_fits_bytes_with_and_without_the_frame():
    from astropy.io import fits
    from astropy.wcs import WCS, FITSFixedWarning

    res = synthetic_result()
    frame = np.arange(768 * 1024, dtype=np.uint16).reshape(768, 1024)
    for data in (None, frame):
        raw = wcs_fits_bytes(res, data)
        with fits.open(__import__("io").BytesIO(raw)) as hdul:
            hdr = hdul[0].header
            assert (hdr["IMAGEW"], hdr["IMAGEH"]) == (1024, 768)
            with warnings.catch_warnings():
                # a header-only file (as astrometry.net's .wcs) has NAXIS = 0, which astropy remarks on
                warnings.simplefilter("ignore", FITSFixedWarning)
                w = WCS(hdr)
            if data is not None:
                np.testing.assert_array_equal(hdul[0].data, frame)
            ra, dec = w.all_pix2world([100.0], [200.0], 0)
            ra2, dec2 = res.pixel_to_radec(100.0, 200.0)
            assert sky_error_arcsec(ra, dec, ra2, dec2)[0] < 1e-3
            assert hdr["SOLVNFIT"] == 10
    with pytest.raises(ShapeError, match="shape"):
        wcs_fits_bytes(res, frame[:10])
    with pytest.raises(ParameterError, match="`x`"):
        res.pixel_to_radec("a", 1.0)
    with pytest.raises(ShapeError, match="`ra_deg` and `dec_deg`"):
        res.radec_to_pixel([1.0, 2.0], [1.0, 2.0, 3.0])


@pytest.fixture(scope="module")
def real_solutions(real_dir):
    out = {}
    for k, name in TETRA3.items():
        f = read_real_frame(real_dir / name)
        res, _ = solve_frame(f.data, 11.4, epoch=f.epoch, saturation=f.saturation)
        out[k] = (f, res)
    return out


def _catalogue_rms(res, ra, dec, stars=None):
    stars = reference_stars(epoch=res.epoch) if stars is None else stars
    row = {int(i): k for k, i in enumerate(stars.ids)}
    m = res.matches
    inl = np.asarray(m["inlier"], bool)
    cat = stars.vectors[[row[int(i)] for i in m["cat_id"][inl]]]
    got = radec_to_vectors(np.radians(np.asarray(ra)[inl]), np.radians(np.asarray(dec)[inl]))
    return float(np.sqrt(np.mean((angular_separation(got, cat) * ARCSEC_PER_RAD) ** 2)))


@pytest.mark.realdata
@pytest.mark.parametrize("frame", list(TETRA3))
def test_real_frame_wcs_maps_stars_to_their_catalogue_positions(real_solutions, frame):
    f, res = real_solutions[frame]
    assert res.solved, res.reason
    w = res.to_wcs()
    m = res.matches
    ra, dec = w.all_pix2world(np.asarray(m["x"]), np.asarray(m["y"]), 0)
    rms = _catalogue_rms(res, ra, dec)
    assert rms <= 1.2 * res.rms_arcsec, (frame, rms, res.rms_arcsec)
    assert rms >= 0.8 * res.rms_arcsec  # the same stars, the same residuals: not a vacuous pass
    # round trip through the solution's own model on a grid over the frame: 1e-6 px
    gx, gy = np.meshgrid(np.linspace(-0.5, 1023.5, 9), np.linspace(-0.5, 767.5, 7))
    r, d = res.pixel_to_radec(gx, gy)
    bx, by = res.radec_to_pixel(r, d)
    assert np.max(np.hypot(bx - gx, by - gy)) < 1e-6
    # and the WCS agrees with it, and round-trips through astropy too
    rw, dw = w.all_pix2world(gx.ravel(), gy.ravel(), 0)
    assert np.max(sky_error_arcsec(r.ravel(), d.ravel(), rw, dw)) < 1e-3
    px, py = w.all_world2pix(rw, dw, 0, tolerance=1e-10)
    assert np.max(np.hypot(px - gx.ravel(), py - gy.ravel())) < 1e-6


@pytest.mark.realdata
def test_real_frame_with_aberration_wcs_still_gives_catalogue_positions(real_solutions):
    f, plain = real_solutions["Alt40_Azi-45"]
    res, _ = solve_frame(f.data, 11.4, epoch=f.epoch, saturation=f.saturation, aberration=True)
    assert res.solved and res.velocity_kms is not None
    m = res.matches
    ra, dec = res.to_wcs().all_pix2world(np.asarray(m["x"]), np.asarray(m["y"]), 0)
    assert _catalogue_rms(res, ra, dec) <= 1.2 * res.rms_arcsec
    # the attitude moved by the aberration at the boresight (about 20 arcsec on these frames)
    moved = angular_separation(res.rotation[2], plain.rotation[2]) * ARCSEC_PER_RAD
    assert 15.0 < moved < 21.0
