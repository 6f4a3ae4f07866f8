"""The registry of centroid estimators: names, factories, entry points.

The built-in estimators register themselves when :mod:`startrack.centroid` is
imported (which ``import startrack`` does); third parties add theirs with
:func:`register_centroider` or the ``startrack.centroiders`` entry-point group.
"""

from __future__ import annotations

__all__ = ["CENTROIDERS", "register_centroider", "get_centroider"]

import inspect
from importlib import metadata

import numpy as np

from startrack.errors import ParameterError, ShapeError

#: name -> factory. A factory is called with the estimator's settings as keywords
#: and returns a callable ``est(rois, mask=None) -> (n, 2)``.
CENTROIDERS: dict = {}

_ENTRY_POINTS_LOADED = False


def register_centroider(name: str, factory=None, *, overwrite: bool = False):
    """Register an estimator factory under `name` (usable as a decorator).

    Parameters
    ----------
    name : str
        Registry name, e.g. ``"cog_lut"``.
    factory : callable
        A class or function. ``factory(**settings)`` must return a callable
        keeping the estimator contract. A plain estimator function (taking
        ``rois`` first) may be registered directly; it then takes no settings.
    overwrite : bool
        Replace an existing registration instead of raising.
    """

    def deco(f):
        if name in CENTROIDERS and not overwrite and CENTROIDERS[name] is not f:
            raise ParameterError(f"`name` {name!r} is already registered; pass overwrite=True to replace it")
        CENTROIDERS[name] = f
        return f

    return deco if factory is None else deco(factory)


def _load_entry_points():
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    try:
        eps = metadata.entry_points(group="startrack.centroiders")
    except TypeError:  # pragma: no cover - Python < 3.10 API
        eps = metadata.entry_points().get("startrack.centroiders", [])
    for ep in eps:
        if ep.name not in CENTROIDERS:
            CENTROIDERS[ep.name] = ep.load()


def _is_plain_function(f) -> bool:
    """A registered plain estimator (function whose first parameter is `rois`)."""
    if not inspect.isfunction(f):
        return False
    params = list(inspect.signature(f).parameters)
    return bool(params) and params[0] == "rois"


class _Checked:
    """Wraps a user callable so that its output shape is checked."""

    def __init__(self, func):
        self.func = func
        try:
            self._takes_mask = "mask" in inspect.signature(func).parameters
        except (TypeError, ValueError):
            self._takes_mask = True

    def __call__(self, rois, mask=None):
        rois_arr = np.asarray(rois)
        if self._takes_mask:
            out = self.func(rois, mask=mask)
        elif mask is not None:
            raise ParameterError(f"estimator {self.func!r} takes no `mask`; pass mask=None or use a masking estimator")
        else:
            out = self.func(rois)
        out = np.asarray(out)
        n = rois_arr.shape[0] if rois_arr.ndim >= 1 else 0
        if out.shape != (n, 2):
            raise ShapeError(f"estimator {self.func!r} returned shape {out.shape}; expected ({n}, 2)")
        return out

    def __repr__(self):
        return f"checked({self.func!r})"


def get_centroider(name_or_callable, **settings):
    """Return a ready estimator from a registered name or a callable.

    Parameters
    ----------
    name_or_callable : str or callable
        A name in :data:`CENTROIDERS` (see ``sorted(CENTROIDERS)``), or any
        callable ``f(rois, mask=None) -> (n, 2)``; a callable's output shape
        is checked on each call.
    **settings
        Keyword settings of the named estimator (e.g. ``sigma_psf=0.6``).

    Raises
    ------
    ParameterError
        Unknown name (the message lists the known names), or settings given
        with a callable or with an estimator that takes none.
    """
    _load_entry_points()
    if callable(name_or_callable) and not isinstance(name_or_callable, str):
        if settings:
            raise ParameterError(f"settings {sorted(settings)} cannot be given with a callable estimator")
        return _Checked(name_or_callable)
    name = name_or_callable
    if name not in CENTROIDERS:
        raise ParameterError(f"unknown estimator {name!r}; known estimators: {', '.join(sorted(CENTROIDERS))}")
    factory = CENTROIDERS[name]
    if _is_plain_function(factory):
        if settings:
            raise ParameterError(f"estimator {name!r} takes no settings, got {sorted(settings)}")
        return factory
    try:
        return factory(**settings)
    except TypeError as exc:
        raise ParameterError(f"bad settings for estimator {name!r}: {exc}") from None
