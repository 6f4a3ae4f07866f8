"""Frame files: 8/16-bit PNG and TIFF (OpenCV), FITS (astropy), colour to grey."""

from __future__ import annotations

__all__ = ['read_frame', 'write_frame', 'to_grey', 'FRAME_SUFFIXES']

import io as _io
import os
from pathlib import Path

import numpy as np

from startrack._validate import check_choice
from startrack.errors import FrameError, ParameterError, ShapeError
from startrack.table import atomic_write_bytes

#: file suffixes :func:`read_frame` and :func:`write_frame` know
FRAME_SUFFIXES = (".png", ".tif", ".tiff", ".fits", ".fit", ".fts")
_FITS = (".fits", ".fit", ".fts")

#: ITU-R BT.601 luma weights of (R, G, B)
_LUMA = np.array([0.299, 0.587, 0.114])


def to_grey(image, rule: str = "mean") -> np.ndarray:
    """A 2-D frame from a 2-D, (H, W, 1), RGB or RGBA image (channels last, R first).

    Parameters
    ----------
    image : ndarray
        (H, W), (H, W, 1), (H, W, 3) RGB or (H, W, 4) RGBA.
    rule : {'mean', 'luminance'}
        ``'mean'`` (default): the unweighted mean of R, G and B, which keeps
        the photon count of a colour sensor proportional to the light
        whatever the star's colour; ``'luminance'``: ITU-R BT.601 luma
        0.299 R + 0.587 G + 0.114 B. Alpha is ignored.

    Returns
    -------
    ndarray
        2-D frames are returned unchanged (same dtype, not copied); colour
        frames become float64.

    Raises
    ------
    FrameError
        Any other shape.
    """
    check_choice("rule", rule, ("mean", "luminance"))
    a = np.asarray(image)
    if a.ndim == 2:
        return a
    if a.ndim == 3 and a.shape[2] == 1:
        return a[:, :, 0]
    if a.ndim == 3 and a.shape[2] in (3, 4):
        rgb = a[:, :, :3].astype(float)
        if rule == "mean":
            return rgb.mean(axis=2)
        return rgb @ _LUMA
    raise FrameError(
        f"`frame` must be 2-D, or an RGB/RGBA image (H, W, 3|4); got shape {a.shape}"
    )


def _as_path(path) -> Path:
    """`path` as a Path; ParameterError naming `path` unless it is a str or an os.PathLike."""
    if not isinstance(path, (str, os.PathLike)):
        raise ParameterError(f"`path` must be a file name (str or Path), got {path!r} ({type(path).__name__})")
    return Path(path)


