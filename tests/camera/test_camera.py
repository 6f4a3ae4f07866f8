"""Camera geometry and attitude: round trips, conventions, the radial fast path, immutability, the real tetra3 frame."""

import cv2
import numpy as np
import pytest
from peaks_util import bright_peaks
from scipy.spatial.transform import Rotation

from startrack.camera import Camera
from startrack.errors import ParameterError, ShapeError
from startrack.sky import (
    apply_proper_motion,
    as_attitude_matrix,
    attitude_matrix,
    matrix_to_quaternion,
    quaternion_to_matrix,
    radec_to_vectors,
    radecroll_from_matrix,
    read_bsc5,
    vectors_to_radec,
)

SHAPE = (768, 1024)
ALT40 = dict(ra=172.3689268775693, dec=57.64932646183326, roll=303.4219960334409, fov=11.425367052646354)


def test_focal_length_from_mm_and_pitch():
    cam = Camera(focal_length_mm=35.3, pixel_pitch_um=6.9, shape=SHAPE)
    assert cam.fx == pytest.approx(35.3e3 / 6.9, rel=1e-15)
    assert cam.principal_point == ((1024 - 1) / 2, (768 - 1) / 2)
    assert cam.focal_length_mm == pytest.approx(35.3)


def test_from_fov_spans_outer_pixel_edges():
    cam = Camera.from_fov(11.425367, SHAPE)
    assert cam.fx == pytest.approx(512 / np.tan(np.radians(11.425367 / 2)), rel=1e-14)
    assert cam.fov_deg() == pytest.approx(11.425367, abs=1e-12)
    # the angle between the outer edges of the first and last column equals the FOV
    edge = cam.angle_between([[-0.5, 383.5]], [[1023.5, 383.5]])[0]
    assert np.degrees(edge) == pytest.approx(11.425367, abs=1e-10)
    cy = Camera.from_fov(8.6, SHAPE, axis="y")
    assert cy.fov_deg("y") == pytest.approx(8.6, abs=1e-12)


@pytest.mark.parametrize("dist", [None, [0.05, -0.02, 1e-4, -2e-4, 0.01]])
def test_pixel_vector_round_trip(dist):
    cam = Camera(shape=SHAPE, focal_length_px=2000.0, principal_point=(510.2, 380.7), dist_coeffs=dist)
    xy = np.random.default_rng(0).uniform([-0.5, -0.5], [1023.5, 767.5], (500, 2))
    v = cam.pixels_to_vectors(xy)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-15)
    assert np.abs(cam.vectors_to_pixels(v) - xy).max() < 1e-9
    assert np.abs(cam.angles_to_pixels(cam.pixels_to_angles(xy)) - xy).max() < 1e-9


def test_axes_and_angles_convention():
    cam = Camera(shape=SHAPE, focal_length_px=1000.0)
    cx, cy = cam.principal_point
    v = cam.pixels_to_vectors([[cx, cy], [cx + 100, cy], [cx, cy + 100]])
    assert np.allclose(v[0], [0, 0, 1])
    assert v[1, 0] > 0 and abs(v[1, 1]) < 1e-15  # +x towards increasing column
    assert v[2, 1] > 0 and abs(v[2, 0]) < 1e-15  # +y towards increasing row
    phi = cam.pixels_to_angles([[cx + 100, cy - 50]])[0]
    assert phi == pytest.approx([np.arctan(0.1), np.arctan(-0.05)], abs=1e-15)


def test_behind_camera_is_nan():
    cam = Camera(shape=SHAPE, focal_length_px=1000.0)
    xy = cam.vectors_to_pixels([[0, 0, -1], [0.1, 0, 1], [1, 0, 0]])
    assert np.all(np.isnan(xy[0])) and np.all(np.isnan(xy[2]))
    assert xy[1] == pytest.approx([cam.cx + 100, cam.cy])


def test_distortion_matches_opencv_model_directly():
    # a point at normalised (0.2, 0.1) with k1 only moves radially by (1 + k1 r^2)
    k1 = 0.1
    cam = Camera(shape=SHAPE, focal_length_px=1000.0, dist_coeffs=[k1, 0, 0, 0, 0])
    xy = cam.vectors_to_pixels([[0.2, 0.1, 1.0]])[0]
    r2 = 0.05
    assert xy == pytest.approx([cam.cx + 1000 * 0.2 * (1 + k1 * r2), cam.cy + 1000 * 0.1 * (1 + k1 * r2)], abs=1e-9)


