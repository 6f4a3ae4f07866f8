"""Calibration lookup tables (LUTs) that remove the systematic error of a centroid estimator.

A LUT tabulates f_lu(x0) = x0 + delta_tot(x0) (paper Eq. 27): the offset an
estimator measures (per axis) for a star whose true offset from the ROI
centre pixel is x0. Applying it inverts f_lu (Eq. 28) by linear
interpolation, with linear extrapolation beyond the table and no clipping
(``shared/paper/NOTES.md``). The 2-D Gaussian is separable, so one table
serves x and y.
"""

from __future__ import annotations

__all__ = ["Lut", "model_lut"]

from dataclasses import dataclass, field

import numpy as np

from .errors import CalibrationError, check_odd_roi

LUT_FORMAT_VERSION = 1


@dataclass(frozen=True)
class Lut:
    """A per-axis lookup table from measured to true offsets.

    Parameters
    ----------
    true : ndarray of shape (m,)
        True offsets x0 of the table nodes, in pixels, strictly increasing.
    measured : ndarray of shape (m,)
        What the estimator measures at those nodes, f_lu(x0), in pixels;
        strictly increasing (the table must be invertible).
    estimator : str
        Registry name of the estimator the table corrects (e.g. ``"cog"``).
    roi : int
        ROI size k the table was made for.
    meta : dict
        Everything else: ``psf`` (description), ``method`` ("model",
        "measured", "blind"), ``n_samples``, ``settings``...
    """

    true: np.ndarray
    measured: np.ndarray
    estimator: str
    roi: int
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.asarray(self.true, dtype=float)
        m = np.asarray(self.measured, dtype=float)
        if t.ndim != 1 or t.shape != m.shape or t.size < 2:
            raise CalibrationError(f"LUT `true` and `measured` must be 1-D of equal length >= 2, got {t.shape} and {m.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(m))):
            raise CalibrationError("LUT holds non-finite values")
        for name, a in (("true", t), ("measured", m)):
            d = np.diff(a)
            if not np.all(d > 0):
                i = int(np.argmin(d > 0))
                raise CalibrationError(
                    f"LUT `{name}` is not strictly increasing: node {i} ({a[i]:.6g}) to node {i + 1} ({a[i + 1]:.6g}); "
                    "the table is not invertible"
                )
        object.__setattr__(self, "true", t)
        object.__setattr__(self, "measured", m)
        object.__setattr__(self, "roi", check_odd_roi("roi", self.roi, minimum=3))

    @property
    def valid_range(self):
        """(min, max) of the measured offsets covered by the table, in pixels."""
        return float(self.measured[0]), float(self.measured[-1])

    def check_compatible(self, estimator: str, roi: int):
        """Raise CalibrationError unless this LUT was made for `estimator` and `roi`."""
        if estimator != self.estimator or int(roi) != self.roi:
            raise CalibrationError(
                f"LUT made for estimator {self.estimator!r}, ROI {self.roi} cannot be applied to "
                f"estimator {estimator!r}, ROI {roi}"
            )

    def invert(self, measured):
        """True offsets for measured offsets (any shape), per Eq. 28; NaN stays NaN."""
        z = np.asarray(measured, dtype=float)
        xm, xt = self.measured, self.true
        out = np.interp(z, xm, xt)
        lo = z < xm[0]
        hi = z > xm[-1]
        if lo.any():
            s = (xt[1] - xt[0]) / (xm[1] - xm[0])
            out = np.where(lo, xt[0] + (z - xm[0]) * s, out)
        if hi.any():
            s = (xt[-1] - xt[-2]) / (xm[-1] - xm[-2])
            out = np.where(hi, xt[-1] + (z - xm[-1]) * s, out)
        return out

    def apply(self, offsets):
        """Correct an (n, 2) array of measured (x, y) offsets; returns a new array.

        float32 input gives float32 output.
        """
        arr = np.asarray(offsets)
        out = self.invert(arr)
        return out.astype(np.float32) if arr.dtype == np.float32 else out

    def forward(self, true):
        """f_lu: the measured offset for a true offset (linear interpolation)."""
        return np.interp(np.asarray(true, dtype=float), self.true, self.measured)


def model_lut(estimator="cog", psf=None, roi: int = 3, *, n_nodes: int = 2001, **settings) -> Lut:
    """LUT from the model: the estimator on noise-free ROIs over a grid of phases.

    Parameters
    ----------
    estimator : str
        Registered estimator name (default ``"cog"``, the paper's Eq. 24).
    psf : PSF
        A pixel-integrated PSF (e.g. ``PixelGaussian(0.6)``).
    roi : int
        ROI size k (odd, >= 3).
    n_nodes : int
        Table nodes over x0 in [-k/2, k/2].
    **settings
        Settings passed to the estimator.

    Returns
    -------
    Lut
        Raises CalibrationError when the resulting table is not invertible
        (for the CoG and a Gaussian PSF, sigma_psf below about 0.425).
    """
    from .centroid import get_centroider

    roi = check_odd_roi("roi", roi, minimum=3)
    if psf is None:
        raise CalibrationError("`psf` is required to build a model LUT")
    x0 = np.linspace(-roi / 2, roi / 2, int(n_nodes))
    stamps = psf.stamp(x0, np.zeros_like(x0), roi)
    est = get_centroider(estimator, **settings)
    xm = np.asarray(est(stamps))[:, 0]
    meta = {
        "psf": psf.describe(),
        "method": "model",
        "n_samples": int(n_nodes),
        "settings": {k: (v if isinstance(v, (int, float, str, bool)) or v is None else repr(v)) for k, v in settings.items()},
        "version": LUT_FORMAT_VERSION,
    }
    if not np.all(np.isfinite(xm)):
        raise CalibrationError(f"estimator {estimator!r} returned NaN on noise-free ROIs; cannot build a model LUT")
    return Lut(x0, xm, estimator, roi, meta)


def find_lut(estimator: str, psf, roi: int, **settings) -> Lut:
    """The LUT for `estimator`, `psf` and `roi`: a shipped one when it matches, else the model LUT.

    Results are cached per (estimator, PSF description, roi, settings).
    """
    key = (estimator, repr(sorted(psf.describe().items())), int(roi), repr(sorted(settings.items())))
    lut = _LUT_CACHE.get(key)
    if lut is None:
        lut = model_lut(estimator, psf, roi, **settings)
        _LUT_CACHE[key] = lut
    return lut


_LUT_CACHE: dict = {}
