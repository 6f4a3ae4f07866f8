"""Moving camera in the renderer: trajectory paths, rolling shutter row by row, sky fields, sidecars, bad input."""

import json

import numpy as np
import pytest

from startrack import io
from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.motion import Exposure, SkyPaths, Trajectory, image_streaks
from startrack.psf import PSF, PixelGaussian, pixel_integrated_gaussian
from startrack.rendering import render, render_sky, render_sky_field, rerender, save_render
from startrack.sky import read_bsc5
from startrack.table import Table

ALT40 = (172.3689268775693, 57.64932646183326, 303.4219960334409)
FOV40 = 11.425367052646354
N_STEPS = 10_000


def _sky_stars(cam, tr, exp, xy_guess):
    """Star table (mid-exposure x, y) and paths for directions seen near `xy_guess` at mid-exposure."""
    ra, dec = cam.pixels_to_radec(np.asarray(xy_guess, float), tr.at(exp.mid_s).as_matrix())
    paths = SkyPaths(cam, tr, exp, ra, dec)
    _, xy = paths.mid_exposure(cam.shape[0])
    stars = Table({"id": np.arange(len(ra)), "x": xy[:, 0], "y": xy[:, 1], "flux_e": np.full(len(ra), 1e4),
                   "ra": ra, "dec": dec})
    return stars, paths


def _brute_rows(cam, tr, exp, stars, sigma, reach=7):
    """Each row r integrates its own window [t_r, t_r + T]: N_STEPS midpoint times, projected by explicit matrices.

    Only pixels within `reach` px of the streak are integrated (beyond 10 sigma the light is < 1e-20).
    """
    h, w = cam.shape
    line = exp.readout_s / h
    frac = (np.arange(N_STEPS) + 0.5) / N_STEPS
    img = np.zeros((h, w))
    for ra, dec, flux, x_lo, x_hi, y_lo, y_hi in zip(
            stars["ra"], stars["dec"], stars["flux_e"], stars["x_lo"], stars["x_hi"], stars["y_lo"], stars["y_hi"]):
        v = np.array([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)])
        cols = np.arange(max(0, int(x_lo) - reach), min(w, int(x_hi) + reach + 2))
        for r in range(max(0, int(y_lo) - reach), min(h, int(y_hi) + reach + 2)):
            t = exp.start_s + r * line + frac * exp.length_s
            xy = cam.vectors_to_pixels(tr.matrices(t) @ v)
            fx = pixel_integrated_gaussian(cols[:, None].astype(float), xy[None, :, 0], sigma)
            gy = pixel_integrated_gaussian(float(r), xy[:, 1], sigma)
            img[r, cols] += flux / N_STEPS * (fx @ gy)
    return img


@pytest.mark.parametrize("readout_s", [0.0, 0.04])
def test_rows_follow_the_trajectory_against_brute_force(readout_s):
    """Curved paths (fast roll) and a rolling shutter: every pixel within 1e-4 of the row-by-row time integral."""
    cam = Camera.from_fov(10.0, (60, 80))
    tr = Trajectory.constant_rate((30.0, 20.0, 10.0), (2.0, 10.0, 60.0))  # 60 deg/s roll: curved streaks
    exp = Exposure(0.05, start_s=0.01, readout_s=readout_s)
    stars, paths = _sky_stars(cam, tr, exp, [[60.0, 42.0]])
    s = image_streaks(cam, tr, exp, stars["ra"], stars["dec"])
    for c, a, b in (("x_lo", "x_start", "x_end"), ("y_lo", "y_start", "y_end")):
        stars[c] = np.minimum(s[a], s[b]) - 1.0  # a curved path bulges: 1 px of room
        stars[c.replace("lo", "hi")] = np.maximum(s[a], s[b]) + 1.0
    assert np.hypot(s["dx"], s["dy"])[0] > 3.0
    sigma = 0.7
    det = Detector(cam.shape, read_noise_e=0.0, exposure_s=0.05)
    frame, truth = render(stars, PixelGaussian(sigma), det, noise=False, paths=paths, stamp_size=13)
    ref = _brute_rows(cam, tr, exp, stars, sigma)
    big = ref > 1e-6 * ref.max()
    rel = np.abs(frame - ref)[big] / ref[big]
    assert rel.max() < 1e-4, rel.max()
    assert np.abs(frame - ref)[~big].max() < 1e-9 * ref.max()
    np.testing.assert_allclose(truth["dx"], s["dx"], atol=1e-12)
    np.testing.assert_allclose(truth["t_mid_s"], s["t_mid_s"], atol=1e-15)


