"""CoG with systematic-error correction: full (LUT, paper Eq. 28) and linear (Eq. 42)."""

from __future__ import annotations

__all__ = ["CogLut", "CogLinear", "check_lut_invertible", "min_lut_sigma", "MAX_LINEAR_GAIN"]

import logging

import numpy as np

from startrack import theory
from startrack._validate import check_odd_roi, check_positive, check_sigma_psf
from startrack.centroid._batch import EstimatorBase, as_roi_batch
from startrack.centroid.centre_of_gravity import cog_with_flags
from startrack.errors import CalibrationError, ParameterError
from startrack.flags import Flag
from startrack.lut import Lut, find_lut
from startrack.psf import PixelGaussian

_log = logging.getLogger(__name__)


_MIN_SIGMA = {}

#: largest noise amplification 1 / (1 + F_cut) the linear correction accepts (sigma_psf up to about
#: 8.1, 14.1, 20.0 px for 3x3, 5x5, 7x7 ROIs)
MAX_LINEAR_GAIN = 100.0


def min_lut_sigma() -> float:
    """Smallest sigma_psf (px) that `cog_lut` accepts: the paper's Sec. 2.3 threshold, about 0.4233.

    It is the sigma_psf below which delta_tot(x0) (Eq. 24) of the 3x3 ROI stops
    being strictly monotonic on [-1/2, 1/2] (``theory.min_monotonic_sigma(3)``),
    where the paper's analysis of the corrected estimator (Eq. 26) breaks down.
    """
    v = _MIN_SIGMA.get(3)
    if v is None:
        v = _MIN_SIGMA[3] = float(theory.min_monotonic_sigma(3))
    return v


def check_lut_invertible(sigma_psf: float, roi: int):
    """Raise ParameterError for a sigma_psf the full correction refuses.

    The criterion is the paper's (Sec. 2.3; ``docs/paper_notes.md``,
    "Conventions" and "Findings"): the total systematic error delta_tot(x0)
    of the CoG (theory.systematic_error, Eq. 24) must be strictly monotonic
    on [-1/2, 1/2], which for the paper's 3x3 ROI holds for sigma_psf >=
    about 0.4233 (:func:`min_lut_sigma`). That threshold is
    applied to every ROI size. For 5x5 and 7x7 ROIs delta_tot itself keeps a
    small oscillation up to sigma_psf ~ 0.58 and ~ 0.70
    (theory.min_monotonic_sigma), but f_lu = x0 + delta_tot stays strictly
    increasing there (its slope exceeds 0.9), so the LUT is invertible and the
    correction exact in the noise-free case; such settings are accepted (and
    logged at INFO). The table's own monotonicity over [-k/2, k/2] is checked
    when the LUT is built (CalibrationError).
    """
    smin = min_lut_sigma()
    if sigma_psf < smin:
        raise ParameterError(
            f"`sigma_psf` = {sigma_psf!r} is below {smin:.4f} px: the CoG systematic error delta_tot is not "
            "strictly monotonic on [-1/2, 1/2] (paper Sec. 2.3), the LUT of Eq. 27 is not usefully invertible; "
            "use sigma_psf >= about 0.425 px or another estimator"
        )
    if roi != 3:
        x0 = np.linspace(-0.5, 0.5, 1001)
        d = np.diff(np.asarray(theory.systematic_error(x0, sigma_psf, roi), dtype=float))
        if not np.all(d < 0):
            _log.info("cog_lut: delta_tot is not strictly monotonic for sigma_psf=%g, roi=%d; f_lu is still invertible",
                      sigma_psf, roi)


def _batch_k(rois) -> int:
    return as_roi_batch(rois).shape[-1]


def _check_roi_matches(roi, k, what):
    if roi is not None and k != roi:
        raise CalibrationError(f"{what} was made for `roi` = {roi} but the batch has {k}x{k} ROIs")


