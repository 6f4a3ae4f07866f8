"""Renderer: exact mean image, noise statistics, flux, edges, seeds, sidecars, sky fields, bad input."""

import numpy as np
import pytest
from peaks_util import bright_peaks
from scipy import stats

from startrack import io
from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.psf import Airy, PixelGaussian, pixel_integrated_gaussian
from startrack.rendering import (
    random_stars,
    render,
    render_field,
    render_sky,
    render_sky_field,
    rerender,
    save_render,
)
from startrack.sky import read_bsc5
from startrack.table import Table

ALT40 = (172.3689268775693, 57.64932646183326, 303.4219960334409)
FOV40 = 11.425367052646354


def _one(x, y, flux, **extra):
    return Table({"id": [0], "x": [x], "y": [y], "flux_e": [flux], **{k: [v] for k, v in extra.items()}})


def _reference(shape, x0, y0, flux, sigma):
    """Np f(x_i, x0) f(y_j, y0) over the whole frame, straight from paper Eq. 4."""
    h, w = shape
    fx = pixel_integrated_gaussian(np.arange(w), x0, sigma)
    fy = pixel_integrated_gaussian(np.arange(h), y0, sigma)
    return flux * fy[:, None] * fx[None, :]


@pytest.mark.parametrize("x0,y0", [(20.0, 17.0), (20.37, 16.58), (19.5, 17.5)])
def test_noise_free_frame_is_exact(x0, y0):
    shape, sigma, flux = (35, 41), 0.7, 12345.0
    psf = PixelGaussian(sigma)
    det = Detector(shape)
    frame, truth = render(_one(x0, y0, flux), psf, det, noise=False)
    assert frame.dtype == np.float64
    ref = _reference(shape, x0, y0, flux, sigma)
    k = psf.stamp_size()
    ix, iy = int(np.floor(x0 + 0.5)), int(np.floor(y0 + 0.5))
    box = (slice(iy - k // 2, iy + k // 2 + 1), slice(ix - k // 2, ix + k // 2 + 1))
    assert np.abs(frame[box] / ref[box] - 1).max() < 1e-9
    outside = np.ones(shape, bool)
    outside[box] = False
    assert np.all(frame[outside] == 0) and ref[outside].sum() < 1e-6 * flux
    # a star far from the edges sums to its flux (PixelGaussian: 1e-6 relative)
    assert frame.sum() == pytest.approx(flux, rel=1e-6)
    assert truth["flux_frame_e"][0] == pytest.approx(frame.sum(), rel=1e-12)
    assert truth["flags"][0] == 0


def test_stars_add_linearly_and_background_is_included():
    shape = (30, 30)
    psf = PixelGaussian(1.1)
    stars = Table({"id": [1, 2], "x": [14.2, 15.9], "y": [14.8, 13.1], "flux_e": [1e4, 3e3]})
    det = Detector(shape, background_e=40.0, dark_current_e_s=2.0, exposure_s=3.0)
    both, _ = render(stars, psf, det, noise=False)
    a, _ = render(stars[[0]], psf, det, noise=False)
    b, _ = render(stars[[1]], psf, det, noise=False)
    assert np.allclose(both - 46.0, (a - 46.0) + (b - 46.0), rtol=0, atol=1e-9)
    assert both.min() == pytest.approx(46.0)


def test_mean_of_noisy_renders_matches_chi_square():
    shape = (15, 15)
    psf = PixelGaussian(0.8)
    star = _one(7.3, 6.8, 5000.0)
    det = Detector(shape, read_noise_e=5.0, background_e=20.0, offset_adu=100.0, gain_e_per_adu=1.0)
    mean, _ = render(star, psf, det, noise=False)
    m = 400
    seeds = np.random.SeedSequence(2024).spawn(m)
    frames = np.stack([det.adu_to_electrons(render(star, psf, det, rng=np.random.default_rng(s))[0]) for s in seeds])
    var = det.pixel_variance_e(mean - 20.0) + 1.0 / 12.0
    chi2 = (((frames.mean(axis=0) - mean) ** 2) / (var / m)).sum()
    p = stats.chi2.sf(chi2, mean.size)
    assert 1e-4 < p < 1 - 1e-4, (chi2, mean.size)
    # per-pixel variance = mean + read_noise^2 (+ quantisation): z-scores of the sample variances
    s2 = frames.var(axis=0, ddof=1)
    z = (s2 - var) / (var * np.sqrt(2.0 / (m - 1)))
    assert abs(z.mean()) < 5 / np.sqrt(z.size) and np.abs(z).max() < 5
    # a wrong model (no read noise) fails the same test
    z_wrong = (s2 - (var - 25.0)) / (var * np.sqrt(2.0 / (m - 1)))
    assert abs(z_wrong.mean()) > 5 / np.sqrt(z.size)


def test_airy_flux_is_its_ensquared_energy():
    psf = Airy(0.55, 8.0, 5.0)
    det = Detector((64, 64))
    frame, truth = render(_one(32.0, 31.0, 1e5), psf, det, noise=False)
    k = psf.stamp_size()
    assert frame.sum() == pytest.approx(1e5 * psf.ensquared_energy(k), rel=1e-6)
    assert truth["flux_frame_e"][0] == pytest.approx(frame.sum())


def test_edges_partly_and_wholly_outside():
    shape = (40, 50)
    sigma = 0.9
    psf = PixelGaussian(sigma)
    stars = Table({"id": [10, 11, 12, 13], "x": [1.2, -1.0, -200.0, 25.0], "y": [20.0, 10.4, 5.0, 38.9],
                   "flux_e": [1e4, 1e4, 1e4, 2e4]})
    frame, truth = render(stars, psf, Detector(shape), noise=False)
    flags = truth["flags"]
    assert flags[0] == Flag.PARTLY_OUTSIDE and flags[3] == Flag.PARTLY_OUTSIDE
    assert flags[1] == Flag.OUTSIDE_FRAME and flags[2] == Flag.OUTSIDE_FRAME
    assert len(truth) == 4 and truth["id"].tolist() == [10, 11, 12, 13]
    k = psf.stamp_size()
    ref = np.zeros(shape)
    for x, y, f in zip(stars["x"], stars["y"], stars["flux_e"]):  # each star's stamp, cut by the frame
        r1 = _reference(shape, x, y, f, sigma)
        m = np.zeros(shape, bool)
        ix, iy = int(np.floor(x + 0.5)), int(np.floor(y + 0.5))
        m[max(iy - k // 2, 0):max(iy + k // 2 + 1, 0), max(ix - k // 2, 0):max(ix + k // 2 + 1, 0)] = True
        ref += np.where(m, r1, 0.0)
    lit = ref > 0
    assert np.all(frame[~lit] == 0)
    assert np.abs(frame[lit] / ref[lit] - 1).max() < 1e-9  # the inside part is exact
    assert truth["flux_frame_e"][2] == 0.0
    # the light that landed: the fraction of the 1-D profile inside [-0.5, W - 0.5]
    inside0 = pixel_integrated_gaussian(np.arange(50), 1.2, sigma).sum()
    assert truth["flux_frame_e"][0] == pytest.approx(1e4 * inside0, rel=1e-6)


def test_empty_table_is_background_and_noise():
    det = Detector((32, 32), background_e=50.0, offset_adu=10.0)
    empty = Table({"x": [], "y": [], "flux_e": []})
    frame, truth = render(empty, PixelGaussian(0.6), det, rng=3)
    assert len(truth) == 0 and frame.dtype == np.uint16
    assert np.array_equal(frame, det.noise_frame(rng=3))
    mean, _ = render(Table(), PixelGaussian(0.6), det, noise=False)
    assert np.all(mean == 50.0)


def test_same_seed_same_frame_and_sidecar_rerender(tmp_path):
    det = Detector((64, 80), background_e=30.0, read_noise_e=8.0, offset_adu=50.0)
    psf = PixelGaussian(0.75)
    f1, t1, s1 = render_field((64, 80), 12, psf, det, seed=42, min_separation=6.0)
    f2, _, _ = render_field((64, 80), 12, psf, det, seed=42, min_separation=6.0)
    f3, t3, _ = render_field((64, 80), 12, psf, det, seed=43, min_separation=6.0)
    assert np.array_equal(f1, f2) and not np.array_equal(f1, f3)
    assert not np.allclose(t1["x"], t3["x"])
    paths = save_render(tmp_path / "field.png", f1, t1, s1)
    assert [p.name for p in paths] == ["field.png", "field.truth.csv", "field.json"]
    side = io.read_sidecar(paths[2])
    assert side["seed"] == 42 and side["psf"] == {"type": "PixelGaussian", "sigma": 0.75}
    f4, t4, _ = rerender(side)
    assert np.array_equal(f4, io.read_frame(paths[0]))
    back = io.read_truth(paths[1])
    assert np.allclose(back["x"], t4["x"], rtol=0, atol=1e-12) and np.array_equal(back["flags"], t4["flags"])


def test_random_stars_statistics():
    shape = (500, 600)
    t = random_stars(4000, shape, (1e2, 1e6), rng=1, margin=7.0)
    assert len(t) == 4000 and t["id"].tolist() == list(range(4000))
    assert t["x"].min() >= 6.5 and t["x"].max() <= 599.5 - 7 and t["y"].min() >= 6.5
    # log-uniform fluxes: KS test of log10(flux) against U(2, 6)
    assert stats.kstest(np.log10(t["flux_e"]), stats.uniform(2, 4).cdf).pvalue > 1e-3
    assert stats.kstest(t["x"], stats.uniform(6.5, 600 - 14).cdf).pvalue > 1e-3
    sep = random_stars(300, shape, rng=2, min_separation=15.0)
    from scipy.spatial.distance import pdist

    assert len(sep) == 300 and pdist(sep.xy()).min() >= 15.0
    with pytest.raises(ParameterError, match="`min_separation`"):
        random_stars(500, (50, 50), rng=0, min_separation=10.0)
    assert len(random_stars(0, shape, rng=0)) == 0


def test_sky_field_truth_and_rerender(tmp_path):
    cam = Camera.from_fov(FOV40, (768, 1024))
    det = Detector((768, 1024), exposure_s=0.1, background_e=100.0, offset_adu=100.0)
    psf = PixelGaussian(0.6)
    frame, truth, settings = render_sky_field(cam, ALT40, psf, det, seed=5, aperture_mm=35.0 / 1.9, mag_limit=6.5,
                                              epoch=2019.57)
    assert truth["id"][0] == 4301  # Dubhe, the brightest star in the field
    xy, on = cam.project(truth["ra"], truth["dec"], ALT40)
    assert np.abs(xy - truth.xy()).max() < 1e-9
    assert np.all(np.diff(truth["flux_e"]) <= 0)
    assert np.all(on == ((truth["flags"] & Flag.OUTSIDE_FRAME) == 0))
    f2, t2, _ = rerender(io.read_sidecar(io.write_sidecar(tmp_path / "sky.json", settings)))
    assert np.array_equal(frame, f2) and np.array_equal(truth["id"], t2["id"])


def test_catalogue_field_matches_real_frame(real_dir):
    """Bright stars of a rendered BSC field at the published solution sit within 1 px of the real frame's."""
    real = io.read_frame(real_dir / "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff")
    cam = Camera.from_fov(FOV40, real.shape)
    det = Detector(real.shape, exposure_s=0.2, background_e=200.0, read_noise_e=10.0, offset_adu=100.0)
    frame, truth = render_sky(read_bsc5(), cam, ALT40, PixelGaussian(0.6), det, aperture_mm=35.0 / 1.9,
                              mag_limit=6.0, epoch=2019.57, rng=1)
    rendered = bright_peaks(frame, threshold=30 * 10.0)
    found = bright_peaks(real, threshold=2000)
    assert len(rendered) >= 10
    d = np.linalg.norm(rendered[:, None, :] - found[None, :, :], axis=2).min(axis=1)
    assert np.all(d < 1.0), np.sort(d)


def test_bad_inputs():
    psf, det = PixelGaussian(0.6), Detector((20, 20))
    for col, val in [("flux_e", -1.0), ("flux_e", np.nan), ("x", np.nan), ("y", np.inf)]:
        kw = {"x": [5.0], "y": [5.0], "flux_e": [100.0]}
        kw[col] = [val]
        with pytest.raises(ParameterError, match=col):
            render(Table(kw), psf, det)
    with pytest.raises(ParameterError, match="flux_e"):
        render(Table({"x": [1.0], "y": [2.0]}), psf, det)
    with pytest.raises(ParameterError, match="flux_e"):
        render(_one(5.0, 5.0, 1e20), psf, det)
    with pytest.raises(ParameterError, match="`stamp_size`"):
        render(_one(5.0, 5.0, 10.0), PixelGaussian(5.0), Detector((9, 9)))
    with pytest.raises(ParameterError, match="`stamp_size`"):
        render(_one(5.0, 5.0, 10.0), psf, det, stamp_size=4)
    with pytest.raises(ParameterError, match="`detector`"):
        render(_one(5.0, 5.0, 10.0), psf, None)
    with pytest.raises(ParameterError, match="`psf`"):
        render(_one(5.0, 5.0, 10.0), "gauss", det)
    for shape in [(0, 10), (-5, 10)]:
        with pytest.raises(ParameterError, match="`shape`"):
            random_stars(3, shape)
    with pytest.raises(ParameterError, match="`n`"):
        random_stars(-1, (10, 10))
    with pytest.raises(ParameterError, match="`flux_range_e`"):
        random_stars(3, (10, 10), (-1, 10))
    with pytest.raises(ParameterError, match="`flux_range_e`"):
        random_stars(3, (10, 10), (100, 10))
    with pytest.raises(ParameterError, match="`seed`"):
        render_field((20, 20), 3, psf, det, seed=None)
    stars = _one(5.0, 5.0, 10.0)
    before = stars.copy()
    render(stars, psf, det, rng=0)
    assert np.array_equal(before["x"], stars["x"]) and np.array_equal(before["flux_e"], stars["flux_e"])


def test_shipped_synthetic_frames_rerender_exactly():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2] / "data" / "synthetic"
    sidecars = sorted(folder.glob("*.json"))
    if not sidecars:
        pytest.skip(f"no synthetic frames in {folder} (run scripts/make_synthetic.py)")
    for side in sidecars:
        settings = io.read_sidecar(side)
        frame, truth, _ = rerender(settings)
        assert np.array_equal(frame, io.read_frame(folder / settings["frame"])), side.name
        stored = io.read_truth(folder / settings["truth"])
        assert np.allclose(stored["x"], truth["x"], rtol=0, atol=1e-12) and np.array_equal(stored["id"], truth["id"])


def test_cli_random_and_sky(tmp_path, capsys):
    import json

    from startrack.cli import main

    out = tmp_path / "f.png"
    rc = main(["render", "--shape", "64", "80", "--stars", "5", "--sigma-psf", "0.7", "--read-noise", "10",
               "--seed", "9", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["stars"] == 5 and summary["dtype"] == "uint16"
    side = io.read_sidecar(tmp_path / "f.json")
    assert side["seed"] == 9 and side["detector"]["read_noise_e"] == 10.0
    assert np.array_equal(rerender(side)[0], io.read_frame(out))
    assert len(io.read_truth(tmp_path / "f.truth.csv")) == 5
    sky = tmp_path / "sky.tiff"
    rc = main(["render", "--catalog", "bsc5", "--ra-deg", str(ALT40[0]), "--dec-deg", str(ALT40[1]), "--roll-deg",
               str(ALT40[2]), "--fov-deg", str(FOV40), "--shape", "768", "1024", "--mag-limit", "6", "--out", str(sky)])
    assert rc == 0
    t = io.read_truth(tmp_path / "sky.truth.csv")
    assert t["id"][0] == 4301
    # bad input: a clear error, exit code 2, nothing written
    rc = main(["render", "--shape", "0", "10", "--out", str(tmp_path / "bad.png")])
    assert rc == 2 and "`shape`" in capsys.readouterr().err
    rc = main(["render", "--read-noise", "-1", "--out", str(tmp_path / "bad.png")])
    assert rc == 2 and "`read_noise_e`" in capsys.readouterr().err
    assert not list(tmp_path.glob("bad*"))


def test_saturated_stars_flagged():
    det = Detector((40, 40), read_noise_e=5.0, full_well_e=20000.0, offset_adu=100.0)
    stars = Table({"id": [0, 1], "x": [10.0, 30.0], "y": [10.0, 30.0], "flux_e": [1e6, 1e3]})
    frame, truth = render(stars, PixelGaussian(0.7), det, rng=1)
    assert det.saturation_adu == 20100 - 15
    assert abs(int(frame[10, 10]) - 20100) < 25 and frame[10, 10] >= det.saturation_adu
    assert truth["flags"].tolist() == [int(Flag.SATURATED), 0]
    mean, truth0 = render(stars, PixelGaussian(0.7), det, noise=False)
    assert truth0["flags"].tolist() == [int(Flag.SATURATED), 0]