def test_rolling_shutter_star_positions_follow_the_trajectory_row_by_row():
    """Stars down one column: each is where the trajectory puts it at its own row's mid-exposure time."""
    cam = Camera.from_fov(10.0, (300, 200))
    tr = Trajectory.constant_rate((80.0, -10.0, 0.0), (0.0, 2.0, 0.0))  # stars move along -x
    exp = Exposure(0.02, readout_s=0.03)
    rows = np.array([20.0, 80.0, 150.0, 220.0, 280.0])
    stars, paths = _sky_stars(cam, tr, exp, np.column_stack([np.full(5, 100.0), rows]))
    det = Detector(cam.shape, read_noise_e=0.0, exposure_s=0.02)
    frame, truth = render(stars, PixelGaussian(0.8), det, noise=False, paths=paths)
    line = 0.03 / 300
    np.testing.assert_allclose(truth["t_mid_s"], truth["y"] * line + 0.01, atol=1e-12)
    for i in range(5):  # the trajectory at that time, projected independently
        xy, _ = cam.project(truth["ra"][i:i + 1], truth["dec"][i:i + 1], tr.at(truth["t_mid_s"][i]).as_matrix(),
                            margin=-1e9)
        np.testing.assert_allclose([truth["x"][i], truth["y"][i]], xy[0], atol=1e-8)
        # the rendered light's centroid is that position too
        yy, xx = np.mgrid[:300, :200]
        win = (np.abs(yy - truth["y"][i]) < 12) & (np.abs(xx - truth["x"][i]) < 12)
        m = np.where(win, frame, 0.0)
        assert (m * xx).sum() / m.sum() == pytest.approx(truth["x"][i], abs=2e-3)
        assert (m * yy).sum() / m.sum() == pytest.approx(truth["y"][i], abs=2e-3)
    # the skew: later rows see the scene later, so the column of stars leans (f * w * line px per row)
    speed = cam.focal_length_px * np.radians(2.0)
    slope = np.polyfit(truth["y"], truth["x"], 1)[0]
    assert slope == pytest.approx(-speed * line, rel=0.02)
    assert abs(truth["x"][-1] - truth["x"][0]) > 0.9


def test_sky_field_trajectory_rerenders_bit_for_bit(tmp_path):
    cam = Camera.from_fov(FOV40, (384, 512))
    det = Detector((384, 512), exposure_s=0.1, background_e=50.0, read_noise_e=5.0, offset_adu=100.0)
    tr = Trajectory.constant_rate(ALT40, (0.5, -1.0, 2.0), t0_s=0.05)
    exp = Exposure(0.1, readout_s=0.02)
    frame, truth, settings = render_sky_field(cam, None, PixelGaussian(0.7), det, seed=3, aperture_mm=20.0,
                                              mag_limit=5.5, trajectory=tr, exposure=exp)
    assert len(truth) >= 3 and {"dx", "dy", "t_mid_s"} <= set(truth.colnames)
    assert settings["trajectory"] == tr.describe() and settings["exposure"] == exp.describe()
    paths = save_render(tmp_path / "moving.png", frame, truth, settings)
    side = io.read_sidecar(paths[2])
    f2, t2, s2 = rerender(json.loads(json.dumps(side)))
    assert np.array_equal(f2, io.read_frame(paths[0])) and np.array_equal(f2, frame)
    assert np.array_equal(t2["x"], truth["x"]) and np.array_equal(t2["dx"], truth["dx"])
    s = image_streaks(cam, tr, exp, truth["ra"], truth["dec"])
    np.testing.assert_allclose(truth["x"], s["x"], atol=1e-9)
    on = (truth["flags"] & Flag.OUTSIDE_FRAME) == 0
    assert on.any()


