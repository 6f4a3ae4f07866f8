"""Reading LUT files, the LUTs shipped in ``startrack/calib/``, and finding the LUT for given settings.

The model LUTs shipped with the package are *LUT families*
(:class:`~startrack.lut.LutFamily`), one file pair per (estimator, ROI size)
holding a table per PSF sigma of a grid; :func:`find_lut` uses them when the
settings match and computes the model LUT otherwise.
"""

from __future__ import annotations

__all__ = ["CALIB_DIR", "shipped_luts", "load_lut", "load_lut_family", "find_lut", "clear_caches"]

import logging
import numbers
import os
from pathlib import Path

import numpy as np

from startrack.errors import CalibrationError, ParameterError
from startrack.lut.family import LutFamily
from startrack.lut.files import file_stem, pair_exists, read_pair
from startrack.lut.model import model_lut
from startrack.lut.table import Lut

log = logging.getLogger(__name__)

#: folder of the LUTs shipped with the package
CALIB_DIR = Path(__file__).resolve().parents[1] / "calib"

#: shipped families by name (None: no usable file), and LUTs found by find_lut, by settings
_FAMILY_CACHE: dict = {}
_LUT_CACHE: dict = {}


def shipped_luts() -> list:
    """Names of the LUT files shipped in ``startrack/calib/`` (load them with :func:`load_lut`)."""
    if not CALIB_DIR.is_dir():
        return []
    return sorted(p.stem for p in CALIB_DIR.glob("*.json") if p.with_suffix(".npz").exists())


def _resolve(path_or_name) -> Path:
    """The stem of a LUT file pair: `path_or_name` itself, else a shipped LUT of that name."""
    if not isinstance(path_or_name, (str, os.PathLike)) or isinstance(path_or_name, bytes):
        raise ParameterError(
            f"`path_or_name` must be a LUT file path or a shipped LUT name (str or Path), "
            f"got {type(path_or_name).__name__} {path_or_name!r}"
        )
    if not str(path_or_name).strip():
        raise ParameterError(
            f"`path_or_name` must be a LUT file path or a shipped LUT name, got the empty string; "
            f"shipped LUTs: {', '.join(shipped_luts()) or 'none'}"
        )
    for cand in (file_stem(path_or_name), CALIB_DIR / str(path_or_name)):
        if pair_exists(cand):
            return file_stem(cand)
    raise CalibrationError(
        f"`lut` {str(path_or_name)!r} is neither a LUT file (.npz + .json) nor a shipped LUT; "
        f"shipped LUTs: {', '.join(shipped_luts()) or 'none'}"
    )


def _family_from(header, arrays, stem) -> LutFamily:
    meta = dict(header.get("meta") or {})
    meta["version"] = header["version"]
    meta.setdefault("name", stem.name)
    try:
        return LutFamily(
            arrays["true"], arrays["measured"], arrays["sigma"], header.get("estimator"), header.get("roi"), meta
        )
    except (CalibrationError, ParameterError) as exc:
        raise CalibrationError(f"LUT family {str(stem)!r} is invalid: {exc}") from None


