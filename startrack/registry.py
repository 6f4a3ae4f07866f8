"""The registry of centroid estimators: names, factories, entry points, accepted settings.

The built-in estimators register themselves when :mod:`startrack.centroid` is
imported (which ``import startrack`` does); third parties add theirs with
:func:`register_centroider` or the ``startrack.centroiders`` entry-point group.
A registered object is either a factory (a class or function taking the
estimator's settings as keywords and returning an estimator) or a plain
estimator function whose first parameter is ``rois`` (it takes no settings).
The estimator contract itself is described in :mod:`startrack.centroid.contract`.

:func:`accepted_settings` and :func:`offer_settings` are the one place that
decides which settings an estimator accepts.
"""

from __future__ import annotations

__all__ = ["CENTROIDERS", "register_centroider", "get_centroider", "accepted_settings", "offer_settings"]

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
    for ep in metadata.entry_points(group="startrack.centroiders"):
        if ep.name not in CENTROIDERS:
            CENTROIDERS[ep.name] = ep.load()


def _signature_parameters(f):
    """The parameters of `f`'s signature, or None where it cannot be read (some builtins)."""
    try:
        return inspect.signature(f).parameters
    except (TypeError, ValueError):
        return None


def _is_plain_function(f) -> bool:
    """A registered plain estimator: a function whose first parameter is `rois` (it takes no settings)."""
    if not inspect.isfunction(f):
        return False
    params = list(_signature_parameters(f) or ())
    return bool(params) and params[0] == "rois"


class _Checked:
    """Wraps a user callable so that its output shape is checked."""

    def __init__(self, func):
        self.func = func
        params = _signature_parameters(func)
        self._takes_mask = params is None or "mask" in params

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


def accepted_settings(name_or_factory):
    """The keyword settings an estimator accepts: ``(names, any_keyword)``.

    Parameters
    ----------
    name_or_factory : str or callable
        A registered name or a factory. A plain estimator function (first
        parameter ``rois``) takes no settings.

    Returns
    -------
    names : frozenset of str
        The keyword parameters of the factory (empty for a plain function or
        a factory whose signature cannot be read).
    any_keyword : bool
        True when the factory also takes ``**settings``.
    """
    _load_entry_points()
    factory = name_or_factory
    if isinstance(name_or_factory, str):
        if name_or_factory not in CENTROIDERS:
            get_centroider(name_or_factory)  # raises, listing the known names
        factory = CENTROIDERS[name_or_factory]
    params = _signature_parameters(factory)
    if params is None or next(iter(params), None) == "rois":  # unreadable, or a plain estimator
        return frozenset(), False
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    keywords = [n for n, p in params.items() if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return frozenset(keywords), var_kw


def offer_settings(name_or_factory, offered: dict) -> dict:
    """The subset of `offered` (setting -> value) that the estimator's factory accepts; None values are left out.

    This is how the pipeline and the studies tell an estimator the PSF width,
    ROI size and read noise they know, without passing settings it would refuse.
    """
    names, _ = accepted_settings(name_or_factory)
    return {k: v for k, v in offered.items() if k in names and v is not None}