def test_zero_rate_is_the_static_field():
    cam = Camera.from_fov(FOV40, (384, 512))
    det = Detector((384, 512), exposure_s=0.1)
    psf = PixelGaussian(0.7)
    cat = read_bsc5()
    static, ts = render_sky(cat, cam, ALT40, psf, det, aperture_mm=20.0, mag_limit=5.5, noise=False)
    still = Trajectory.constant_rate(ALT40, (0.0, 0.0, 0.0))
    moving, tm = render_sky(cat, cam, None, psf, det, aperture_mm=20.0, mag_limit=5.5, noise=False, trajectory=still)
    np.testing.assert_allclose(moving, static, rtol=0, atol=1e-9 * static.max())
    np.testing.assert_allclose(np.sort(tm["x"]), np.sort(ts["x"]), atol=1e-9)
    assert np.all(tm["dx"] == 0)


def test_bad_sky_motion():
    cam = Camera.from_fov(FOV40, (384, 512))
    det = Detector((384, 512), exposure_s=0.1)
    psf, cat = PixelGaussian(0.7), read_bsc5()
    tr = Trajectory.constant_rate(ALT40, (0.0, 1.0, 0.0))
    kw = dict(aperture_mm=20.0, mag_limit=5.0)
    with pytest.raises(ParameterError, match="not both"):
        render_sky(cat, cam, ALT40, psf, det, trajectory=tr, **kw)
    with pytest.raises(ParameterError, match="differs from the detector"):
        render_sky(cat, cam, None, psf, det, trajectory=tr, exposure=Exposure(0.2), **kw)
    with pytest.raises(ParameterError, match="with `trajectory`"):
        render_sky(cat, cam, ALT40, psf, det, exposure=Exposure(0.1), **kw)
    fast = Trajectory.constant_rate(ALT40, (0.0, 150.0, 0.0))  # 15 deg in 0.1 s: longer than the frame
    with pytest.raises(ParameterError, match="longer than the frame"):
        render_sky(cat, cam, None, psf, det, trajectory=fast, **kw)
    wild = Trajectory.constant_rate(ALT40, (0.0, 5000.0, 0.0))  # 500 deg in 0.1 s: stars leave the sky
    with pytest.raises(ParameterError, match="too far during the exposure"):
        render_sky(cat, cam, None, psf, det, trajectory=wild, **kw)
    short = Trajectory.from_quaternions([0.0, 0.05], [[1, 0, 0, 0], [1, 0, 0, 0]])
    with pytest.raises(ParameterError, match="not within the trajectory"):
        render_sky(cat, cam, None, psf, det, trajectory=short, **kw)
    with pytest.raises(ParameterError, match="paths"):
        render(Table({"x": [1.0], "y": [1.0], "flux_e": [1.0]}), psf, det, paths="sky")


class _AnyPSF(PSF):
    """A PSF of the generic kind (only ``stamp``): the pixel-integrated Gaussian's stamps, not its 1-D profiles."""

    def __init__(self, sigma):
        self._g = PixelGaussian(sigma)

    def stamp(self, x0, y0, size):
        return self._g.stamp(x0, y0, size)

    def stamp_size(self, fraction=1e-6):
        return self._g.stamp_size(fraction)

    def describe(self):
        return {"type": "AnyPSF", "sigma": self._g.sigma}


def test_rolling_shutter_generic_psf_path_matches_separable_path():
    cam = Camera.from_fov(10.0, (60, 80))
    tr = Trajectory.constant_rate((30.0, 20.0, 10.0), (2.0, 10.0, 60.0))
    exp = Exposure(0.05, readout_s=0.04)
    stars, paths = _sky_stars(cam, tr, exp, [[60.0, 42.0], [20.0, 10.0]])
    det = Detector(cam.shape, read_noise_e=0.0, exposure_s=0.05)
    fast, t1 = render(stars, PixelGaussian(0.7), det, noise=False, paths=paths)
    generic, t2 = render(stars, _AnyPSF(0.7), det, noise=False, paths=paths)
    np.testing.assert_allclose(generic, fast, rtol=1e-12, atol=1e-12 * fast.max())
    np.testing.assert_array_equal(t1["flags"], t2["flags"])
