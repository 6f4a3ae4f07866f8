"""Make the small synthetic frames in data/synthetic/ (frames, truth CSVs, JSON sidecars).

Usage::

    python scripts/make_synthetic.py [--out data/synthetic]

Every frame is 512 x 512, uint16 PNG, and can be rendered again from its
sidecar with ``startrack.render.rerender(startrack.io.read_sidecar(...))``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from startrack.camera import Camera
from startrack.detector import Detector
from startrack.psf import Airy, PixelGaussian
from startrack.rendering import render_field, render_sky_field, save_render

SHAPE = (512, 512)

#: (name, description, how to render)
FIELDS = [
    ("gauss_s060_n50", "50 random stars, PixelGaussian sigma 0.6 px, read noise 10 e-, background 50 e-, "
                       "offset 100 ADU",
     lambda: render_field(SHAPE, 50, PixelGaussian(0.6), Detector(SHAPE, read_noise_e=10.0, background_e=50.0,
                                                                 offset_adu=100.0), seed=1, min_separation=10.0)),
    ("gauss_s085_n100", "100 random stars, PixelGaussian sigma 0.85 px, read noise 10 e-, background 100 e-, "
                        "offset 100 ADU, fluxes 1e3-1e5 e-",
     lambda: render_field(SHAPE, 100, PixelGaussian(0.85), Detector(SHAPE, read_noise_e=10.0, background_e=100.0,
                                                                  offset_adu=100.0), seed=2, min_separation=10.0)),
    ("airy_f4_n50", "50 random stars, Airy PSF (0.55 um, f/4, 5 um pixels: scale 0.44 px), read noise 5 e-, "
                    "background 20 e-, 12-bit ADC, gain 4 e-/ADU, full well 15000 e-",
     lambda: render_field(SHAPE, 50, Airy(0.55, 4.0, 5.0),
                          Detector(SHAPE, read_noise_e=5.0, background_e=20.0, offset_adu=50.0, gain_e_per_adu=4.0,
                                   bit_depth=12, full_well_e=15000.0),
                          seed=3, flux_range_e=(1e3, 3e5), min_separation=12.0)),
    ("sky_alt40_fov8", "Yale BSC field at the published attitude of the tetra3 Alt40_Azi-45 frame (RA 172.369, "
                       "Dec 57.649, roll 303.422 deg), FOV 8 deg, PixelGaussian 0.6 px, 18.4 mm aperture, 0.2 s",
     lambda: render_sky_field(Camera.from_fov(8.0, SHAPE), (172.3689268775693, 57.64932646183326, 303.4219960334409),
                              PixelGaussian(0.6), Detector(SHAPE, read_noise_e=10.0, background_e=100.0,
                                                           offset_adu=100.0, exposure_s=0.2),
                              seed=4, aperture_mm=18.4, epoch=2019.57)),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "data" / "synthetic"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# Synthetic frames", "",
             "Made by `python scripts/make_synthetic.py`; each `NAME.png` (uint16, 512 x 512) has its truth",
             "`NAME.truth.csv` (x, y in px with (0, 0) the centre of the top-left pixel; flux_e; flags) and",
             "`NAME.json` (every render setting and the seed: `startrack.render.rerender` repeats it exactly).", "",
             "| frame | stars | content |", "|---|---|---|"]
    for name, desc, make in FIELDS:
        frame, truth, settings = make()
        save_render(out / f"{name}.png", frame, truth, settings)
        lines.append(f"| `{name}.png` | {len(truth)} | {desc} |")
        print(f"{name}: {len(truth)} stars, max {int(frame.max())} ADU")
    (out / "README.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