def test_angle_between_matches_dot_product():
    cam = Camera.from_fov(10.0, SHAPE)
    a = np.array([[10.0, 20.0], [500.0, 300.0]])
    b = np.array([[1000.0, 700.0], [500.5, 300.0]])
    va, vb = cam.pixels_to_vectors(a), cam.pixels_to_vectors(b)
    ref = np.arccos(np.clip(np.sum(va * vb, axis=1), -1, 1))
    assert cam.angle_between(a, b) == pytest.approx(ref, rel=1e-6)
    assert cam.angle_between(a[1:], b[1:])[0] == pytest.approx(0.5 / cam.fx, rel=1e-3)  # small angle, off axis


def test_attitude_matrix_boresight_north_east():
    ra, dec, roll = 40.0, 30.0, 0.0
    R = attitude_matrix(ra, dec, roll)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-15) and np.linalg.det(R) == pytest.approx(1)
    b = radec_to_vectors(np.radians(ra), np.radians(dec))[0]
    assert np.allclose(R @ b, [0, 0, 1])
    cam = Camera.from_fov(10.0, SHAPE)
    centre = np.array(cam.principal_point)
    # roll 0: a star slightly north is above the centre (smaller y), slightly east is left (smaller x)
    xy, _ = cam.project(np.radians([ra, ra + 0.1]), np.radians([dec + 0.1, dec]), R)
    north, east = xy - centre
    assert north[1] < -10 and abs(north[0]) < 1e-6 * cam.fx
    assert east[0] < -5 and abs(east[1]) < 0.1
    # roll 90: north rotates counter-clockwise on the displayed image, to the left
    xy, _ = cam.project(np.radians([ra]), np.radians([dec + 0.1]), attitude_matrix(ra, dec, 90.0))
    d = xy[0] - centre
    assert d[0] < -10 and abs(d[1]) < 1e-6 * cam.fx


@pytest.mark.parametrize("ra,dec,roll", [(10.0, 20.0, 30.0), (359.0, -89.0, 300.0), (172.37, 57.65, 303.42)])
def test_radecroll_and_quaternion_round_trip(ra, dec, roll):
    R = attitude_matrix(ra, dec, roll)
    assert radecroll_from_matrix(R) == pytest.approx((ra, dec, roll), abs=1e-9)
    q = matrix_to_quaternion(R)
    assert np.linalg.norm(q) == pytest.approx(1) and q[0] >= 0
    assert np.abs(quaternion_to_matrix(q) - R).max() < 1e-14
    assert np.abs(quaternion_to_matrix(-q) - R).max() < 1e-14
    q_last = matrix_to_quaternion(R, scalar_first=False)
    assert np.allclose(q_last, np.roll(q, -1))
    assert np.allclose(as_attitude_matrix(q), R) and np.allclose(as_attitude_matrix((ra, dec, roll)), R)
    # scipy as an independent reference of the quaternion <-> matrix convention
    assert np.allclose(Rotation.from_quat(q_last).as_matrix(), R, atol=1e-14)


def test_catalogue_projection_matches_real_tetra3_frame(real_dir):
    """BSC stars projected with the published solution land within 1 px of the real frame's stars."""
    img = cv2.imread(str(real_dir / "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff"), cv2.IMREAD_UNCHANGED)
    assert img.shape == SHAPE
    found = bright_peaks(img, threshold=2000)
    cat = apply_proper_motion(read_bsc5(), 2019.57)
    cat = cat[np.flatnonzero(cat["mag"] < 6.0)]
    cam = Camera.from_fov(ALT40["fov"], SHAPE)
    xy, on = cam.project(cat["ra"], cat["dec"], (ALT40["ra"], ALT40["dec"], ALT40["roll"]), margin=5)
    xy = xy[on]
    assert len(xy) >= 10
    d = np.linalg.norm(xy[:, None, :] - found[None, :, :], axis=2).min(axis=1)
    assert np.all(d < 1.0), np.sort(d)
    assert np.sqrt(np.mean(d**2)) < 0.5  # a pinhole model leaves 0.2-0.4 px RMS on this frame
    # the mirrored roll convention puts them nowhere near
    xy2, on2 = cam.project(cat["ra"], cat["dec"], (ALT40["ra"], ALT40["dec"], -ALT40["roll"]), margin=5)
    d2 = np.linalg.norm(xy2[on2][:, None, :] - found[None, :, :], axis=2).min(axis=1)
    assert np.median(d2) > 5


