"""Maximum search (startrack.acquire.find_maxima) against scipy's maximum filter and hand-made frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from startrack.acquire import NATIVE_SEARCH_DTYPES, as_search_frame, find_maxima
from startrack.errors import ShapeError


def _brute_maxima(f, level, radius):
    """Reference: scipy's maximum filter (a different implementation from OpenCV's dilate)."""
    mx = ndimage.maximum_filter(f, size=2 * radius + 1, mode="nearest")
    ys, xs = np.nonzero((f >= mx) & (f > level))
    return set(zip(xs.tolist(), ys.tolist()))


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint16, np.int32])
@pytest.mark.parametrize("radius", [1, 2, 3])
def test_maxima_match_brute_force(dtype, radius):
    rng = np.random.default_rng(radius)
    f = rng.normal(0, 1, (120, 90))
    if np.issubdtype(dtype, np.integer):
        f = rng.permutation(np.arange(f.size)).reshape(f.shape) - 3000  # distinct values: no plateaus
    f = f.astype(dtype)
    level = np.quantile(f, 0.8)
    ref = _brute_maxima(f, level, radius)
    assert len(ref) > 20
    for method in ("gather", "dilate"):
        p = find_maxima(f, level, radius=radius, method=method)
        assert set(zip(p.x.tolist(), p.y.tolist())) == ref
        assert np.array_equal(p.value, f[p.y, p.x].astype(float))


def test_maxima_level_map_and_integer_threshold():
    f = np.zeros((20, 20), np.uint16)
    f[5, 5] = 10
    f[15, 15] = 11
    assert len(find_maxima(f, 10.0)) == 1  # strictly above
    assert len(find_maxima(f, 9.999)) == 2
    lvl = np.full(f.shape, 5.0)
    lvl[10:, 10:] = 20.0
    p = find_maxima(f, lvl)
    assert (p.x.tolist(), p.y.tolist()) == ([5], [5])
    assert len(find_maxima(f, np.inf)) == 0
    assert len(find_maxima(f, 70000.0)) == 0
    e = find_maxima(np.zeros((10, 10)), 1.0)
    assert e.x.shape == (0,) and e.x.dtype == np.int64 and len(e) == 0
    with pytest.raises(ShapeError, match="`level`"):
        find_maxima(f, np.zeros((3, 3)))


def test_plateaus_give_one_maximum_each():
    f = np.zeros((40, 40), np.uint16)
    f[10:15, 10:15] = 4095  # a saturated core: the centre pixel
    f[30, 30] = f[30, 31] = 500  # two equal pixels
    f[5, 30] = f[5, 32] = 300  # equal, 2 apart: within radius 2, merged
    f[20, 3] = f[20, 7] = 300  # 4 apart: two maxima
    p = find_maxima(f, 100.0, radius=2)
    got = sorted(zip(p.x.tolist(), p.y.tolist()))
    assert got == sorted([(12, 12), (30, 30), (30, 5), (3, 20), (7, 20)])
    # a ring-shaped plateau stays one group (connected through its members)
    g = np.zeros((30, 30))
    g[10, 10:20] = 5.0
    g[10:20, 10] = 5.0
    assert len(find_maxima(g, 1.0, radius=1)) == 1


def test_edge_margin_and_border_maxima():
    f = np.zeros((30, 30))
    f[0, 0] = f[29, 15] = f[15, 2] = f[15, 15] = 1.0
    assert len(find_maxima(f, 0.5)) == 4
    p = find_maxima(f, 0.5, edge_margin=3)
    assert (p.x.tolist(), p.y.tolist()) == ([15], [15])


def test_search_frame_dtypes_and_copies():
    """OpenCV's native dtypes are searched as they are (a view, or a copy on request); others through float32."""
    for dtype in NATIVE_SEARCH_DTYPES:
        f = np.arange(12, dtype=dtype).reshape(3, 4)
        assert as_search_frame(f) is f
        c = as_search_frame(f, copy=True)
        assert c is not f and c.dtype == dtype and np.array_equal(c, f)
    for dtype in (np.float64, np.int32, np.uint32):
        f = np.arange(12, dtype=dtype).reshape(3, 4)
        s = as_search_frame(f)
        assert s.dtype == np.float32 and np.array_equal(s, f.astype(np.float32))
