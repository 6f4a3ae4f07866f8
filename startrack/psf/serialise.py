"""A PSF rebuilt from the JSON description its ``describe()`` returns (render sidecars store it)."""

from __future__ import annotations

__all__ = ["psf_from_dict"]

import numpy as np

from startrack.errors import ParameterError
from startrack.psf.airy import Airy
from startrack.psf.base import PSF
from startrack.psf.gaussian import PixelGaussian
from startrack.psf.image import ImagePSF


def psf_from_dict(d: dict) -> PSF:
    """A PSF from its ``describe()`` dict (PixelGaussian, Airy, or ImagePSF with its image).

    Parameters
    ----------
    d : dict
        ``{"type": "PixelGaussian" | "Airy" | "ImagePSF", parameters...}`` as
        written by :meth:`startrack.psf.PSF.describe`.

    Returns
    -------
    PSF
        An equal PSF.

    Raises
    ------
    ParameterError
        Not a dict, an unknown type, a missing parameter, or an ImagePSF
        description without its image (images over 10,000 samples are not
        stored).

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> psf_from_dict(PixelGaussian(0.7).describe())
    PixelGaussian(sigma=0.7)
    """
    if not isinstance(d, dict):
        raise ParameterError(f"`psf` description must be a dict with a 'type', got {type(d).__name__}")
    kind = d.get("type")
    needed = {"PixelGaussian": ("sigma",), "Airy": ("wavelength_um", "f_number", "pixel_pitch_um"),
              "ImagePSF": ("oversampling",)}.get(kind, ())
    missing = [k for k in needed if k not in d]
    if missing:
        raise ParameterError(f"`psf` {kind} description lacks {missing}; it has {sorted(d)}")
    if kind == "PixelGaussian":
        return PixelGaussian(d["sigma"])
    if kind == "Airy":
        return Airy(d["wavelength_um"], d["f_number"], d["pixel_pitch_um"], samples=d.get("samples"))
    if kind == "ImagePSF":
        if "image" not in d:
            raise ParameterError("`psf` ImagePSF description has no image (too large to store); pass the PSF")
        return ImagePSF(np.asarray(d["image"]), d["oversampling"], centre=d.get("centre"), total=d.get("total", 1.0))
    raise ParameterError(f"`psf` type must be one of ['Airy', 'ImagePSF', 'PixelGaussian'], got {kind!r}")
