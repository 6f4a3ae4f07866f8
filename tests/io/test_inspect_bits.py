"""inspect_bits: the same answers as the greatest-common-divisor definition, at the cost of one pass over the data."""

from __future__ import annotations

import time

import numpy as np
import pytest

from startrack.errors import FrameError
from startrack.io.real import inspect_bits


def _reference(a):
    """The definition: the powers of two in the gcd of the values in (0, top); bits and level as documented."""
    top = int(np.iinfo(a.dtype).max)
    container = a.dtype.itemsize * 8
    v = a[(a > 0) & (a < top)].astype(np.int64)
    if v.size == 0:
        return container, 0, float(top)
    g = int(np.gcd.reduce(v))
    shift = 0
    while g % 2 == 0:
        g //= 2
        shift += 1
    vmax = int(a.max()) >> shift
    bits = container - shift
    if shift == 0 and a.dtype == np.uint16 and vmax < 4096:
        bits = 12 if vmax >= 1024 else (10 if vmax >= 256 else bits)
    return bits, shift, min(float(((1 << bits) - 1) << shift), float(top))


def _cases():
    rng = np.random.default_rng(1)
    out = []
    for dtype, container in ((np.uint16, 16), (np.uint8, 8)):
        top = (1 << container) - 1
        for depth in range(1, container + 1):
            for shifted in (True, False):
                shift = container - depth if shifted else 0
                codes = rng.integers(0, 1 << depth, (40, 30))
                a = (codes << shift).astype(dtype)
                out.append(a)
                b = a.copy()
                b[rng.random(b.shape) < 0.01] = top  # clipped pixels written as the container maximum
                out.append(b)
        out += [np.zeros((4, 5), dtype), np.full((4, 5), top, dtype), np.array([[0, top]], dtype),
                np.array([[1 << (container - 1)]], dtype), np.array([[6, 12, top]], dtype), np.zeros((0, 3), dtype),
                rng.integers(0, 256, (20, 20, 3)).astype(dtype) * 4]
    return out


def test_inspect_bits_agrees_with_the_gcd_definition():
    for a in _cases():
        assert inspect_bits(a) == _reference(a), (a.dtype, a.shape, a.ravel()[:8])


def test_inspect_bits_of_a_12_bit_frame_shifted_by_4_and_its_speed():
    rng = np.random.default_rng(0)
    a = (rng.poisson(200.0, (768, 1024)).astype(np.uint16) << 4)
    a[100:103, 200:203] = 65535
    assert inspect_bits(a) == (12, 4, 65520.0)
    ts = []
    for _ in range(5):
        t = time.perf_counter()
        inspect_bits(a)
        ts.append(time.perf_counter() - t)
    # one or two passes over 1.5 MB; the gcd of every value took 5-10 ms. Generous for a loaded machine.
    assert min(ts) < 3e-3


def test_inspect_bits_refuses_other_types():
    with pytest.raises(FrameError, match="uint8 or uint16"):
        inspect_bits(np.zeros((3, 3), np.int32))
