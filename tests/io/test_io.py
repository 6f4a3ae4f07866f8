"""Frame files, truth tables, sidecars and pixel-convention converters."""

import numpy as np
import pytest

from startrack import io
from startrack.errors import FrameError, ShapeError
from startrack.table import Table


def _frame(dtype, shape=(13, 17)):
    rng = np.random.default_rng(1)
    hi = np.iinfo(dtype).max if np.issubdtype(dtype, np.integer) else 1e4
    return rng.uniform(0, hi, shape).astype(dtype)


@pytest.mark.parametrize(
    "suffix,dtype",
    [(".png", np.uint8), (".png", np.uint16), (".tif", np.uint8), (".tiff", np.uint16), (".tiff", np.float32),
     (".fits", np.uint16), (".fits", np.float64), (".fits", np.int32)],
)
def test_write_read_round_trip(tmp_path, suffix, dtype):
    a = _frame(dtype)
    p = io.write_frame(tmp_path / f"f{suffix}", a)
    b = io.read_frame(p)
    assert b.dtype == a.dtype and b.shape == a.shape
    assert np.array_equal(a, b)
    assert sorted(x.name for x in tmp_path.iterdir()) == [f"f{suffix}"]  # no temporary file left


def test_float64_tiff_becomes_float32(tmp_path):
    a = _frame(np.float64)
    b = io.read_frame(io.write_frame(tmp_path / "f.tiff", a))
    assert b.dtype == np.float32 and np.allclose(a, b, rtol=1e-7)


def test_colour_to_grey_rules(tmp_path):
    import cv2

    rgba = np.zeros((4, 5, 4), np.uint8)
    rgba[..., 0], rgba[..., 1], rgba[..., 2], rgba[..., 3] = 30, 60, 90, 255
    bgra = rgba[..., [2, 1, 0, 3]]
    p = tmp_path / "c.png"
    assert cv2.imwrite(str(p), bgra)
    assert np.allclose(io.read_frame(p), 60.0)  # mean of R, G, B; alpha ignored
    assert np.allclose(io.read_frame(p, colour="luminance"), 0.299 * 30 + 0.587 * 60 + 0.114 * 90)
    assert io.to_grey(rgba[..., :3]).dtype == np.float64
    assert io.to_grey(rgba[..., :1]).shape == (4, 5)
    with pytest.raises(FrameError, match="`frame`"):
        io.to_grey(np.zeros((4, 5, 2)))
    with pytest.raises(FrameError, match="`frame`"):
        io.to_grey(np.zeros(5))


def test_real_frames(real_dir):
    t = io.read_frame(real_dir / "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff")
    assert t.shape == (768, 1024) and t.dtype == np.uint16 and t.max() == 65535
    assert np.all((t[t < 65535] % 16) == 0)  # 12-bit data shifted by 4, kept as stored
    o = io.read_frame(real_dir / "openstartracker_science_cam_may8_img0.png")
    assert o.shape == (1040, 1392) and o.dtype == np.float64


def test_unreadable_files(tmp_path):
    with pytest.raises(FrameError, match="`path`"):
        io.read_frame(tmp_path / "nothing.png")
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png at all")
    with pytest.raises(FrameError, match="`path`"):
        io.read_frame(junk)
    good = io.write_frame(tmp_path / "t.png", _frame(np.uint16, (64, 64)))
    cut = tmp_path / "cut.png"
    cut.write_bytes(good.read_bytes()[:200])
    with pytest.raises(FrameError, match="`path`"):
        io.read_frame(cut)
    badfits = tmp_path / "b.fits"
    badfits.write_bytes(b"SIMPLE  =    T" + b" " * 50)
    with pytest.raises(FrameError, match="`path`"):
        io.read_frame(badfits)


def test_write_errors_leave_nothing(tmp_path):
    with pytest.raises(FrameError, match="PNG"):
        io.write_frame(tmp_path / "f.png", np.zeros((3, 3)))
    with pytest.raises(ShapeError, match="`frame`"):
        io.write_frame(tmp_path / "f.png", np.zeros((3, 3, 3), np.uint8))
    with pytest.raises(FrameError, match="suffix"):
        io.write_frame(tmp_path / "f.jpg", np.zeros((3, 3), np.uint8))
    assert list(tmp_path.iterdir()) == []


def test_sidecar_and_truth(tmp_path):
    fp = tmp_path / "field.png"
    tp, sp = io.sidecar_paths(fp)
    assert tp.name == "field.truth.csv" and sp.name == "field.json"
    settings = {"seed": np.int64(3), "arr": np.arange(3), "inf": float("inf"), "nested": {"a": np.float32(0.5)}}
    io.write_sidecar(sp, settings)
    back = io.read_sidecar(sp)
    assert back == {"seed": 3, "arr": [0, 1, 2], "inf": "inf", "nested": {"a": 0.5}}
    t = Table({"x": [1.5, 2.25], "y": [3.0, 4.0], "flags": [0, 256]})
    io.write_truth(tp, t)
    r = io.read_truth(tp)
    assert np.array_equal(r["x"], t["x"]) and r["flags"].tolist() == [0, 256]
    with pytest.raises(Exception, match="flux_e"):
        io.read_truth(tp, required=("x", "flux_e"))
    sp.write_text("{broken")
    with pytest.raises(FrameError, match="`path`"):
        io.read_sidecar(sp)


def test_tetra3_and_fits_conventions():
    xy = np.array([[0.0, 0.0], [10.25, 3.5]])
    yx = io.to_tetra3_centroids(xy)
    assert yx.tolist() == [[0.5, 0.5], [4.0, 10.75]]  # (y, x), first pixel centre at (0.5, 0.5)
    assert np.array_equal(io.from_tetra3_centroids(yx), xy)
    assert io.to_tetra3_centroids([1.0, 2.0]).shape == (1, 2)
    assert io.to_fits_pixels(xy)[0].tolist() == [1.0, 1.0]
    assert np.array_equal(io.from_fits_pixels(io.to_fits_pixels(xy)), xy)
    assert io.to_tetra3_centroids(np.zeros((0, 2))).shape == (0, 2)
    with pytest.raises(ShapeError, match="`xy`"):
        io.to_tetra3_centroids(np.zeros((3, 3)))
