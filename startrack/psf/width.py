"""PSF width from star stamps: an axis-aligned pixel-integrated Gaussian fitted to each stamp."""

from __future__ import annotations

__all__ = ["fit_star"]

import numpy as np

from startrack.errors import ShapeError
from startrack.psf.gaussian import pixel_integrated_gaussian


def _model(p, k):
    amp, x0, y0, sx, sy, b = p
    c = np.arange(k) - k // 2
    return amp * np.outer(pixel_integrated_gaussian(c, y0, sy), pixel_integrated_gaussian(c, x0, sx)) + b


def fit_star(stamp, *, sigma0: float = 0.7):
    """Fit one stamp with A f(x; x0, sx) f(y; y0, sy) + b.

    Parameters
    ----------
    stamp : ndarray (k, k)
        Pixels around a star (any units), centred on its brightest pixel.
    sigma0 : float
        Starting width, px.

    Returns
    -------
    ndarray of shape (6,)
        (A, x0, y0, sigma_x, sigma_y, b): amplitude (total flux), centre
        offsets from the stamp centre (px), widths (px), background. NaN when
        the fit fails or leaves the stamp.
    """
    from scipy.optimize import least_squares

    s = np.asarray(stamp, dtype=float)
    if s.ndim != 2 or s.shape[0] != s.shape[1] or s.shape[0] % 2 == 0:
        raise ShapeError(f"`stamp` must be a square (k, k) array with k odd, got shape {s.shape}")
    k = s.shape[0]
    b0 = float(np.median(np.concatenate([s[0], s[-1], s[:, 0], s[:, -1]])))
    amp0 = float(max((s - b0).sum(), 1e-9))
    p0 = np.array([amp0, 0.0, 0.0, sigma0, sigma0, b0])
    lo = [0.0, -1.5, -1.5, 0.15, 0.15, -np.inf]
    hi = [np.inf, 1.5, 1.5, k / 2.0, k / 2.0, np.inf]
    try:
        sol = least_squares(lambda p: (_model(p, k) - s).ravel(), p0, bounds=(lo, hi), x_scale="jac")
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - degenerate stamps
        return np.full(6, np.nan)
    if not sol.success:
        return np.full(6, np.nan)
    p = sol.x
    # a width on its bound is no measurement
    if np.any(np.isclose(p[3:5], [lo[3], lo[4]])) or np.any(np.isclose(p[3:5], [hi[3], hi[4]])):
        return np.full(6, np.nan)
    return p
