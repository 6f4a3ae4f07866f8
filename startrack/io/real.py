"""Reading real star-camera frames: bit depth, saturation level, channels and epoch.

A thin layer over :func:`startrack.io.read_frame` and :func:`startrack.io.to_grey`
for frames that come from a camera rather than from our renderer:

- 12-bit (or 10-, 14-bit) data stored left-shifted in 16-bit words, as the
  tetra3 TIFFs (every value below 65535 a multiple of 16): the shift and the
  true bit depth are found from the data (:func:`inspect_bits`), and the
  saturation level is the largest code, ``(2^bits - 1) << shift`` (65520 for
  12 bits shifted by 4), or 65535 where the camera writes that for clipped
  pixels: every pixel at or above the level counts as saturated;
- colour images: RGB, or RGBA with an opaque alpha channel (the
  OpenStarTracker PNG), become grey as the mean of R, G and B
  (:func:`startrack.io.to_grey`); any other channel count is an error;
- the observation epoch from an ISO date in the file name (tetra3 frames are
  named ``2019-07-29T204726_...``), for proper motion (:func:`epoch_from_name`).

Hot and saturated pixel flags, and the local background, are the
pipeline's job (:func:`startrack.pipeline.process_frame`); this module only
tells it the saturation level.
"""

from __future__ import annotations

__all__ = ["RealFrame", "read_real_frame", "check_real_frame", "inspect_bits", "epoch_from_name", "SUPPORTED_DTYPES"]

import dataclasses
import re
from datetime import datetime
from pathlib import Path

import numpy as np

from startrack.errors import FrameError
from startrack.io.frames import read_frame, to_grey

#: sample types a real frame may have
SUPPORTED_DTYPES = ("uint8", "uint16", "float32", "float64")


@dataclasses.dataclass(frozen=True)
class RealFrame:
    """A frame read from a camera file.

    Attributes
    ----------
    data : ndarray (H, W)
        The frame, as stored (uint8 / uint16 kept; colour becomes float64 grey).
    bit_depth : int or None
        Significant bits of the data (e.g. 12); None for float data.
    shift : int
        Left shift of the stored codes (4 for 12-bit data in 16-bit words).
    saturation : float or None
        Level (in stored units) at or above which a pixel is saturated; None
        for float data.
    n_saturated : int
        Pixels at or above `saturation`.
    channels : int
        Channels of the file (1, 3 or 4).
    epoch : float or None
        Decimal year of the observation from the file name, if it has a date.
    path : str
    """

    data: np.ndarray
    bit_depth: int | None
    shift: int
    saturation: float | None
    n_saturated: int
    channels: int
    epoch: float | None
    path: str

    def describe(self) -> dict:
        """Plain-type summary (no pixel data)."""
        return {
            "path": self.path,
            "shape": list(self.data.shape),
            "dtype": str(self.data.dtype),
            "bit_depth": self.bit_depth,
            "shift": self.shift,
            "saturation": self.saturation,
            "n_saturated": self.n_saturated,
            "channels": self.channels,
            "epoch": self.epoch,
        }


def inspect_bits(frame):
    """Significant bit depth, left shift and saturation level of integer data.

    Parameters
    ----------
    frame : ndarray of uint8 or uint16
        Stored codes.

    Returns
    -------
    bit_depth : int
        Bits that carry data: the container's bits minus `shift`, or fewer when
        no value reaches the top bits (e.g. 12-bit data in uint16 unshifted).
    shift : int
        The number of trailing zero bits common to every value below the
        container maximum (the maximum itself is how some cameras write
        clipped pixels, e.g. 65535 in the tetra3 TIFFs).
    saturation : float
        ``(2^bit_depth - 1) << shift``, capped at the container maximum.

    Raises
    ------
    FrameError
        Not uint8 / uint16 data.

    Examples
    --------
    >>> import numpy as np
    >>> inspect_bits(np.array([[16, 4080 * 16, 65535]], dtype=np.uint16))
    (12, 4, 65520.0)
    """
    a = np.asarray(frame)
    if a.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"`frame` must be uint8 or uint16 to inspect its bits, got dtype {a.dtype}")
    top = int(np.iinfo(a.dtype).max)
    container = a.dtype.itemsize * 8
    vmax = int(a.max()) if a.size else 0
    # the trailing zero bits common to every value in (0, top) (the power of two in their greatest common
    # divisor) are those of their bitwise OR, zeros adding no bit: one cheap pass over the data
    if vmax < top:
        bits_or = int(np.bitwise_or.reduce(a, axis=None)) if a.size else 0
    else:
        bits_or = int(np.bitwise_or.reduce(a, axis=None, where=a != top, initial=0))
    if bits_or == 0:
        return container, 0, float(top)
    shift = (bits_or & -bits_or).bit_length() - 1
    vmax >>= shift
    bits = container - shift
    # unshifted data that never reaches the container's top bits (e.g. 12-bit in uint16)
    if shift == 0 and a.dtype == np.uint16 and vmax < 4096:
        bits = 12 if vmax >= 1024 else (10 if vmax >= 256 else bits)
    sat = min(float(((1 << bits) - 1) << shift), float(top))
    return int(bits), int(shift), sat


