"""The interface every pixel-integrated PSF implements, and the check of stamp centres they share.

Every PSF is immutable and answers one question: what fraction of a star's
light falls into each pixel of a ``k x k`` stamp, for any sub-pixel centre,
for many centres at once. Pixels have length 1; pixel centres are at integer
coordinates; a stamp's centre pixel is index ``k // 2`` and the centre
``(x0, y0)`` is given as the offset from it, in pixels.
"""

from __future__ import annotations

__all__ = ["PSF", "stamp_centres", "positive_number"]

import numpy as np

from startrack._validate import check_finite
from startrack.errors import ParameterError


def positive_number(name: str, value, unit: str = "") -> float:
    """`value` as a float if it is one finite real number > 0; ParameterError naming `name` otherwise.

    A one-element array or list is taken as its element. Strings, pairs,
    longer arrays, None, NaN, inf and values <= 0 are refused; `unit` (e.g.
    ``"px"``) goes into the message.
    """
    try:
        arr = np.asarray(value)
        ok = arr.size == 1 and arr.dtype.kind in "biuf"
        x = float(arr.reshape(()).item()) if ok else float("nan")
    except (TypeError, ValueError):
        ok, x = False, float("nan")
    if not (ok and np.isfinite(x) and x > 0):
        what = f"a single finite number > 0{' (' + unit + ')' if unit else ''}"
        raise ParameterError(f"`{name}` must be {what}, got {value!r} ({type(value).__name__})")
    return x


def stamp_centres(x0, y0):
    """Star centres `x0`, `y0` (px) checked finite, broadcast together and flattened to two (n,) arrays."""
    x0 = np.atleast_1d(np.asarray(x0, dtype=float))
    y0 = np.atleast_1d(np.asarray(y0, dtype=float))
    check_finite("x0", x0)
    check_finite("y0", y0)
    x0, y0 = np.broadcast_arrays(x0, y0)
    return x0.ravel(), y0.ravel()


class PSF:
    """Interface of a pixel-integrated PSF.

    Subclasses implement :meth:`stamp` and :meth:`describe`; they are immutable.
    """

    def stamp(self, x0, y0, size: int) -> np.ndarray:
        """Fractions of the total flux per pixel of a ``size x size`` stamp.

        Parameters
        ----------
        x0, y0 : array_like of shape (n,)
            Star centres as offsets from the stamp's centre pixel, in pixels.
        size : int
            Odd stamp size k.

        Returns
        -------
        ndarray of shape (n, k, k)
            ``out[m, j, i]`` is the fraction of star m's light in the pixel at
            row j, column i (y, x index order of an image).
        """
        raise NotImplementedError

    def describe(self) -> dict:
        """JSON-serialisable description: ``{"type": ..., parameters...}``."""
        raise NotImplementedError

    def stamp_size(self, fraction: float = 1e-6) -> int:
        """Odd stamp size that leaves at most about `fraction` of the light outside."""
        raise NotImplementedError
