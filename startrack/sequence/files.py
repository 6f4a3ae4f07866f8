"""Sequences on disk: rendering a catalogue sequence along a trajectory, and reading frames in time order.

A rendered sequence directory holds::

    frame_0000.png, frame_0000.truth.csv, ...   one frame and its truth table per time step
    trajectory.csv                               frame, t_s, qw, qx, qy, qz, ra_deg, dec_deg, roll_deg,
                                                 wx_deg_s, wy_deg_s, wz_deg_s (true attitude at mid-exposure,
                                                 tetra3 roll, body rate on the camera axes)
    sequence.json                                the sidecar: frame names and times, camera, detector, PSF,
                                                 trajectory, exposure, seed (everything to render it again)

Attitude convention: ``v_cam = R(t) @ v_icrs``; ``q = [w, x, y, z]`` of R
(scalar first); see :mod:`startrack.motion.trajectory`.
"""

from __future__ import annotations

__all__ = ["render_sequence", "sequence_frames", "read_sequence", "read_trajectory", "Sequence", "SIDECAR",
           "TRAJECTORY", "TRAJECTORY_COLUMNS", "trajectory_table"]

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.io import FRAME_SUFFIXES, write_frame, write_truth
from startrack.motion import Trajectory, frame_exposures, frame_times
from startrack.psf import PixelGaussian
from startrack.rendering import render_sky
from startrack.sky import read_bsc5
from startrack.table import Table, atomic_write_text, to_jsonable

#: sidecar file name of a sequence directory
SIDECAR = "sequence.json"
#: true-trajectory table of a sequence directory
TRAJECTORY = "trajectory.csv"
TRAJECTORY_COLUMNS = ("frame", "t_s", "qw", "qx", "qy", "qz", "ra_deg", "dec_deg", "roll_deg",
                      "wx_deg_s", "wy_deg_s", "wz_deg_s")


def trajectory_table(trajectory: Trajectory, times_s) -> Table:
    """The true attitude and rate at `times_s` (s) as a :data:`TRAJECTORY_COLUMNS` table."""
    t = np.asarray(times_s, dtype=float)
    q = np.roll(trajectory.at(t).as_quat().reshape(-1, 4), 1, axis=1)
    q = np.where(q[:, :1] < 0, -q, q)
    rdr = trajectory.radecroll(t)
    w = trajectory.rate_deg_s(t)
    cols = {"frame": np.arange(len(t), dtype=np.int64), "t_s": t, "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2],
            "qz": q[:, 3], "ra_deg": rdr[:, 0], "dec_deg": rdr[:, 1], "roll_deg": rdr[:, 2],
            "wx_deg_s": w[:, 0], "wy_deg_s": w[:, 1], "wz_deg_s": w[:, 2]}
    return Table(cols)


def sequence_frames(trajectory: Trajectory, *, n_frames: int, fps: float, camera, detector, psf, seed: int = 0,
                    aperture_mm: float = 20.0, mag_limit=None, blank_frames=(), smear: bool = True):
    """Render the frames of a BSC5 sequence one at a time: yields (mid-exposure time s, frame, truth).

    Frame k starts at k / fps and lasts ``detector.exposure_s``; its noise
    comes from ``SeedSequence(seed).spawn(n_frames)[k]`` (the same frames
    whatever is done with them). See :func:`render_sequence` for the rest.
    """
    n = int(n_frames)
    if n < 1:
        raise ParameterError(f"`n_frames` must be >= 1, got {n_frames!r}")
    exposures = frame_exposures(n, fps, detector.exposure_s)
    cat = read_bsc5()
    none = cat[np.zeros(len(cat), dtype=bool)]
    blank = {int(b) for b in blank_frames}
    rngs = np.random.SeedSequence(int(seed)).spawn(n)
    for k, ex in enumerate(exposures):
        c = none if k in blank else cat
        motion = dict(trajectory=trajectory, exposure=ex) if smear else {}
        frame, truth = render_sky(c, camera, None if smear else trajectory.at(ex.mid_s).as_matrix(), psf, detector,
                                  aperture_mm=aperture_mm, mag_limit=mag_limit, rng=np.random.default_rng(rngs[k]),
                                  **motion)
        yield float(ex.mid_s), frame, truth


#: bytes of a truth CSV per frame, at most (a few hundred catalogue stars of about 150 characters)
_TRUTH_BYTES = 64 * 1024