def test_bad_inputs():
    with pytest.raises(ParameterError, match="`shape`"):
        Camera(focal_length_mm=35, pixel_pitch_um=6.9, shape=(0, 10))
    with pytest.raises(ParameterError, match="`shape`"):
        Camera(focal_length_mm=35, pixel_pitch_um=6.9, shape=(-3, 10))
    with pytest.raises(ParameterError, match="`focal_length_mm`"):
        Camera(focal_length_mm=-35, pixel_pitch_um=6.9, shape=SHAPE)
    with pytest.raises(ParameterError, match="`pixel_pitch_um`"):
        Camera(focal_length_mm=35, pixel_pitch_um=0, shape=SHAPE)
    with pytest.raises(ParameterError, match="focal_length_mm"):
        Camera(shape=SHAPE)
    with pytest.raises(ParameterError, match="`fov_deg`"):
        Camera.from_fov(0, SHAPE)
    with pytest.raises(ParameterError, match="`axis`"):
        Camera.from_fov(10, SHAPE, axis="z")
    with pytest.raises(ShapeError, match="`xy`"):
        Camera.from_fov(10, SHAPE).pixels_to_vectors(np.zeros((3, 3)))
    with pytest.raises(ShapeError, match="`dist_coeffs`"):
        Camera.from_fov(10, SHAPE, dist_coeffs=[0.1, 0.2, 0.3])
    with pytest.raises(ParameterError, match="`dec_deg`"):
        attitude_matrix(0, 95, 0)
    with pytest.raises(ParameterError, match="`roll_deg`"):
        attitude_matrix(0, 0, np.nan)
    with pytest.raises(ParameterError, match="`R`"):
        radecroll_from_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ParameterError, match="`q`"):
        quaternion_to_matrix([0, 0, 0, 0])
    with pytest.raises(ShapeError, match="`attitude`"):
        as_attitude_matrix([1.0, 2.0])


@pytest.mark.parametrize("dist", [None, [-0.02, 0.003, 0.0, 0.0, 0.0]])
def test_angle_between_projected_stars_is_catalogue_separation(dist):
    cat = read_bsc5()
    cam = Camera.from_fov(ALT40["fov"], SHAPE, dist_coeffs=dist)
    xy, on = cam.project(cat["ra"], cat["dec"], (ALT40["ra"], ALT40["dec"], ALT40["roll"]))
    xy = xy[on]
    v = radec_to_vectors(cat["ra"][on], cat["dec"][on])
    i, j = np.triu_indices(len(xy), 1)
    sep = np.arctan2(np.linalg.norm(np.cross(v[i], v[j]), axis=1), np.sum(v[i] * v[j], axis=1))
    got = cam.angle_between(xy[i], xy[j])
    assert len(sep) > 50
    assert np.abs(np.degrees(got - sep)).max() * 3600 < 1e-6  # arcsec
    # and back to the sky
    ra, dec = cam.pixels_to_radec(xy, (ALT40["ra"], ALT40["dec"], ALT40["roll"]))
    assert np.allclose(radec_to_vectors(ra, dec), v, atol=1e-12)


def test_distortion_fold_back_is_not_on_frame():
    # strong barrel distortion: r_d = r (1 + k1 r^2) has a maximum at r = 1/sqrt(-3 k1) and folds back
    cam = Camera(shape=(500, 500), focal_length_px=400.0, dist_coeffs=[-0.3, 0, 0, 0, 0])
    far = np.array([[1.6, 0.0, 1.0]])  # r = 1.6: r_d = 1.6 (1 - 0.768) = 0.37 -> lands on the frame
    assert cam.contains(cam.vectors_to_pixels(far))[0]
    R = attitude_matrix(0.0, 0.0, 0.0)
    ra, dec = vectors_to_radec(far @ R)  # v_icrs = R^T v_cam
    _, on = cam.project(ra, dec, R)
    assert not on[0]
    near = cam.pixels_to_vectors([[400.0, 300.0]])
    ra2, dec2 = vectors_to_radec(near @ R)
    xy2, on2 = cam.project(ra2, dec2, R)
    assert on2[0] and np.allclose(xy2[0], [400.0, 300.0], atol=1e-6)


def test_attitude_round_trip_random():
    rng = np.random.default_rng(12)
    for ra, dec, roll in zip(rng.uniform(0, 360, 300), rng.uniform(-89.5, 89.5, 300), rng.uniform(0, 360, 300)):
        got = radecroll_from_matrix(attitude_matrix(ra, dec, roll))
        assert np.allclose(got, (ra, dec, roll), atol=1e-8)
        # a star 0.1 deg north of the boresight appears at angle `roll` counter-clockwise from image up
        cam = Camera(shape=(101, 101), focal_length_px=1000.0)
        xy, _ = cam.project(np.radians([ra]), np.radians([dec + 0.1]), (ra, dec, roll))
        dx, dy = xy[0] - 50.0
        diff = (np.degrees(np.arctan2(-dx, -dy)) - roll + 180.0) % 360.0 - 180.0
        assert abs(diff) < 1e-3


