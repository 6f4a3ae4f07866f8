"""The PSF radius that minimises the normalised Cramer-Rao bound crlb / sigma_psf (paper Table 2 header).

Conventions and units as in :mod:`startrack.theory`.
"""

from __future__ import annotations

__all__ = ["Optimum", "optimum_sigma"]

from dataclasses import dataclass

import numpy as np

from startrack._validate import check_positive
from startrack.errors import ParameterError
from startrack.theory._common import as_noise
from startrack.theory.fisher import crlb


@dataclass(frozen=True)
class Optimum:
    """Result of :func:`optimum_sigma`.

    Attributes
    ----------
    sigma_psf : float
        PSF radius (px) minimising crlb / sigma_psf.
    crlb_px : float
        The bound there, px.
    crlb_normalised : float
        crlb / sigma_psf there (dimensionless; the paper's sigma_n,x in the CR limit).
    """

    sigma_psf: float
    crlb_px: float
    crlb_normalised: float

    def as_dict(self) -> dict:
        """The three fields as a plain dict."""
        return {"sigma_psf": self.sigma_psf, "crlb_px": self.crlb_px, "crlb_normalised": self.crlb_normalised}


def optimum_sigma(
    n_photons,
    read_noise_e,
    *,
    likelihood: str = "gaussian_approx",
    average: bool = True,
    bounds=(0.2, 2.5),
    xtol: float = 1e-4,
):
    """PSF radius minimising the normalised bound crlb/sigma_psf (Table 2 header).

    Parameters
    ----------
    n_photons : float
        Total photoelectrons (e-), > 0.
    read_noise_e : float
        Pixel noise (e-), >= 0.
    likelihood, average
        As for :func:`crlb`.
    bounds : (float, float)
        Search interval for sigma_psf (px).
    xtol : float
        Tolerance on sigma_psf (px).

    Returns
    -------
    Optimum
        sigma_psf, crlb_px and crlb_normalised at the minimum. A coarse scan of
        the interval (vectorised) brackets the global minimum, then bounded
        Brent refines it.

    Examples
    --------
    >>> opt = optimum_sigma(1e3, 10.0)
    >>> round(opt.crlb_normalised, 3), round(opt.sigma_psf, 2)
    (0.055, 0.49)
    """
    from scipy.optimize import minimize_scalar

    for name, v in (("n_photons", n_photons), ("read_noise_e", read_noise_e)):
        if np.ndim(v) != 0:
            raise ParameterError(f"`{name}` must be a single number, got shape {np.shape(v)}")
    check_positive("n_photons", n_photons)
    as_noise(read_noise_e)
    lo, hi = float(bounds[0]), float(bounds[1])
    check_positive("bounds", [lo, hi])
    if not hi > lo:
        raise ParameterError(f"`bounds` must be (low, high) with low < high, got {bounds!r}")

    def norm(sg):
        return np.asarray(crlb(n_photons, sg, read_noise_e, average=average, likelihood=likelihood)) / sg

    grid = np.linspace(lo, hi, 24)
    vals = norm(grid)
    k = int(np.argmin(vals))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    res = minimize_scalar(lambda v: float(norm(v)), bounds=(a, b), method="bounded", options={"xatol": xtol})
    sg = float(res.x)
    val = float(res.fun)
    return Optimum(sg, val * sg, val)
