"""Make the model LUTs shipped in startrack/calib/ (run from the repository root).

    python scripts/make_luts.py [--sigma-min 0.45 --sigma-max 1.5 --sigma-step 0.05] [--rois 3 5 7]

One LUT family file per ROI size, ``startrack/calib/cog_roi<k>.npz`` +
``.json``: the noise-free CoG S-curve f_lu(x0) (paper Eq. 24, 27) for a
PixelGaussian PSF at every sigma_psf of the grid, on the same 2001 nodes over
x0 in [-k/2, k/2] that :func:`startrack.lut.model_lut` uses, so a
shipped LUT equals the model LUT. 22 sigmas x 3 ROI sizes x 2001 float64
nodes: about 1 MB in all (a 0.01 step would be about 5 MB).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from startrack.lut import CALIB_DIR, LutFamily, model_lut
from startrack.psf import PixelGaussian


def make_family(estimator: str, roi: int, sigmas) -> LutFamily:
    luts = [model_lut(estimator, PixelGaussian(float(s)), roi) for s in sigmas]
    meta = {
        "name": f"{estimator}_roi{roi}",
        "method": "model",
        "psf_type": "PixelGaussian",
        "n_samples": int(luts[0].true.size),
        "settings": luts[0].settings,
        "made_by": "scripts/make_luts.py",
        "startrack_version": luts[0].meta.get("startrack_version"),
    }
    return LutFamily(luts[0].true, np.stack([lut.measured for lut in luts]), np.asarray(sigmas), estimator, roi, meta)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--estimator", default="cog")
    ap.add_argument("--rois", type=int, nargs="+", default=[3, 5, 7])
    ap.add_argument("--sigma-min", type=float, default=0.45)
    ap.add_argument("--sigma-max", type=float, default=1.5)
    ap.add_argument("--sigma-step", type=float, default=0.05)
    ap.add_argument("--out", type=Path, default=CALIB_DIR)
    args = ap.parse_args(argv)
    n = int(round((args.sigma_max - args.sigma_min) / args.sigma_step)) + 1
    sigmas = np.round(args.sigma_min + args.sigma_step * np.arange(n), 6)
    total = 0
    for k in args.rois:
        fam = make_family(args.estimator, k, sigmas)
        npz, js = fam.save(args.out / f"{args.estimator}_roi{k}")
        size = npz.stat().st_size + js.stat().st_size
        total += size
        print(f"{npz.name}: {len(sigmas)} sigmas {sigmas[0]:g}..{sigmas[-1]:g}, {fam.true.size} nodes, "
              f"{size / 1e3:.0f} kB")
    print(f"total {total / 1e6:.2f} MB in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
