"""A family of model LUTs over the PSF sigma (the form the shipped LUTs take)."""

from __future__ import annotations

__all__ = ["LutFamily"]

import numbers
from dataclasses import dataclass, field

import numpy as np

from startrack._validate import check_odd_roi
from startrack.errors import CalibrationError, ParameterError
from startrack.lut.files import FORMAT_TAG, LUT_FORMAT_VERSION, save_pair
from startrack.lut.table import Lut, check_table, first_not_increasing
from startrack.table import to_jsonable


@dataclass(frozen=True, eq=False)
class LutFamily:
    """Model LUTs of one estimator and ROI size for a grid of PSF sigma, sharing their true-offset nodes.

    Parameters
    ----------
    true : ndarray of shape (m,)
        True-offset nodes, in pixels (common to every member).
    measured : ndarray of shape (s, m)
        ``measured[j]`` is f_lu for ``sigma[j]``.
    sigma : ndarray of shape (s,)
        PSF sigma_psf of each member, in pixels, strictly increasing.
    estimator, roi, meta
        As in :class:`~startrack.lut.Lut`; ``meta["psf_type"]`` names the PSF
        family (``"PixelGaussian"``).

    Notes
    -----
    A family is a compact file format for many model LUTs (one ``.npz`` per
    estimator and ROI size instead of one per sigma). :meth:`lut` returns a
    member as a plain :class:`~startrack.lut.Lut`; there is no interpolation
    between sigmas.
    """

    true: np.ndarray
    measured: np.ndarray
    sigma: np.ndarray
    estimator: str
    roi: int
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.array(self.true, dtype=float)
        m = np.array(self.measured, dtype=float)
        s = np.array(self.sigma, dtype=float)
        if m.ndim != 2 or m.shape != (s.size, t.size) or s.ndim != 1:
            raise CalibrationError(
                f"LUT family shapes do not match: true {t.shape}, measured {m.shape}, sigma {s.shape}"
            )
        if s.size == 0 or first_not_increasing(s) is not None:
            raise CalibrationError(f"LUT family `sigma` must be non-empty and strictly increasing, got {s.tolist()}")
        for j in range(s.size):  # per member: validation messages name the sigma
            check_table(t, m[j], what=f"LUT family member sigma={s[j]:g}")
        for a in (t, m, s):
            a.setflags(write=False)
        object.__setattr__(self, "true", t)
        object.__setattr__(self, "measured", m)
        object.__setattr__(self, "sigma", s)
        object.__setattr__(self, "roi", check_odd_roi("roi", self.roi, minimum=3))
        object.__setattr__(self, "meta", dict(self.meta or {}))

    def index(self, sigma_psf: float, *, tol: float = 1e-9):
        """Index of the member with `sigma_psf` (within `tol`), or None; ParameterError unless it is a number."""
        if isinstance(sigma_psf, (bool, np.bool_)) or not isinstance(sigma_psf, numbers.Real):
            raise ParameterError(
                f"`sigma_psf` must be a number (the PSF sigma of a family member, px), "
                f"got {type(sigma_psf).__name__} {sigma_psf!r}"
            )
        j = int(np.argmin(np.abs(self.sigma - float(sigma_psf))))
        return j if abs(self.sigma[j] - float(sigma_psf)) <= tol else None

    def lut(self, sigma_psf: float) -> Lut:
        """The member LUT for `sigma_psf` (must be on the grid)."""
        j = self.index(sigma_psf)
        if j is None:
            raise CalibrationError(
                f"`sigma_psf` {sigma_psf!r} is not on the grid of this LUT family "
                f"({self.sigma[0]:g} to {self.sigma[-1]:g} in {self.sigma.size} steps: "
                f"{np.round(self.sigma, 4).tolist()})"
            )
        meta = {k: v for k, v in self.meta.items() if k not in ("psf_type", "sigma")}
        meta["psf"] = {"type": self.meta.get("psf_type", "PixelGaussian"), "sigma": float(self.sigma[j])}
        meta["family"] = self.meta.get("name")
        return Lut(self.true, self.measured[j], self.estimator, self.roi, meta)

    def save(self, path):
        """Write the family as ``.npz`` + ``.json`` (atomic, checksummed), like :meth:`Lut.save`."""
        header = {
            "format": FORMAT_TAG,
            "version": LUT_FORMAT_VERSION,
            "kind": "family",
            "estimator": self.estimator,
            "roi": self.roi,
            "n_nodes": int(self.true.size),
            "sigma": self.sigma.tolist(),
            "meta": to_jsonable(self.meta),
        }
        return save_pair(path, {"true": self.true, "measured": self.measured, "sigma": self.sigma}, header)
