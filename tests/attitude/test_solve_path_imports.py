"""A solve loads no heavy module it does not need: neither scipy.optimize nor scipy.stats (about 0.5 s at start-up)."""

from __future__ import annotations

import subprocess
import sys

CODE = """
import sys
import numpy as np
from startrack.attitude import identify, reference_stars
from startrack.attitude.matching import predict_stars
from startrack.camera import Camera
from startrack.sky.rotations import attitude_matrix
cam = Camera.from_fov(11.4, (768, 1024))
stars = reference_stars(mag_limit=6.5)
rows, xy = predict_stars(stars, attitude_matrix(172.37, 57.65, 303.4), cam)
xy = xy[np.argsort(stars.mag[rows])][:30]
res = identify(xy, (768, 1024), 11.4)
print(res.solved, 'scipy.optimize' in sys.modules, 'scipy.stats' in sys.modules)
"""


def test_identify_imports_neither_scipy_optimize_nor_scipy_stats():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["True", "False", "False"], out.stdout