class CogLut(EstimatorBase):
    """CoG with full systematic-error correction (unbiased estimator X_c,ub, paper Eq. 28).

    The CoG of each axis is mapped through the inverse of the lookup table
    f_lu(x0) = x0 + delta_tot(x0) (Eq. 27, with delta_tot of Eq. 24). The table
    covers x0 in [-k/2, k/2]; the inverse is a linear interpolation with
    linear extrapolation beyond the table and no clipping
    (``docs/paper_notes.md``, "Conventions"), by :meth:`startrack.lut.Lut.invert`.

    Parameters
    ----------
    sigma_psf : float or (float, float), optional
        PSF radius sigma_g in pixels (> 0) of the model LUT
        (``startrack.lut.find_lut("cog", PixelGaussian(sigma_psf), roi)``).
        A pair (sigma_x, sigma_y) for an elliptical, axis-aligned PSF: one
        model LUT per axis (the CoG of a separable spot is separable, so the x
        CoG is corrected with the table of sigma_x and the y CoG with that of
        sigma_y). Required unless `lut` is given.
    roi : int, optional
        ROI size k the estimator is for. Batches with another k raise
        CalibrationError. Default: taken from `lut`, else the model LUT is
        built (and cached) for each k met.
    lut : object, optional
        Any table with ``apply(offsets (n, 2)) -> (n, 2)`` (and optionally
        ``check_compatible(estimator, roi)``, ``valid_range``), e.g. a measured
        or blind :class:`startrack.lut.Lut`, used instead of the model one.

    Raises
    ------
    ParameterError
        `sigma_psf` not > 0, or below the paper's invertibility threshold
        (delta_tot not strictly monotonic on [-1/2, 1/2]: sigma_psf < about
        0.4233, see :func:`check_lut_invertible`), or neither `sigma_psf` nor
        `lut` given.
    CalibrationError
        A LUT made for another estimator or ROI size.

    Notes
    -----
    Rows outside the table's measured range are extrapolated and flagged
    LUT_EXTRAPOLATED (``with_flags``).

    Examples
    --------
    >>> from startrack.psf import PixelGaussian
    >>> est = CogLut(sigma_psf=0.6, roi=3)
    >>> stamp = 1e4 * PixelGaussian(0.6).stamp([0.3], [-0.2], 3)
    >>> est(stamp).round(6)
    array([[ 0.3, -0.2]])
    """

    name = "cog_lut"
    accepts_sigma_pair = True  # sigma_psf may be (sigma_x, sigma_y)

    def __init__(self, *, sigma_psf=None, roi=None, lut=None):
        if roi is not None:
            roi = check_odd_roi("roi", roi, minimum=3)
        if lut is None and sigma_psf is None:
            raise ParameterError("`sigma_psf` is required (or pass a `lut`), got None")
        if sigma_psf is not None:
            sigma_psf = check_sigma_psf("sigma_psf", sigma_psf)
        if lut is not None:
            if not callable(getattr(lut, "apply", None)):
                raise ParameterError(f"`lut` must have an apply(offsets) method, got {type(lut).__name__}")
            lut_roi = getattr(lut, "roi", None)
            if roi is None and lut_roi is not None:
                roi = int(lut_roi)
            if hasattr(lut, "check_compatible"):
                if roi is None:
                    raise ParameterError("`roi` is required with a `lut` that has no `roi` attribute")
                lut.check_compatible("cog", roi)
        elif roi is not None:
            for s in (sigma_psf if isinstance(sigma_psf, tuple) else (sigma_psf,)):
                check_lut_invertible(s, roi)
        self.sigma_psf = sigma_psf
        self.roi = roi
        self._lut = lut
        self._luts = {}
        self._settings = {"sigma_psf": sigma_psf, "roi": roi}
        if lut is not None:
            self._settings["lut"] = lut

    def lut_for(self, k: int):
        """The LUT used for k x k ROIs (built from the model and cached when not given).

        With a pair `sigma_psf` it is a tuple (x table, y table).
        """
        _check_roi_matches(self.roi, k, "`cog_lut`")
        if self._lut is not None:
            return self._lut
        lut = self._luts.get(k)
        if lut is None:
            if isinstance(self.sigma_psf, tuple):
                for s in self.sigma_psf:
                    check_lut_invertible(s, k)
                lut = tuple(find_lut("cog", PixelGaussian(s), k) for s in self.sigma_psf)
            else:
                check_lut_invertible(self.sigma_psf, k)
                lut = find_lut("cog", PixelGaussian(self.sigma_psf), k)
            self._luts[k] = lut
        return lut

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        xy, flags = cog_with_flags(rois, mask)
        k = _batch_k(rois)
        lut = self.lut_for(k)
        if xy.shape[0] == 0:
            return xy, flags
        if isinstance(lut, tuple):  # one model table per axis (elliptical PSF)
            out = np.empty(xy.shape, dtype=np.float64)
            ext = np.zeros(xy.shape[0], dtype=bool)
            for a, t in enumerate(lut):
                z = xy[:, a]
                out[:, a] = t.invert(z)
                ext |= t.extrapolated(z)
            flags[ext] |= int(Flag.LUT_EXTRAPOLATED)
            return out.astype(xy.dtype, copy=False), flags
        if isinstance(lut, Lut):
            out = lut.invert(xy)
            flags[lut.extrapolated(xy)] |= int(Flag.LUT_EXTRAPOLATED)
            return out.astype(xy.dtype, copy=False), flags
        out = np.asarray(lut.apply(xy))
        if out.shape != xy.shape:
            raise CalibrationError(f"`lut.apply` returned shape {out.shape}; expected {xy.shape}")
        rng = getattr(lut, "valid_range", None)
        if rng is not None:
            lo, hi = rng
            with np.errstate(invalid="ignore"):
                ext = ((xy < lo) | (xy > hi)).any(axis=1)
            flags[ext] |= int(Flag.LUT_EXTRAPOLATED)
        return out.astype(xy.dtype, copy=False), flags


