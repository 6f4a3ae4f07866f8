"""The centroid estimator of the pipeline: built from a name and the settings the pipeline knows, and its LUT.

Which of the offered settings (``sigma_psf``, ``roi``, ``read_noise_e``,
``lut``) an estimator takes is decided by
:func:`startrack.registry.offer_settings`, the one rule for that.
"""

from __future__ import annotations

__all__ = ["make_estimator", "resolve_lut", "round_sigma"]

import numpy as np

from startrack.centroid import CENTROIDERS, get_centroider
from startrack.errors import ParameterError
from startrack.lut import load_lut
from startrack.registry import offer_settings

#: built estimators by (name, settings); building a model LUT is not free
_ESTIMATOR_CACHE: dict = {}
_ESTIMATOR_CACHE_SIZE = 32


def round_sigma(sigma):
    """A float sigma_psf, px: the geometric mean sqrt(sigma_x sigma_y) of a pair, a float as it is (None stays None)."""
    if isinstance(sigma, tuple):
        return float(np.sqrt(sigma[0] * sigma[1]))
    return sigma


def resolve_lut(lut, sigma_psf=None):
    """A LUT object as given, or loaded by :func:`startrack.lut.load_lut` from a file path or shipped name.

    For a LUT family (e.g. the shipped ``cog_roi3``) the member for `sigma_psf`
    (a float, px) is taken.
    """
    if lut is None or not isinstance(lut, (str, bytes)) and not hasattr(lut, "__fspath__"):
        return lut
    return load_lut(lut, sigma_psf=sigma_psf)


def _settings_key(name, settings):
    parts = []
    for k in sorted(settings):
        v = settings[k]
        if isinstance(v, (int, float, str, bool, type(None))):
            parts.append((k, v))
        elif isinstance(v, tuple) and all(isinstance(e, (int, float)) for e in v):  # e.g. (sigma_x, sigma_y)
            parts.append((k, v))
        else:
            parts.append((k, ("id", id(v))))
    return (name, tuple(parts))


def make_estimator(estimator, *, sigma_psf=None, roi=None, read_noise_e=None, lut=None, extra=None):
    """An estimator from a registered name or an estimator object, given only the settings it accepts.

    Parameters
    ----------
    estimator : str or callable
        A name in :data:`startrack.registry.CENTROIDERS`, or an estimator
        object (returned as it is when it has ``with_flags``) or callable
        (wrapped by :func:`startrack.registry.get_centroider`).
    sigma_psf : float or (float, float), optional
        PSF radius, px. A pair goes only to estimators whose factory has
        ``accepts_sigma_pair``; the others get its geometric mean.
    roi : int, optional
        ROI side.
    read_noise_e : float, optional
        Pixel noise, e- RMS.
    lut : Lut, optional
        For the estimators that take one.
    extra : dict, optional
        More settings, passed as they are (override the offered ones).

    Returns
    -------
    callable
        The estimator. Named ones are cached per settings (up to 32).

    Raises
    ------
    ParameterError
        Unknown name (the message lists the known ones), a `lut` for an
        estimator that takes none, or settings the estimator refuses.
    """
    if not isinstance(estimator, str):
        if callable(estimator) and hasattr(estimator, "with_flags"):
            return estimator
        return get_centroider(estimator)
    settings = offer_settings(estimator, {"sigma_psf": sigma_psf, "roi": roi, "read_noise_e": read_noise_e, "lut": lut})
    factory = CENTROIDERS[estimator]
    if isinstance(settings.get("sigma_psf"), tuple) and not getattr(factory, "accepts_sigma_pair", False):
        settings["sigma_psf"] = round_sigma(sigma_psf)  # estimators without an elliptical model get the geometric mean
    if lut is not None and "lut" not in settings:
        raise ParameterError(f"`lut` was given but estimator {estimator!r} takes no LUT")
    settings.update(extra or {})
    key = _settings_key(estimator, settings)
    est = _ESTIMATOR_CACHE.get(key)
    if est is None:
        est = get_centroider(estimator, **settings)
        if len(_ESTIMATOR_CACHE) >= _ESTIMATOR_CACHE_SIZE:
            _ESTIMATOR_CACHE.pop(next(iter(_ESTIMATOR_CACHE)))
        _ESTIMATOR_CACHE[key] = est
    return est