# -- the radial-only fast path (numpy) against OpenCV ------------------------------------------------------------
FOV = 11.425


def _opencv_pixels(cam, v):
    """cv2.projectPoints of camera-frame vectors, (n, 2)."""
    proj, _ = cv2.projectPoints(v.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.camera_matrix,
                                np.array([cam.k1, 0.0, 0.0, 0.0]))
    return proj.reshape(-1, 2)


def _opencv_vectors(cam, xy):
    """cv2.undistortPoints of pixel positions as unit vectors, (n, 3)."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    uv = cv2.undistortPoints(xy.reshape(-1, 1, 2), cam.camera_matrix, np.array([cam.k1, 0.0, 0.0, 0.0]), None, None,
                             None, crit).reshape(-1, 2)
    v = np.column_stack([uv, np.ones(len(uv))])
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("k1", [0.08, -0.05])
def test_radial_k1_matches_opencv_and_round_trips(k1):
    cam = Camera.from_fov(FOV, SHAPE).replace(k1=k1)
    assert cam.k1 == k1 and cam.dist_coeffs.tolist() == [k1, 0.0, 0.0, 0.0]
    xy = np.random.default_rng(5).uniform([-0.5, -0.5], [1023.5, 767.5], (200, 2))
    v = cam.pixels_to_vectors(xy)
    assert np.abs(cam.vectors_to_pixels(v) - xy).max() < 1e-9
    assert np.abs(_opencv_pixels(cam, v) - xy).max() < 1e-6  # OpenCV with dist_coeffs (k1, 0, 0, 0)
    assert np.abs(cam.pixels_to_vectors(xy) - _opencv_vectors(cam, xy)).max() < 1e-9
    # the model directly: x = cx + f u (1 + k1 r^2)
    u = v[:, :2] / v[:, 2:]
    d = 1 + k1 * np.sum(u**2, axis=1)
    assert np.allclose(cam.vectors_to_pixels(v), [cam.cx, cam.cy] + cam.fx * u * d[:, None], atol=1e-9, rtol=0)


def test_fov_with_distortion_is_the_true_edge_to_edge_angle():
    cam = Camera.from_fov(FOV, SHAPE)
    assert cam.fx == pytest.approx(512 / np.tan(np.radians(FOV / 2)), rel=1e-15)
    # no distortion: the true FOV is the pinhole one, on every axis
    for axis in ("x", "y", "diag"):
        assert cam.fov_deg(axis, distortion=True) == pytest.approx(cam.fov_deg(axis), rel=1e-12)
    assert cam.fov_deg(distortion=True) == pytest.approx(FOV, rel=1e-12)
    lens = cam.replace(k1=0.1)
    edges = np.array([[-0.5, lens.cy], [SHAPE[1] - 0.5, lens.cy]])
    v = _opencv_vectors(lens, edges)
    assert lens.fov_deg(distortion=True) == pytest.approx(np.degrees(np.arccos(v[0] @ v[1])), rel=1e-9)
    assert lens.fov_deg(distortion=True) < FOV  # positive k1 pushes the edge out: less sky on the frame
    assert lens.fov_deg() == pytest.approx(FOV, rel=1e-12)  # the pinhole part alone is unchanged


def test_half_diagonal():
    cam = Camera(shape=SHAPE, focal_length_px=2000.0, principal_point=(500.0, 380.0))
    # the farthest corner from (500, 380) is (1023.5, 767.5)
    assert cam.half_diagonal() == pytest.approx(np.arctan(np.hypot(523.5, 387.5) / 2000.0), rel=1e-12)
    bent = cam.replace(k1=0.2)
    v = _opencv_vectors(bent, np.array([[1023.5, 767.5]]))[0]
    assert bent.half_diagonal() == pytest.approx(np.arccos(v[2]), rel=1e-9)
    assert bent.half_diagonal() < cam.half_diagonal()


def test_fold_back_rows_are_undistorted_by_opencv():
    # k1 = -0.3 at f = 400 px: the distorted radius peaks at 0.70 (r_u = 1.05); frame corners at r_d 0.88 have no
    # undistorted radius, Newton's method cannot converge there and OpenCV's iteration decides, as without the fast path
    cam = Camera(shape=(500, 500), focal_length_px=400.0, dist_coeffs=[-0.3, 0, 0, 0, 0])
    xy = np.array([[-0.5, -0.5], [400.0, 300.0], [np.nan, 1.0]])
    v = cam.pixels_to_vectors(xy)
    assert np.allclose(v[:2], _opencv_vectors(cam, xy[:2]), atol=1e-12, rtol=0)
    assert np.all(np.isnan(v[2]))


# -- immutability and replace ------------------------------------------------------------------------------------
def test_camera_is_immutable_and_compares_by_value():
    cam = Camera.from_fov(10.0, SHAPE, dist_coeffs=[0.05, 0, 0, 0])
    with pytest.raises(AttributeError, match="immutable"):
        cam.fx = 100.0
    with pytest.raises(AttributeError, match="immutable"):
        del cam.cx
    with pytest.raises(ValueError, match="read-only"):
        cam.dist_coeffs[0] = 0.0
    coeffs = np.array([0.05, 0.0, 0.0, 0.0])
    other = Camera.from_fov(10.0, SHAPE, dist_coeffs=coeffs)
    coeffs[0] = 1.0  # the camera keeps its own copy
    assert other.k1 == 0.05
    assert other == cam and hash(other) == hash(cam) and len({cam, other}) == 1
    assert cam != cam.replace(cx=cam.cx + 1) and cam != "camera"
    assert Camera.from_dict(cam.describe()) == cam


def test_replace():
    cam = Camera(shape=SHAPE, focal_length_px=5000.0, pixel_pitch_um=6.9)
    new = cam.replace(focal_length_px=5100.0, k1=0.09, cx=518.0, cy=389.5)
    assert (new.fx, new.fy, new.k1, new.principal_point) == (5100.0, 5100.0, 0.09, (518.0, 389.5))
    assert new.dist_coeffs.tolist() == [0.09, 0.0, 0.0, 0.0] and new.pixel_pitch_um == 6.9 and new.shape == SHAPE
    assert (cam.fx, cam.k1, cam.dist_coeffs, cam.cx) == (5000.0, 0.0, None, 511.5)  # unchanged
    assert new.replace(k1=0.0).dist_coeffs is None
    assert new.replace(k1=0.0) == cam.replace(cx=518.0, cy=389.5, focal_length_px=5100.0)
    full = Camera(shape=SHAPE, focal_length_px=(5000.0, 5010.0), dist_coeffs=[0.1, -0.02, 1e-4, 0.0, 0.01])
    k = full.replace(k1=0.2)
    assert k.dist_coeffs.tolist() == [0.2, -0.02, 1e-4, 0.0, 0.01] and (k.fx, k.fy) == (5000.0, 5010.0)
    assert np.abs(k.vectors_to_pixels(k.pixels_to_vectors([[10.0, 20.0]])) - [10.0, 20.0]).max() < 1e-9
    p = full.replace(principal_point=(500.0, 400.0), shape=(800, 1000), pixel_pitch_um=3.45, dist_coeffs=None)
    assert (p.cx, p.cy, p.shape, p.pixel_pitch_um, p.dist_coeffs, p.k1) == (500.0, 400.0, (800, 1000), 3.45, None, 0.0)
    assert full.replace(focal_length_px=4000.0).fy == 4000.0


def test_replace_bad_input():
    cam = Camera.from_fov(10.0, SHAPE)
    with pytest.raises(TypeError, match="focal_length"):
        cam.replace(focal_length=10.0)
    with pytest.raises(ParameterError, match="`focal_length_px`"):
        cam.replace(focal_length_px=-1.0)
    with pytest.raises(ParameterError, match="`focal_length_px`"):
        cam.replace(focal_length_px=np.inf)
    with pytest.raises(ParameterError, match="`k1`"):
        cam.replace(k1=np.nan)
    with pytest.raises(ParameterError, match="`cx`"):
        cam.replace(cx=np.inf)
    with pytest.raises(ParameterError, match="`principal_point` or `cx`"):
        cam.replace(principal_point=(1.0, 2.0), cy=3.0)
    with pytest.raises(ParameterError, match="`shape`"):
        cam.replace(shape=(0, 10))
    with pytest.raises(ShapeError, match="`dist_coeffs`"):
        cam.replace(dist_coeffs=[0.1, 0.2])
    with pytest.raises(ShapeError, match="`focal_length_px`"):
        cam.replace(focal_length_px=(1.0, 2.0, 3.0))
