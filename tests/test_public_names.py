"""Public names of the package stay what they are, whatever was touched first (fresh interpreters)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

ORDERS = [
    ("random_stars", "rerender", "render"),
    ("rerender", "random_stars", "render"),
    ("render", "random_stars", "rerender"),
    ("render_sky", "read_frame", "render"),
]


@pytest.mark.parametrize("order", ORDERS, ids=["-".join(o) for o in ORDERS])
def test_render_stays_a_function_after_touching_its_neighbours(order):
    code = textwrap.dedent(f"""
        import numpy as np
        import startrack
        for name in {list(order)!r}:
            getattr(startrack, name)
        stars = startrack.random_stars(3, (32, 32), (1e3, 2e3), rng=1, margin=6)
        det = startrack.Detector((32, 32))
        frame, truth = startrack.render(stars, startrack.PixelGaussian(0.7), det, rng=2)
        assert callable(startrack.render) and callable(startrack.random_stars) and callable(startrack.rerender)
        assert frame.shape == (32, 32) and frame.dtype == np.uint16 and len(truth) == 3
        assert abs(float(np.median(frame)) - det.offset_adu) < 2  # the default 100 ADU bias
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_no_lazy_name_is_a_submodule_after_import():
    code = textwrap.dedent("""
        import importlib, inspect, pkgutil
        import startrack
        for m in pkgutil.iter_modules(startrack.__path__):
            importlib.import_module("startrack." + m.name)
        bad = [n for n in startrack._LAZY if inspect.ismodule(getattr(startrack, n))]
        assert not bad, bad
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