_DATE = re.compile(r"(\d{4})-(\d{2})-(\d{2})(?:[T_ ](\d{2}):?(\d{2}):?(\d{2}))?")


def epoch_from_name(name) -> float | None:
    """Decimal year (Julian years from J2000, plus 2000) of the date in a file name, or None.

    Recognises ``YYYY-MM-DD`` optionally followed by ``THHMMSS`` or
    ``THH:MM:SS`` (UTC assumed).

    Examples
    --------
    >>> round(epoch_from_name("tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff"), 3)
    2019.574
    """
    m = _DATE.search(Path(str(name)).name)
    if not m:
        return None
    y, mo, d = (int(m.group(i)) for i in (1, 2, 3))
    hh, mm, ss = (int(m.group(i)) if m.group(i) else 0 for i in (4, 5, 6))
    try:
        t = datetime(y, mo, d, hh, mm, ss)
    except ValueError:
        return None
    j2000 = datetime(2000, 1, 1, 12, 0, 0)
    return 2000.0 + (t - j2000).total_seconds() / (365.25 * 86400.0)


def _read_raw(path: Path):
    """The stored image with its channels (OpenCV for PNG/TIFF, channels R first; io for FITS)."""
    if path.suffix.lower() in (".fits", ".fit", ".fts"):
        return read_frame(path), 1
    import cv2

    if not path.is_file():
        raise FrameError(f"cannot read frame `path`={str(path)!r}: no such file")
    try:
        img = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    except (OSError, cv2.error) as exc:
        raise FrameError(f"cannot read frame `path`={str(path)!r}: {exc}") from exc
    if img is None:
        raise FrameError(f"cannot read frame `path`={str(path)!r}: not an image OpenCV can decode")
    channels = 1 if img.ndim == 2 else img.shape[2]
    if img.ndim == 3 and channels in (3, 4):
        img = img[:, :, [2, 1, 0] + ([3] if channels == 4 else [])]  # BGR(A) -> RGB(A)
    return img, channels


def check_real_frame(img, channels: int = None, *, name: str = "frame"):
    """Validate dtype and channels of a raw image; return (grey 2-D frame, channels).

    Raises
    ------
    FrameError
        A sample type outside :data:`SUPPORTED_DTYPES` (e.g. int32, uint32),
        a channel count other than 1, 3 or 4, or an alpha channel that is not
        constant (a transparency mask, not a camera frame).
    """
    a = np.asarray(img)
    if channels is None:
        channels = 1 if a.ndim == 2 else (a.shape[2] if a.ndim == 3 else -1)
    if a.dtype.name not in SUPPORTED_DTYPES:
        raise FrameError(
            f"`{name}` has sample type {a.dtype} ({a.dtype.itemsize * 8}-bit); a real frame must be one of "
            f"{list(SUPPORTED_DTYPES)} (8- to 16-bit integer codes, or float)"
        )
    if a.ndim not in (2, 3) or (a.ndim == 3 and channels not in (1, 3, 4)):
        raise FrameError(
            f"`{name}` has shape {a.shape} ({channels} channels); expected one channel (H, W), RGB (H, W, 3) or "
            "RGBA (H, W, 4)"
        )
    if a.ndim == 3 and channels == 4:
        alpha = a[:, :, 3]
        if alpha.min() != alpha.max():
            raise FrameError(f"`{name}` is RGBA with a varying alpha channel (a mask?); expected an opaque image")
    grey = to_grey(a)
    if a.ndim == 3 and a.shape[2] == 1:
        channels = 1
    return grey, channels


def read_real_frame(path, *, saturation=None) -> RealFrame:
    """Read a camera frame and find its bit depth, saturation level and epoch.

    Parameters
    ----------
    path : str or Path
        PNG, TIFF or FITS file.
    saturation : float, optional
        Override the saturation level (stored units).

    Returns
    -------
    RealFrame
        ``data`` is uint8/uint16 as stored for one-channel integer frames,
        float64 grey for colour (mean of R, G, B; the saturation level is then
        the channels' level, since a star saturated in one channel is flagged
        by the pipeline's level on the grey mean only when all are: see Notes).

    Raises
    ------
    FrameError
        Unreadable file, unsupported sample type (bit depth) or channel count.

    Notes
    -----
    For colour frames the grey mean of a pixel saturated in only one channel
    stays below the level; such stars are rare in star-camera frames and are
    not flagged.
    """
    path = Path(path)
    img, channels = _read_raw(path)
    grey, channels = check_real_frame(img, channels, name=f"frame {path.name}")
    raw = np.asarray(img)
    if np.issubdtype(raw.dtype, np.integer):
        bits, shift, sat = inspect_bits(raw if raw.ndim == 2 else raw[:, :, :3])
    else:
        bits, shift, sat = None, 0, None
    if saturation is not None:
        sat = float(saturation)
    if sat is not None:
        n_sat = int(np.count_nonzero(grey >= sat))
    else:
        n_sat = 0
    return RealFrame(grey, bits, shift, sat, n_sat, int(channels), epoch_from_name(path), str(path))