def _check_disk(out_dir, n_frames: int, shape, bit_depth) -> None:
    """ParameterError, before any work, when `n_frames` uncompressed frames would not fit on the output's disk."""
    bytes_per_pixel = 1 if int(bit_depth) <= 8 else 2
    need = n_frames * (shape[0] * shape[1] * bytes_per_pixel + _TRUTH_BYTES)
    probe = Path(out_dir).resolve()
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if need > free:
        raise ParameterError(
            f"`n_frames`={n_frames} frames of {shape[0]}x{shape[1]} px would need up to {need / 1e9:.3g} GB in "
            f"{str(out_dir)!r}, but its disk has {free / 1e9:.3g} GB free; render fewer or smaller frames")


def render_sequence(out_dir, trajectory: Trajectory, *, n_frames: int, fps: float, exposure_s: float,
                    fov_deg: float, shape=(768, 1024), seed: int = 0, sigma_psf: float = 0.7,
                    read_noise_e: float = 10.0, background_e: float = 0.0, aperture_mm: float = 20.0,
                    bit_depth: int = 12, mag_limit=None, suffix: str = ".png", blank_frames=(), smear: bool = True):
    """Render a catalogue (BSC5) sequence along `trajectory` and write it to `out_dir`.

    Parameters
    ----------
    out_dir : path
        Directory to write (created; files in it with the same names are replaced).
    trajectory : startrack.motion.Trajectory
        The attitude against time.
    n_frames : int
        Number of frames (>= 1).
    fps : float
        Frame rate, frames/s; frame k starts at k / fps.
    exposure_s : float
        Exposure length, s, at most 1 / fps; each frame shows the sky at
        its mid-exposure time (the time in ``trajectory.csv``).
    fov_deg : float
        Horizontal field of view of the pinhole camera, degrees.
    shape : (int, int)
        Frame (H, W), px.
    seed : int
        Noise seed: frame k uses ``SeedSequence(seed).spawn(n_frames)[k]``.
    sigma_psf, read_noise_e, background_e, aperture_mm, bit_depth :
        PSF radius (px), read noise (e- RMS), background (e-/px/exposure),
        entrance pupil (mm), ADC bits (frames saturate at 2^bits - 1 ADU).
    mag_limit : float, optional
        Faintest magnitude rendered (default all of the BSC5).
    suffix : str
        Frame file type (``.png``, ``.tif``, ``.fits``).
    blank_frames : iterable of int
        Frames rendered without stars (a sensor blinded by the Sun: background and noise only).
    smear : bool
        Integrate each star's image along its path during the exposure
        (:func:`startrack.rendering.render_sky` with the trajectory; the
        truth tables then hold the mid-exposure positions and the streak
        vectors ``dx``, ``dy``); False renders the static spots of the
        mid-exposure attitude. Default True.

    Returns
    -------
    dict
        The sidecar written to ``out_dir / sequence.json``.

    """
    if suffix not in FRAME_SUFFIXES:
        raise ParameterError(f"`suffix` must be one of {', '.join(FRAME_SUFFIXES)}, got {suffix!r}")
    if int(n_frames) < 1:
        raise ParameterError(f"`n_frames` must be >= 1, got {n_frames!r}")
    frame_exposures(1, fps, exposure_s)  # checks the timing before anything is written
    shape = tuple(int(v) for v in shape)
    _check_disk(out_dir, int(n_frames), shape, bit_depth)
    cam = Camera.from_fov(fov_deg, shape)
    det = Detector(shape, read_noise_e=read_noise_e, exposure_s=exposure_s, background_e=background_e,
                   bit_depth=bit_depth)
    psf = PixelGaussian(sigma_psf)
    blank = sorted({int(b) for b in blank_frames})
    frames = sequence_frames(trajectory, n_frames=n_frames, fps=fps, camera=cam, detector=det, psf=psf, seed=seed,
                             aperture_mm=aperture_mm, mag_limit=mag_limit, blank_frames=blank, smear=smear)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names, mids = [], []
    for k, (t_mid, frame, truth) in enumerate(frames):
        name = f"frame_{k:04d}{suffix}"
        write_frame(out / name, frame)
        write_truth(out / f"frame_{k:04d}.truth.csv", truth)
        names.append(name)
        mids.append(t_mid)
    exposure = frame_exposures(1, fps, exposure_s)[0]
    traj = trajectory_table(trajectory, mids)
    atomic_write_text(out / TRAJECTORY, traj.to_csv())
    side = {
        "kind": "sky_sequence",
        "frames": names,
        "t_s": [float(t) for t in mids],
        "time_reference": "mid-exposure",
        "fps": float(fps),
        "exposure": exposure.describe(),
        "trajectory": trajectory.describe(),
        "camera": cam.describe(),
        "fov_deg": float(fov_deg),
        "shape": list(shape),
        "detector": det.describe(),
        "saturation_adu": float(det.saturation_adu),
        "psf": {"kind": "gauss", "sigma_psf": float(sigma_psf)},
        "aperture_mm": float(aperture_mm),
        "mag_limit": None if mag_limit is None else float(mag_limit),
        "blank_frames": blank,
        "seed": int(seed),
        "smear": bool(smear),
    }
    atomic_write_text(out / SIDECAR, json.dumps(to_jsonable(side), indent=1))
    return side