class CogLinear(EstimatorBase):
    """CoG with linear systematic-error correction (paper Eq. 42).

    X_c,lin = X_c / (1 + F_cut), with F_cut of Eq. 23 including the
    second-order factor [1 + 1/(12 sigma_g^2)] (``theory.f_cut(sigma_psf, roi,
    second_order=True)``; for sigma_g = 0.85 and a 3x3 ROI F_cut = -0.359).

    Parameters
    ----------
    sigma_psf : float
        PSF radius sigma_g in pixels, a single finite number > 0 (the
        pipeline passes the geometric mean of a pair).
    roi : int, optional
        ROI size the estimator is for; batches with another k raise
        CalibrationError. Default: F_cut is computed for each k met.

    Raises
    ------
    ParameterError
        `sigma_psf` not a single number > 0, or outside the range where the
        correction is usable for the ROI size: 1 + F_cut <= 0, or a gain
        1 / (1 + F_cut) above :data:`MAX_LINEAR_GAIN` (100; sigma_psf above
        about 8.1, 14.1, 20.0 px for 3x3, 5x5, 7x7 ROIs). There the star is so
        much wider than the ROI that the CoG hardly moves with the star, the
        correction multiplies its noise by more than 100, and near
        F_cut = -1 rounding takes over (at sigma_psf = 1e6 px it returned
        offsets of 1e11 px). Raised at construction with `roi`, else at the
        first batch of each ROI size.

    Examples
    --------
    >>> import numpy as np
    >>> est = CogLinear(sigma_psf=0.85, roi=3)
    >>> r = np.zeros((1, 3, 3)); r[0, 1, 1] = 1.0
    >>> est(r)
    array([[0., 0.]])
    """

    name = "cog_linear"

    def __init__(self, *, sigma_psf, roi=None):
        if np.ndim(sigma_psf) != 0 or isinstance(sigma_psf, (str, bytes)):
            raise ParameterError(
                f"`sigma_psf` of cog_linear must be a single number > 0 (px), got {sigma_psf!r}; for an elliptical "
                "PSF pass the geometric mean sqrt(sigma_x sigma_y) (as process_frame does)"
            )
        check_positive("sigma_psf", sigma_psf)
        if roi is not None:
            roi = check_odd_roi("roi", roi, minimum=3)
        self.sigma_psf = float(sigma_psf)
        self.roi = roi
        self._gain = {}
        self._settings = {"sigma_psf": self.sigma_psf, "roi": roi}
        if roi is not None:
            self.gain_for(roi)

    def gain_for(self, k: int) -> float:
        """1 / (1 + F_cut) for k x k ROIs."""
        _check_roi_matches(self.roi, k, "`cog_linear`")
        g = self._gain.get(k)
        if g is None:
            fcut = float(theory.f_cut(self.sigma_psf, k, second_order=True))
            if not (1.0 + fcut > 0):
                raise ParameterError(
                    f"`sigma_psf` = {self.sigma_psf!r} gives F_cut = {fcut:.4g} for a {k}x{k} ROI; "
                    "the linear correction needs 1 + F_cut > 0"
                )
            g = 1.0 / (1.0 + fcut)
            if g > MAX_LINEAR_GAIN:
                raise ParameterError(
                    f"`sigma_psf` = {self.sigma_psf!r} px is too wide for the linear correction in a {k}x{k} ROI: "
                    f"1 + F_cut = {1.0 + fcut:.3g} would multiply the CoG (and its noise) by {g:.3g}, more than "
                    f"{MAX_LINEAR_GAIN:g}; use a larger `roi` or another estimator (cog_lut, iwcog, mle)"
                )
            self._gain[k] = g
        return g

    def with_flags(self, rois, mask=None):
        """Estimate and flag bits: ``(xy (n, 2), flags (n,))``; see the class docstring."""
        xy, flags = cog_with_flags(rois, mask)
        g = self.gain_for(_batch_k(rois))
        xy *= xy.dtype.type(g)
        return xy, flags
