"""The camera fit's own Levenberg-Marquardt with the analytic Jacobian, against scipy's least squares.

The references are independent of startrack's fit: the same pixel model written here with
:meth:`Camera.vectors_to_pixels` and scipy's rotation vectors, minimised by
:func:`scipy.optimize.least_squares` with its finite-difference Jacobian, and a central-difference
covariance.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from attitude_util import SHAPE, TRUE_LENS, synthetic_frames
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from startrack.attitude import calibrate_camera, fit_camera
from startrack.camera import Camera
from startrack.errors import ParameterError
from startrack.sky import angular_separation
from startrack.sky.rotations import attitude_matrix
from startrack.units import RAD_PER_ARCSEC


def _pixels(p, frames, R0s, lens0, fit_pp):
    """Predicted minus detected pixels of all frames for p = [w_1..w_m, df, k1(, cx, cy)] (the test's model)."""
    m = len(frames)
    f, k1 = lens0.focal_length_px * (1 + p[3 * m]), p[3 * m + 1]
    cx, cy = (p[3 * m + 2], p[3 * m + 3]) if fit_pp else (lens0.cx, lens0.cy)
    cam = Camera(shape=SHAPE, focal_length_px=f, principal_point=(cx, cy), dist_coeffs=[k1, 0, 0, 0])
    out = []
    for j, ((xy, ref), R0) in enumerate(zip(frames, R0s)):
        R = Rotation.from_rotvec(p[3 * j:3 * j + 3]).as_matrix() @ R0
        out.append((cam.vectors_to_pixels(ref @ R.T) - xy).ravel())
    return np.concatenate(out)


def _reference_fit(frames, R0s, lens0, fit_pp):
    m = len(frames)
    p0 = np.zeros(3 * m + (4 if fit_pp else 2))
    p0[3 * m + 1] = lens0.k1
    if fit_pp:
        p0[3 * m + 2:] = lens0.cx, lens0.cy
    fun = lambda p: _pixels(p, frames, R0s, lens0, fit_pp)  # noqa: E731
    sol = least_squares(fun, p0, method="lm", x_scale="jac", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    return sol.x, fun


def test_fit_camera_agrees_with_scipy_least_squares():
    frames, Rs = synthetic_frames(0.1, n_stars=20, rng=5, lens=TRUE_LENS.replace(cx=511.5, cy=383.5))
    (xy, ref), R = frames[0], Rs[0]
    start = Camera.from_fov(11.3, SHAPE)  # 1 % off, k1 0
    R0 = Rotation.from_rotvec([3e-4, -2e-4, 1e-3]).as_matrix() @ R
    R1, lens, inl, res = fit_camera(xy, ref, R0, start, clip=np.inf)
    p, fun = _reference_fit([(xy, ref)], [R0], start, fit_pp=False)
    R_ref = Rotation.from_rotvec(p[:3]).as_matrix() @ R0
    assert inl.all()
    assert lens.focal_length_px == pytest.approx(start.focal_length_px * (1 + p[3]), rel=1e-9)
    assert lens.k1 == pytest.approx(p[4], abs=1e-7)
    assert angular_separation(R1[2], R_ref[2]) / RAD_PER_ARCSEC < 1e-4
    assert angular_separation(R1[0], R_ref[0]) / RAD_PER_ARCSEC < 1e-4
    # the residuals returned are detected minus predicted, the reference's with the sign flipped
    assert np.allclose(res.ravel(), -fun(p), atol=1e-7)
    # and the fit recovers the truth to the noise: 0.1 px on 20 stars
    assert lens.focal_length_px == pytest.approx(5100.0, rel=2e-3)


def test_fit_camera_converges_from_a_poor_start():
    # noise free: 5 % off in focal length, k1 0 against 0.09, the attitude 0.3 deg off (about 100 px)
    true = TRUE_LENS.replace(cx=511.5, cy=383.5)
    frames, Rs = synthetic_frames(0.0, n_stars=25, rng=2, lens=true)
    (xy, ref), R = frames[2], Rs[2]
    start = true.replace(focal_length_px=5100.0 * 1.05, k1=0.0)
    R0 = Rotation.from_rotvec(np.radians([0.2, -0.2, 0.5])).as_matrix() @ R
    R1, lens, inl, res = fit_camera(xy, ref, R0, start, clip=np.inf)
    assert np.abs(res).max() < 1e-6
    assert lens.focal_length_px == pytest.approx(5100.0, rel=1e-9)
    assert lens.k1 == pytest.approx(0.09, abs=1e-7)
    assert np.allclose(R1, R, atol=1e-10)


def test_calibration_agrees_with_scipy_and_its_covariance_with_central_differences():
    frames, Rs = synthetic_frames(0.05, n_stars=25, rng=11)
    lens0 = Camera.from_fov(11.4, SHAPE)
    cal = calibrate_camera(frames, SHAPE, lens=lens0, clip=np.inf)
    # the same starting attitudes calibrate_camera uses (Wahba through the starting lens) are not needed: the
    # minimum does not depend on them; start the reference at the truth
    p, fun = _reference_fit(frames, Rs, lens0, fit_pp=True)
    m = len(frames)
    assert cal.lens.focal_length_px == pytest.approx(lens0.focal_length_px * (1 + p[3 * m]), rel=1e-9)
    assert cal.lens.k1 == pytest.approx(p[3 * m + 1], abs=1e-7)
    assert (cal.lens.cx, cal.lens.cy) == pytest.approx(tuple(p[3 * m + 2:]), abs=1e-5)
    for j, R in enumerate(cal.rotations):
        R_ref = Rotation.from_rotvec(p[3 * j:3 * j + 3]).as_matrix() @ Rs[j]
        assert angular_separation(R[2], R_ref[2]) / RAD_PER_ARCSEC < 1e-4
    # covariance: s^2 (J^T J)^-1 from a central-difference Jacobian of the reference model at its minimum
    steps = np.concatenate([np.full(3 * m, 1e-7), [1e-7, 1e-5, 1e-3, 1e-3]])
    J = np.column_stack([(fun(p + np.eye(len(p))[k] * steps[k]) - fun(p - np.eye(len(p))[k] * steps[k]))
                         / (2 * steps[k]) for k in range(len(p))])
    r = fun(p)
    cov = np.linalg.inv(J.T @ J) * (r @ r) / (len(r) - len(p))
    sd = np.sqrt(np.diag(cov))
    assert cal.sigma["focal_length_px"] == pytest.approx(sd[3 * m] * lens0.focal_length_px, rel=1e-4)
    assert cal.sigma["k1"] == pytest.approx(sd[3 * m + 1], rel=1e-4)
    assert cal.sigma["cx"] == pytest.approx(sd[3 * m + 2], rel=1e-4)
    assert cal.sigma["cy"] == pytest.approx(sd[3 * m + 3], rel=1e-4)
    # attitude sigma about the camera axes: the left perturbation here, a rotation vector there (equal to first order)
    assert np.allclose(cal.attitude_sigma_arcsec.ravel(), sd[:3 * m] / RAD_PER_ARCSEC, rtol=1e-3)


def test_fit_camera_refuses_non_finite_input_and_stars_behind_the_camera():
    R = attitude_matrix(10.0, 20.0, 30.0)
    lens = Camera.from_fov(11.4, SHAPE)
    xy = np.array([[100.0, 100.0], [500.0, 300.0], [900.0, 600.0], [np.nan, 5.0]])
    ref = lens.pixels_to_vectors(np.nan_to_num(xy)) @ R
    with pytest.raises(ParameterError, match="det_xy"):
        fit_camera(xy, ref, R, lens)
    with pytest.raises(ParameterError, match="behind the camera"):
        fit_camera(xy[:3], -ref[:3], R, lens)


def test_the_camera_fit_needs_no_scipy_optimize():
    code = ("import sys, numpy as np\n"
            "from startrack.attitude import fit_camera\n"
            "from startrack.camera import Camera\n"
            "from startrack.sky.rotations import attitude_matrix\n"
            "lens = Camera.from_fov(11.4, (768, 1024)); R = attitude_matrix(10, 20, 30)\n"
            "xy = np.random.default_rng(0).uniform(50, 700, (12, 2))\n"
            "fit_camera(xy, lens.pixels_to_vectors(xy) @ R, R, lens)\n"
            "print('scipy.optimize' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