@dataclasses.dataclass
class Sequence:
    """Frames in time order (read one at a time), their times and what the directory says about them.

    Attributes
    ----------
    paths : list of Path
        Frame files in time order (a listed file may be missing: reading it fails for that frame only).
    t_s : ndarray (n,)
        Frame times, s (as given: :class:`startrack.sequence.Tracker` reports non-increasing ones).
    sidecar : dict
        ``sequence.json`` when there is one, else {}.
    truth : Table or None
        ``trajectory.csv`` when there is one.
    """

    paths: list
    t_s: np.ndarray
    sidecar: dict
    truth: Table | None

    def __len__(self) -> int:
        return len(self.paths)


def read_trajectory(path) -> Table:
    """A ``trajectory.csv`` as a Table (the :data:`TRAJECTORY_COLUMNS` required)."""
    t = Table.from_csv(path)
    missing = [c for c in TRAJECTORY_COLUMNS if c not in t]
    if missing:
        raise ParameterError(f"{str(path)!r} is not a trajectory table: it lacks columns {missing}")
    return t


def read_sequence(source, *, fps=None) -> Sequence:
    """Frames of a sequence in time order: a directory, or a list of frame files.

    Parameters
    ----------
    source : path or list of paths
        A directory (with ``sequence.json``: its frames and times; without:
        every frame file in it, sorted by name) or frame files in time order.
    fps : float, optional
        Frame rate, frames/s: frame k is at k / fps. Required when there is
        no sidecar; with one, it overrides the sidecar's times.

    Returns
    -------
    Sequence

    Raises
    ------
    ParameterError
        No frames, no times (no sidecar and no `fps`), a bad `fps`, or a
        sidecar whose frame and time lists differ in length.
    """
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ParameterError(f"`fps` must be a finite number > 0, got {fps!r}")
    side, truth = {}, None
    if isinstance(source, (str, Path)) and Path(source).is_dir():
        d = Path(source)
        if (d / SIDECAR).is_file():
            try:
                side = json.loads((d / SIDECAR).read_text())
                if not isinstance(side, dict):
                    raise ValueError("not a JSON object")
            except (ValueError, UnicodeDecodeError) as exc:
                raise ParameterError(f"{str(d / SIDECAR)!r} is not a sequence sidecar (JSON object): {exc}") from None
            paths = [d / n for n in side.get("frames", [])]
            times = side.get("t_s")
            if times is not None and len(times) != len(paths):
                raise ParameterError(f"{str(d / SIDECAR)!r} lists {len(paths)} frames but {len(times)} times")
        else:
            paths = sorted(p for p in d.iterdir() if p.suffix.lower() in FRAME_SUFFIXES)
            times = None
        if (d / TRAJECTORY).is_file():
            truth = read_trajectory(d / TRAJECTORY)
    elif isinstance(source, (str, Path)) and not Path(source).exists():
        raise ParameterError(f"no such sequence folder or frame file: {str(source)!r}")
    else:
        items = [source] if isinstance(source, (str, Path)) else list(source)
        paths = [Path(p) for p in items]
        times = None
    if not paths:
        raise ParameterError(f"no frames in {str(source)!r} (frame files: {', '.join(FRAME_SUFFIXES)})")
    if fps is not None:
        times = frame_times(len(paths), fps)
    if times is None:
        raise ParameterError("the frames have no times: give `fps` (frames/s), or a directory with "
                             f"{SIDECAR}")
    return Sequence(paths, np.asarray(times, dtype=float), side, truth)
