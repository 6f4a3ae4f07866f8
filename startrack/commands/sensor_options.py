"""Command-line options of the real-sensor effects (:class:`startrack.sensor.Sensor`), shared by the commands.

``add_sensor_arguments(parser)`` adds the options; ``sensor_from_args(args)``
turns them into a Sensor (None when none was given, so a command without
them behaves exactly as before). Every option maps to the Sensor parameter of
the same name; bad values are reported by the Sensor as a ParameterError
naming that parameter.
"""

from __future__ import annotations

__all__ = ["add_sensor_arguments", "sensor_from_args", "SENSOR_OPTIONS"]

from startrack.commands.options import count
from startrack.errors import ParameterError
from startrack.sensor import VIGNETTING_MODELS, Sensor

#: argparse dest -> (flag, type, metavar, help); dest is the Sensor parameter of that name
SENSOR_OPTIONS = {
    "sensor_seed": ("--sensor-seed", count, "K", "seed of the sensor's fixed-pattern maps (default 0)"),
    "crosstalk": ("--crosstalk", float, "ALPHA", "inter-pixel crosstalk: charge fraction to each nearest neighbour"),
    "crosstalk_xy": ("--crosstalk-xy", float, ("AX", "AY"), "crosstalk per axis (alpha_x, alpha_y)"),
    "crosstalk_kernel": ("--crosstalk-kernel", float, "K", "explicit 3x3 crosstalk kernel, 9 numbers by rows "
                         "(must sum to 1 unless --allow-charge-loss)"),
    "intrapixel": ("--intrapixel", float, "DEPTH", "intra-pixel sensitivity loss at the pixel edge, 1 - DEPTH (2u)^2"),
    "diffusion_px": ("--diffusion", float, "PX", "charge-diffusion sigma, px"),
    "hot_pixels": ("--hot-pixels", float, "F", "fraction of hot pixels (e.g. 1e-4)"),
    "hot_dark_e_s": ("--hot-dark", float, "E_S", "median extra dark current of a hot pixel, e-/s (default 200)"),
    "hot_dark_sigma": ("--hot-dark-sigma", float, "S", "ln-sigma of the hot pixels' dark current (default 1)"),
    "telegraphic": ("--telegraphic", float, "F", "fraction of hot pixels that are random-telegraph (default 0.2)"),
    "telegraph_duty": ("--telegraph-duty", float, "P", "probability of a telegraph pixel's high state per frame "
                       "(default 0.5)"),
    "telegraph_low": ("--telegraph-low", float, "F", "telegraph low-state rate over the high-state rate (default 0.1)"),
    "dead_pixels": ("--dead-pixels", float, "F", "fraction of dead pixels"),
    "low_pixels": ("--low-pixels", float, "F", "fraction of low-response pixels"),
    "low_response": ("--low-response", float, "R", "response of low pixels and columns (default 0.5)"),
    "dead_columns": ("--dead-columns", count, "N", "number of dead columns"),
    "low_columns": ("--low-columns", count, "N", "number of low-response columns"),
    "dsnu_e_s": ("--dsnu", float, "E_S", "dark-signal non-uniformity: RMS of the dark current, e-/s"),
    "prnu": ("--prnu", float, "F", "photo-response non-uniformity, RMS (0.01 = 1%%)"),
    "vignetting": ("--vignetting", float, "V", "light lost at the frame corners (0.2 = 20%%)"),
    "vignetting_model": ("--vignetting-model", str, None, "vignetting model: poly (1 - V r^2) or cos4"),
    "stray_light_e": ("--stray-light", float, "E", "stray-light ramp, e-/pixel at the bright edge"),
    "stray_light_angle_deg": ("--stray-light-angle", float, "DEG", "direction the stray light comes from "
                              "(deg, 0 = +x, 90 = +y)"),
    "limb_glow_e": ("--limb-glow", float, "E", "Moon/Earth-limb glow, e-/pixel at the edge facing it"),
    "limb_angle_deg": ("--limb-angle", float, "DEG", "direction of the limb (deg)"),
    "limb_scale_px": ("--limb-scale", float, "PX", "fall-off length of the limb glow, px (default 200)"),
    "cosmic_rate": ("--cosmic-rate", float, "R", "cosmic-ray hits per cm^2 per s (LEO: about 1-10)"),
    "cosmic_depth_um": ("--cosmic-depth-um", float, "UM", "sensitive depth for the tracks, um (default 10)"),
    "cosmic_e_per_um": ("--cosmic-e-per-um", float, "E", "most probable hit charge per um of path (default 80)"),
    "cosmic_width_e_per_um": ("--cosmic-width-e-per-um", float, "E", "Moyal scale of the hit charge per um "
                              "(default 8)"),
    "sensor_pitch_um": ("--sensor-pitch-um", float, "UM", "pixel pitch for the hit rate and tracks, um "
                        "(default --pixel-pitch-um, else 5.5)"),
}


def add_sensor_arguments(parser) -> None:
    """Add the real-sensor options (:data:`SENSOR_OPTIONS`) as an argument group of `parser`."""
    g = parser.add_argument_group("sensor effects (default: an ideal sensor)")
    for dest, (flag, typ, metavar, text) in SENSOR_OPTIONS.items():
        kw = {"dest": dest, "default": None, "help": text}
        if dest == "vignetting_model":
            g.add_argument(flag, choices=list(VIGNETTING_MODELS), **kw)
            continue
        if dest == "crosstalk_kernel":
            kw["nargs"] = 9
        if isinstance(metavar, tuple):
            kw["nargs"] = len(metavar)
        g.add_argument(flag, type=typ, metavar=metavar, **kw)
    g.add_argument("--allow-charge-loss", action="store_true", default=False,
                   help="accept a crosstalk kernel that sums to less than 1")


def sensor_from_args(args):
    """The Sensor of the parsed options, or None when no sensor option was given.

    Raises
    ------
    ParameterError
        Both ``--crosstalk`` and ``--crosstalk-xy``; any value the Sensor refuses.
    """
    given = {d: getattr(args, d, None) for d in SENSOR_OPTIONS}
    given = {d: v for d, v in given.items() if v is not None}
    if not given and not getattr(args, "allow_charge_loss", False):
        return None
    if "crosstalk" in given and "crosstalk_xy" in given:
        raise ParameterError("give `--crosstalk` or `--crosstalk-xy`, not both")
    kw = {}
    for d, v in given.items():
        if d == "sensor_seed":
            kw["seed"] = v
        elif d == "crosstalk_xy":
            kw["crosstalk"] = tuple(v)
        elif d == "crosstalk_kernel":
            kw["crosstalk_kernel"] = [v[0:3], v[3:6], v[6:9]]
        elif d == "sensor_pitch_um":
            kw["pixel_pitch_um"] = v
        else:
            kw[d] = v
    if "pixel_pitch_um" not in kw and getattr(args, "pixel_pitch_um", None) is not None:
        kw["pixel_pitch_um"] = args.pixel_pitch_um
    kw["allow_charge_loss"] = bool(getattr(args, "allow_charge_loss", False))
    return Sensor(**kw)
