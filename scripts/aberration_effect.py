"""How large stellar aberration is on the four real tetra3 frames, and where the solve puts it.

For each frame in ../shared/data/real ("ESA/Gustav Pettersson CC BY-SA 3.0 IGO"; epoch 2019-07-29 from the
file names):

1. the Earth's barycentric velocity at the epoch (:func:`startrack.sky.aberration.earth_velocity_kms`) and
   the annual aberration it gives at the boresight, and its spread over the frame (corners);
2. the frame solved lost in space from the nominal 11.4 deg (CoG 5x5) without the correction (what tetra3 and
   astrometry.net report: the astrometric pointing) and with it (``aberration=True``: the camera's orientation);
3. how the two solutions differ: boresight separation, roll, focal length (the aberration's gradient over the
   field is nearly a change of scale, absorbed by the focal length), RMS residual; and that the sky position
   of a pixel (:meth:`SolveResult.pixel_to_radec`, catalogue positions either way) does not change.

Run::

    OPENBLAS_NUM_THREADS=1 python scripts/aberration_effect.py [--json aberration_effect.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from startrack.io import read_real_frame
from startrack.pipeline import solve_frame
from startrack.sky import angular_separation, radec_to_vectors
from startrack.sky.aberration import aberration_arcsec, earth_velocity_kms
from startrack.units import ARCSEC_PER_RAD

FRAMES = ["tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff", "tetra3_2019-07-29T204726_Alt60_Azi-45_Try1.tiff",
          "tetra3_2019-07-29T204726_Alt60_Azi45_Try1.tiff", "tetra3_2019-07-29T204726_Alt60_Azi135_Try1.tiff"]


def _sep_arcsec(a, b):
    return float(angular_separation(np.atleast_2d(a), np.atleast_2d(b))[0] * ARCSEC_PER_RAD)


def measure(path: Path) -> dict:
    f = read_real_frame(path)
    v = earth_velocity_kms(f.epoch)
    plain, _ = solve_frame(f.data, 11.4, epoch=f.epoch, saturation=f.saturation)
    fixed, _ = solve_frame(f.data, 11.4, epoch=f.epoch, saturation=f.saturation, aberration=True)
    if not (plain.solved and fixed.solved):
        return {"frame": path.name, "solved": False}
    h, w = f.data.shape
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    sky = plain.lens.pixels_to_vectors(corners) @ plain.rotation
    at_corners = aberration_arcsec(sky, v)
    ra1, dec1 = plain.pixel_to_radec(corners[:, 0], corners[:, 1])
    ra2, dec2 = fixed.pixel_to_radec(corners[:, 0], corners[:, 1])
    moved_px = angular_separation(radec_to_vectors(np.radians(ra1), np.radians(dec1)),
                                  radec_to_vectors(np.radians(ra2), np.radians(dec2))) * ARCSEC_PER_RAD
    return {
        "frame": path.name,
        "solved": True,
        "epoch": f.epoch,
        "earth_velocity_kms": float(np.linalg.norm(v)),
        "aberration_boresight_arcsec": float(aberration_arcsec(plain.rotation[2], v)[0]),
        "aberration_corner_spread_arcsec": float(at_corners.max() - at_corners.min()),
        "boresight_shift_arcsec": _sep_arcsec(plain.rotation[2], fixed.rotation[2]),
        "roll_change_arcsec": float(((fixed.roll_deg - plain.roll_deg + 180) % 360 - 180) * 3600.0),
        "focal_length_change_ppm": float((fixed.focal_length_px / plain.focal_length_px - 1.0) * 1e6),
        "rms_arcsec": [plain.rms_arcsec, fixed.rms_arcsec],
        "pixel_to_radec_change_arcsec_max": float(np.max(moved_px)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--real-dir", default=str(Path(__file__).resolve().parents[2] / "shared" / "data" / "real"),
                    help="folder of the tetra3 frames (default ../shared/data/real beside the repository)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the numbers as JSON")
    args = ap.parse_args(argv)
    rows = []
    for name in FRAMES:
        p = Path(args.real_dir) / name
        if not p.exists():
            print(f"{p} not found", file=sys.stderr)
            return 1
        rows.append(measure(p))
    print(f"{'frame':<24} {'|v| km/s':>8} {'aberr.':>7} {'spread':>7} {'moved':>7} {'roll':>7} {'f ppm':>7} "
          f"{'rms':>11} {'pix->sky':>8}")
    for r in rows:
        if not r["solved"]:
            print(f"{r['frame'][25:49]:<24} not solved")
            continue
        print(f"{r['frame'][25:49]:<24} {r['earth_velocity_kms']:8.3f} {r['aberration_boresight_arcsec']:7.2f} "
              f"{r['aberration_corner_spread_arcsec']:7.2f} {r['boresight_shift_arcsec']:7.2f} "
              f"{r['roll_change_arcsec']:7.2f} {r['focal_length_change_ppm']:7.1f} "
              f"{r['rms_arcsec'][0]:5.2f}/{r['rms_arcsec'][1]:5.2f} {r['pixel_to_radec_change_arcsec_max']:8.3f}")
    print("(arcsec unless stated: aberration at the boresight and its spread over the frame corners; boresight and "
          "roll change of the corrected solve; rms uncorrected/corrected; largest change of a corner's sky position)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