def read_frame(path, *, colour: str = "mean") -> np.ndarray:
    """Read a frame file as a 2-D array.

    Parameters
    ----------
    path : str or Path
        PNG, TIFF (or anything OpenCV reads), or FITS (.fits/.fit/.fts, first
        HDU with 2-D data; needs astropy, the ``[fits]`` extra).
    colour : {'mean', 'luminance'}
        Rule for colour images, see :func:`to_grey`.

    Returns
    -------
    ndarray of shape (H, W)
        The stored values and dtype (uint8, uint16, float32 ...), unscaled
        (a 12-bit frame stored in 16-bit words stays as stored); colour
        images become float64 grey.

    Raises
    ------
    FrameError
        Missing, unreadable or corrupt file, or data that is not an image.
    ParameterError
        `path` is not a str or Path.
    """
    path = _as_path(path)
    if not path.is_file():
        raise FrameError(f"cannot read frame `path`={str(path)!r}: no such file")
    if path.suffix.lower() in _FITS:
        return to_grey(_read_fits(path), colour)
    import cv2

    try:
        buf = np.fromfile(path, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    except (OSError, cv2.error) as exc:
        raise FrameError(f"cannot read frame `path`={str(path)!r}: {exc}") from exc
    if img is None:
        raise FrameError(
            f"cannot read frame `path`={str(path)!r}: not an image OpenCV can decode (corrupt or unknown format)"
        )
    if img.ndim == 3 and img.shape[2] in (3, 4):
        # OpenCV gives BGR / BGRA: reorder to RGB(A)
        img = img[:, :, [2, 1, 0] + ([3] if img.shape[2] == 4 else [])]
    try:
        return to_grey(img, colour)
    except FrameError as exc:
        raise FrameError(f"frame {str(path)!r}: {exc}") from None


def _read_fits(path):
    try:
        from astropy.io import fits
    except ImportError as exc:  # pragma: no cover - astropy is in the test extra
        raise FrameError(f"reading FITS {str(path)!r} needs astropy: pip install 'startrack[fits]'") from exc
    import warnings

    try:
        raw = path.read_bytes()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # astropy's verification warnings on odd headers
            hdul = fits.open(_io.BytesIO(raw), memmap=False, lazy_load_hdus=False)
        with hdul:
            for hdu in hdul:
                if hdu.data is not None and hdu.data.ndim >= 2:
                    data = np.array(hdu.data)
                    break
            else:
                raise FrameError(f"FITS file {str(path)!r} has no image data")
    except FrameError:
        raise
    except Exception as exc:  # astropy raises OSError, ValueError, TypeError ... on corrupt files
        raise FrameError(f"cannot read FITS frame `path`={str(path)!r}: {exc}") from exc
    while data.ndim > 2 and data.shape[0] == 1:  # NAXIS3 = 1 (and higher axes of length 1): one plane
        data = data[0]
    if data.ndim == 3 and data.shape[0] in (3, 4):  # FITS colour cubes are planes first
        data = np.moveaxis(data, 0, -1)
    elif data.ndim != 2:
        raise FrameError(
            f"FITS file {str(path)!r} holds a {data.ndim}-D cube of shape {data.shape}, not a frame "
            "(2-D, or a colour cube of 3 or 4 planes)"
        )
    if data.dtype.kind not in "iuf":
        raise FrameError(f"FITS file {str(path)!r} holds data of dtype {data.dtype}, not real numbers")
    return data.astype(data.dtype.newbyteorder("="))


def write_frame(path, frame) -> Path:
    """Write a 2-D frame, atomically (temporary file in the same folder, then rename).

    Parameters
    ----------
    path : str or Path
        ``.png`` (uint8 or uint16), ``.tif``/``.tiff`` (uint8, uint16 or
        float32; float64 is stored as float32), ``.fits`` (any numeric dtype;
        needs astropy).
    frame : ndarray of shape (H, W)

    Returns
    -------
    Path
        The path written.

    Raises
    ------
    FrameError
        Unsupported suffix or dtype for that format (a bool, complex or
        object frame for any), or the encoder failed.
    ShapeError
        `frame` is not 2-D, or has no pixels.
    ParameterError
        `path` is not a str or Path.
    """
    path = _as_path(path)
    frame = np.asarray(frame)
    if frame.ndim != 2:
        raise ShapeError(f"`frame` must be 2-D (H, W), got shape {frame.shape}")
    if frame.size == 0:
        raise ShapeError(f"`frame` has no pixels (shape {frame.shape}); a frame file needs H, W >= 1")
    if frame.dtype.kind not in "iuf":
        raise FrameError(
            f"`frame` must hold real numbers (integer or float), got dtype {frame.dtype}"
            + ("; convert a 0/1 image with frame.astype(np.uint8)" if frame.dtype.kind == "b" else "")
        )
    suffix = path.suffix.lower()
    if suffix not in FRAME_SUFFIXES:
        raise FrameError(f"`path` {str(path)!r} has suffix {suffix!r}; supported: {list(FRAME_SUFFIXES)}")
    if suffix in _FITS:
        try:
            from astropy.io import fits
        except ImportError as exc:  # pragma: no cover
            raise FrameError("writing FITS needs astropy: pip install 'startrack[fits]'") from exc
        bio = _io.BytesIO()
        fits.PrimaryHDU(frame).writeto(bio)
        atomic_write_bytes(path, bio.getvalue())
        return path
    import cv2

    if suffix == ".png":
        if frame.dtype not in (np.uint8, np.uint16):
            raise FrameError(f"PNG frames must be uint8 or uint16, got `frame` dtype {frame.dtype}; use .tiff or .fits")
        data = frame
    else:
        if frame.dtype in (np.uint8, np.uint16, np.float32):
            data = frame
        elif np.issubdtype(frame.dtype, np.floating):
            data = frame.astype(np.float32)
        else:
            raise FrameError(f"TIFF frames must be uint8, uint16 or float, got `frame` dtype {frame.dtype}")
    ok, enc = cv2.imencode(suffix, np.ascontiguousarray(data))
    if not ok:  # pragma: no cover - OpenCV failure
        raise FrameError(f"OpenCV could not encode the frame as {suffix}")
    atomic_write_bytes(path, enc.tobytes())
    return path
