"""Property-based checks (hypothesis) of invariants that must hold for any input in range."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from startrack.camera import Camera
from startrack.centroid import cog, get_centroider
from startrack.lut import find_lut
from startrack.psf import PixelGaussian, pixel_integrated_gaussian
from startrack.table import Table

FAST = settings(max_examples=40, deadline=None)
offset = st.floats(-0.5, 0.5, allow_nan=False)
sigma = st.floats(0.45, 1.5, allow_nan=False)


@FAST
@given(x0=st.floats(-3, 3), s=st.floats(0.1, 3.0))
def test_pixel_fractions_sum_to_one_on_a_wide_grid(x0, s):
    xi = np.arange(-40, 41)
    f = pixel_integrated_gaussian(xi, x0, s)
    assert np.all(f >= 0)
    assert abs(f.sum() - 1.0) < 1e-12
    # no truncation on this grid: the first moment is x0 up to the sampling error of Eq. 17,
    # |.| <= sum_n exp(-2 pi^2 n^2 s^2) / (pi n)
    n = np.arange(1, 200)
    bound = np.sum(np.exp(-2 * np.pi**2 * n**2 * s**2) / n) / np.pi
    assert abs(f @ xi - x0) <= bound + 1e-9


@FAST
@given(x0=offset, y0=offset, s=sigma, k=st.sampled_from([3, 5, 7]))
def test_cog_lut_inverts_the_noise_free_cog(x0, y0, s, k):
    spot = 1e4 * PixelGaussian(s).stamp([x0], [y0], k)
    got = get_centroider("cog_lut", sigma_psf=s, roi=k)(spot)[0]
    np.testing.assert_allclose(got, [x0, y0], atol=1e-6)


@FAST
@given(x0=offset, y0=offset, s=sigma, k=st.sampled_from([3, 5, 7]))
def test_cog_mirror_symmetry(x0, y0, s, k):
    spot = PixelGaussian(s).stamp([x0], [y0], k)
    a = cog(spot)[0]
    b = cog(spot[:, :, ::-1])[0]  # mirror in x
    c = cog(spot[:, ::-1, :])[0]  # mirror in y
    np.testing.assert_allclose([b[0], b[1]], [-a[0], a[1]], atol=1e-12)
    np.testing.assert_allclose([c[0], c[1]], [a[0], -a[1]], atol=1e-12)


@FAST
@given(z=st.floats(-1.2, 1.2), s=sigma, k=st.sampled_from([3, 5]))
def test_lut_invert_is_the_inverse_of_forward(z, s, k):
    lut = find_lut("cog", PixelGaussian(s), k)
    x = lut.invert(np.array([z]))
    np.testing.assert_allclose(lut.forward(x), [z], atol=1e-9)


@FAST
@given(
    xy=st.lists(st.tuples(st.floats(0, 1023), st.floats(0, 767)), min_size=1, max_size=20),
    fov=st.floats(1.0, 60.0),
)
def test_camera_round_trip(xy, fov):
    cam = Camera.from_fov(fov, (768, 1024))
    p = np.array(xy, dtype=float)
    v = cam.pixels_to_vectors(p)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(cam.vectors_to_pixels(v), p, atol=1e-9)


@FAST
@given(vals=st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=1, max_size=30))
def test_table_csv_round_trip_is_exact(vals, tmp_path_factory):
    t = Table({"x": vals, "id": np.arange(len(vals))})
    p = tmp_path_factory.mktemp("csv") / "t.csv"
    t.to_csv(p)
    r = Table.from_csv(p)
    np.testing.assert_array_equal(r["x"].astype(float), np.asarray(vals, dtype=float))
    np.testing.assert_array_equal(r["id"], np.arange(len(vals)))
