"""What a built LUT records about how it was made: the estimator's name, the settings, when and by which startrack."""

from __future__ import annotations

__all__ = ["estimator_name", "settings_meta", "provenance"]

import datetime

from startrack._version import __version__
from startrack.errors import ParameterError
from startrack.lut.files import LUT_FORMAT_VERSION
from startrack.table import to_jsonable


def estimator_name(estimator) -> str:
    """The name a LUT records for `estimator`: a registry name as it is, else the callable's ``name`` or ``__name__``.

    Raises
    ------
    ParameterError
        A callable with neither attribute (or an empty one).
    """
    if isinstance(estimator, str):
        return estimator
    name = getattr(estimator, "name", None) or getattr(estimator, "__name__", None)
    if not name:
        raise ParameterError(f"`estimator` must be a registered name or a named callable, got {estimator!r}")
    return str(name)


def settings_meta(settings: dict) -> dict:
    """Creation settings as JSON-ready values, sorted by name."""
    return {k: to_jsonable(v) for k, v in sorted(settings.items())}


def provenance() -> dict:
    """``version`` (file format), ``created`` (UTC, ISO 8601, whole seconds) and ``startrack_version``."""
    created = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
    return {"version": LUT_FORMAT_VERSION, "created": created, "startrack_version": __version__}