def load_lut(path_or_name, *, sigma_psf=None) -> Lut:
    """Read a LUT saved by :meth:`Lut.save`, or a shipped one by name.

    Parameters
    ----------
    path_or_name : str or Path
        A path to ``<name>.npz`` or ``<name>.json`` (or the common stem), or
        the name of a shipped LUT (see :func:`shipped_luts`).
    sigma_psf : float, optional
        For a LUT family (the shipped model LUTs ``cog_roi3`` ...): the PSF
        sigma of the member to return (on the family's grid).

    Returns
    -------
    Lut

    Raises
    ------
    ParameterError
        `path_or_name` is not a str or Path, or empty; `sigma_psf` is not a
        number.
    CalibrationError
        Missing, truncated or corrupt files, an unknown format version, a
        checksum mismatch (edited table or metadata), a table that is not
        finite and strictly increasing, or a family without `sigma_psf`.
    """
    if sigma_psf is not None and (isinstance(sigma_psf, (bool, np.bool_)) or not isinstance(sigma_psf, numbers.Real)):
        raise ParameterError(
            f"`sigma_psf` must be a number (the PSF sigma of a LUT family member, px), "
            f"got {type(sigma_psf).__name__} {sigma_psf!r}"
        )
    stem = _resolve(path_or_name)
    header, arrays = read_pair(stem)
    if header["kind"] == "family":
        fam = _family_from(header, arrays, stem)
        if sigma_psf is None:
            raise CalibrationError(
                f"{str(path_or_name)!r} is a LUT family over sigma_psf {fam.sigma[0]:g}..{fam.sigma[-1]:g}; "
                "pass `sigma_psf` to pick one"
            )
        return fam.lut(sigma_psf)
    meta = dict(header.get("meta") or {})
    meta["version"] = header["version"]
    meta["file"] = str(stem)
    try:
        return Lut(arrays["true"], arrays["measured"], header.get("estimator"), header.get("roi"), meta)
    except (CalibrationError, ParameterError) as exc:
        raise CalibrationError(f"LUT {str(stem)!r} is invalid: {exc}") from None


def load_lut_family(path_or_name) -> LutFamily:
    """Read a LUT family file (e.g. the shipped ``cog_roi3``); see :func:`load_lut`."""
    stem = _resolve(path_or_name)
    header, arrays = read_pair(stem)
    if header["kind"] != "family":
        raise CalibrationError(f"{str(path_or_name)!r} holds a single LUT, not a family; use load_lut")
    return _family_from(header, arrays, stem)


def _shipped_family(estimator: str, roi: int):
    name = f"{estimator}_roi{int(roi)}"
    if name in _FAMILY_CACHE:
        return _FAMILY_CACHE[name]
    fam = None
    if (CALIB_DIR / f"{name}.json").exists():
        try:
            fam = load_lut_family(CALIB_DIR / name)
        except CalibrationError as exc:  # a broken shipped file must not stop the model LUT
            log.warning("shipped LUT %s unusable, computing the model LUT instead: %s", name, exc)
    _FAMILY_CACHE[name] = fam
    return fam


def find_lut(estimator, psf, roi: int, **settings) -> Lut:
    """The LUT for `estimator`, `psf` and `roi`: a shipped one when it matches, else the model LUT.

    Parameters
    ----------
    estimator : str or callable
        A registered estimator name, or an estimator callable (as in
        :func:`~startrack.lut.model_lut`).
    psf : PSF
        The PSF (e.g. ``PixelGaussian(0.6)``).
    roi : int
        ROI size k.
    **settings
        Settings of a named estimator.

    Returns
    -------
    Lut

    Notes
    -----
    A shipped model LUT (``startrack/calib/<estimator>_roi<k>``) is used
    when the estimator is given by name and takes no settings, the PSF is a
    PixelGaussian and its sigma lies on the shipped grid (within 1e-9 px); it
    equals what :func:`~startrack.lut.model_lut` computes (same nodes), so the
    choice changes nothing but time. Results are cached per (estimator, PSF
    description, roi, settings); a callable that cannot be hashed is not
    cached.
    """
    desc = psf.describe()
    key = (estimator, repr(sorted(desc.items())), int(roi), repr(sorted(settings.items())))
    try:
        lut = _LUT_CACHE.get(key)
    except TypeError:  # an unhashable estimator callable
        key, lut = None, None
    if lut is None:
        if not settings and isinstance(estimator, str) and desc.get("type") == "PixelGaussian":
            fam = _shipped_family(estimator, roi)
            if fam is not None and fam.index(desc["sigma"]) is not None:
                lut = fam.lut(desc["sigma"])
        if lut is None:
            lut = model_lut(estimator, psf, roi, **settings)
        if key is not None:
            _LUT_CACHE[key] = lut
    return lut


def clear_caches():
    """Forget the shipped families read and the LUTs :func:`find_lut` found (e.g. after replacing shipped files)."""
    _FAMILY_CACHE.clear()
    _LUT_CACHE.clear()
