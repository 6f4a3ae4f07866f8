"""Time quadrature for a star that moves during the exposure: the nodes and weights of a smeared spot.

A star whose image moves uniformly by (dx, dy) px during the exposure
deposits, per pixel, the time average of the static pixel-integrated PSF
along its path:

    I_ij = Np * integral_{-1/2}^{1/2} P_ij(x0 + u dx, y0 + u dy) du,

with (x0, y0) the position at mid-exposure. The integrand is as smooth as
the PSF (for the pixel-integrated Gaussian, a scale of about
sqrt(sigma^2 + 1/12) px), so a composite Gauss-Legendre rule with panels no
longer than that scale reaches any accuracy a renderer or a model fit needs
with a few nodes per pixel of streak. :func:`smear_nodes` gives that rule;
the renderer, the streak model fits and the smeared Cramer-Rao bound all
use it, so that they see the same spot.
"""

from __future__ import annotations

__all__ = ["smear_nodes", "DEFAULT_PANEL_PX", "DEFAULT_ORDER"]

import math

import numpy as np

from startrack._validate import as_real
from startrack.errors import ParameterError

#: longest streak segment covered by one Gauss-Legendre panel, px (about the width of a sigma 0.6 px spot)
DEFAULT_PANEL_PX = 0.5
#: Gauss-Legendre points per panel
DEFAULT_ORDER = 5

_GL_CACHE: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _gauss_legendre(order: int):
    if order not in _GL_CACHE:
        x, w = np.polynomial.legendre.leggauss(order)
        _GL_CACHE[order] = (x, w)
    return _GL_CACHE[order]


def smear_nodes(length_px, *, panel_px: float = DEFAULT_PANEL_PX, order: int = DEFAULT_ORDER):
    """Composite Gauss-Legendre nodes u in [-1/2, 1/2] and weights (summing to 1) for a streak.

    Parameters
    ----------
    length_px : float
        Length of the streak, px (the image motion during the exposure,
        ``hypot(dx, dy)``); 0 gives the single node u = 0 of a static spot.
    panel_px : float
        Longest segment of the streak one panel covers, px. With the default
        0.5 px and 5 points per panel the smeared pixel-integrated Gaussian
        of sigma >= 0.5 px is integrated to better than 1e-6 relative per
        pixel of its peak.
    order : int
        Gauss-Legendre points per panel, >= 1.

    Returns
    -------
    u : ndarray (m,)
        Fractions of the exposure, measured from mid-exposure, in
        (-1/2, 1/2); the position at node k is (x0 + u_k dx, y0 + u_k dy).
    w : ndarray (m,)
        Weights, positive, summing to 1.

    Examples
    --------
    >>> u, w = smear_nodes(0.0)
    >>> u.tolist(), w.tolist()
    ([0.0], [1.0])
    >>> u, w = smear_nodes(10.0)
    >>> len(u), round(float(w.sum()), 12), round(float((w * u**2).sum()), 12)  # variance of uniform: 1/12
    (100, 1.0, 0.083333333333)
    """
    length = as_real("length_px", length_px)
    if not math.isfinite(length) or length < 0:
        raise ParameterError(f"`length_px` must be a finite streak length >= 0 px, got {length_px!r}")
    panel = as_real("panel_px", panel_px)
    if not (math.isfinite(panel) and panel > 0):
        raise ParameterError(f"`panel_px` must be a finite length > 0 px, got {panel_px!r}")
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ParameterError(f"`order` must be an integer >= 1, got {order!r}")
    if length == 0.0:
        return np.zeros(1), np.ones(1)
    n_panels = max(1, math.ceil(length / panel))
    x, w = _gauss_legendre(int(order))
    edges = np.linspace(-0.5, 0.5, n_panels + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    u = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    wt = (half[:, None] * w[None, :]).ravel()
    return u, wt
