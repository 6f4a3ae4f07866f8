"""The model LUT: an estimator on noise-free ROIs over a fine grid of sub-pixel phases (paper Eqs. 24, 27).

:class:`ResponsePSF` is a PSF seen through a sensor's pixel response
(:class:`startrack.sensor.PixelResponse`: crosstalk, intra-pixel sensitivity,
diffusion); ``model_lut(..., response=...)`` builds the LUT for it.
"""

from __future__ import annotations

__all__ = ["model_lut", "ResponsePSF"]

import numpy as np

from startrack._validate import check_count, check_odd_roi
from startrack.errors import CalibrationError, ParameterError
from startrack.limits import array_bytes, check_memory
from startrack.lut.provenance import estimator_name, provenance, settings_meta
from startrack.lut.table import Lut, first_not_increasing
from startrack.psf import PSF, PixelGaussian
from startrack.psf.base import positive_number
from startrack.registry import get_centroider
from startrack.sensor import PixelResponse, ResponseGaussian


class ResponsePSF(PSF):
    """A PSF collected through a pixel response: the stamps a real sensor records of it.

    Parameters
    ----------
    psf : PixelGaussian, PSF, float or (float, float)
        The optical PSF. A PixelGaussian, or a Gaussian sigma (px) or pair
        (sigma_x, sigma_y), takes every response effect, integrated exactly
        (:class:`startrack.sensor.ResponseGaussian`); any other PSF takes
        crosstalk only (its stamps two pixels larger, convolved with the
        kernel and cropped).
    response : PixelResponse
        Crosstalk, intra-pixel sensitivity and charge diffusion.

    Examples
    --------
    >>> from startrack.sensor import PixelResponse
    >>> p = ResponsePSF(PixelGaussian(0.35), PixelResponse(crosstalk=0.1))
    >>> round(float(p.stamp([0.0], [0.0], 3)[0, 1, 1]), 4)
    0.4562
    """

    def __init__(self, psf, response: PixelResponse):
        if not isinstance(response, PixelResponse):
            raise ParameterError(f"`response` must be a startrack.sensor.PixelResponse, got {type(response).__name__}")
        self.response = response
        if isinstance(psf, PixelGaussian):
            psf = psf.sigma
        if isinstance(psf, PSF):
            if response.needs_gaussian:
                raise ParameterError(f"intra-pixel sensitivity and diffusion need a Gaussian PSF (PixelGaussian or a "
                                     f"sigma), got {type(psf).__name__}")
            self.base = psf
            self._g = None
        else:
            self._g = ResponseGaussian(psf, response)
            self.base = None

    def stamp(self, x0, y0, size: int) -> np.ndarray:
        if self._g is not None:
            return self._g.stamp(x0, y0, size)
        size = check_odd_roi("size", size)
        return self.response.convolve_stamps(self.base.stamp(x0, y0, size + 2))

    def stamp_size(self, fraction: float = 1e-6) -> int:
        if self._g is not None:
            return self._g.stamp_size(fraction)
        return self.base.stamp_size(fraction) + 2

    def describe(self) -> dict:
        base = {"type": "PixelGaussian", "sigma": list(self._g.sigma)} if self._g is not None else self.base.describe()
        return {"type": "ResponsePSF", "psf": base, "response": self.response.describe()}

    def __repr__(self):
        return f"ResponsePSF({self.describe()['psf']}, {self.response!r})"


def model_lut(
    estimator="cog",
    psf=None,
    roi: int = 3,
    *,
    n_nodes: int = 2001,
    flux_e: float = 1.0,
    n_y_phases: int = 1,
    half_range: float | None = None,
    response: PixelResponse | None = None,
    **settings,
) -> Lut:
    """LUT from the model: the estimator on noise-free ROIs over a grid of phases (Eq. 24, 27).

    Parameters
    ----------
    estimator : str or callable
        A registered estimator name (default ``"cog"``, the paper's Eq. 24;
        also ``"iwcog"``, ``"cog_threshold"``, ... with their settings),
        resolved by :func:`startrack.registry.get_centroider`; or any
        estimator callable ``est(rois) -> (n, 2)`` (then no `settings`). The
        LUT records the name, or the callable's ``name`` (else ``__name__``).
    psf : PSF
        A pixel-integrated PSF (e.g. ``PixelGaussian(0.6)``).
    roi : int
        ROI size k (odd, >= 3).
    n_nodes : int
        Table nodes over x0 in [-half_range, half_range].
    flux_e : float
        Star flux in electrons: the noise-free ROI is ``flux_e * psf.stamp``.
        Scale-invariant estimators (CoG, IWCoG) do not depend on it. A
        thresholded CoG does: its threshold is in electrons (e.g. 3 x read
        noise), so its S-curve is that of a star of `flux_e` electrons; pass
        the flux of the stars the LUT will correct (one LUT per flux class).
    n_y_phases : int
        For estimators whose x estimate depends on y0 (a thresholded CoG is
        not separable): average the x estimate over this many y0 phases at
        the midpoints of equal parts of [-1/2, 1/2]. 1 (default) uses y0 = 0,
        exact for separable estimators (CoG, IWCoG).
    half_range : float, optional
        Half width of the node range in pixels; default k/2, the
        whole ROI (``docs/paper_notes.md``, "Conventions").
    response : PixelResponse, optional
        The sensor's pixel response (crosstalk, intra-pixel sensitivity,
        diffusion): the ROIs are those of ``ResponsePSF(psf, response)``.
    **settings
        Settings of a named estimator (``get_centroider(estimator, **settings)``).

    Returns
    -------
    Lut
        ``meta["method"] == "model"``.

    Raises
    ------
    CalibrationError
        The table is not invertible (the message says between which true
        offsets; e.g. a thresholded CoG far from the centre, where all but
        one pixel fall below the threshold), or the estimator returns NaN on
        noise-free ROIs.
    ParameterError
        An unknown estimator name or bad settings for it, settings with a
        callable, a ROI size that is not odd >= 3, `n_nodes` < 3 or
        `n_y_phases` < 1 (or not integers), or a table whose noise-free ROIs
        (`n_nodes` x `n_y_phases` of them, about 32 bytes per ROI pixel at
        the peak) would not fit the memory limit of :mod:`startrack.limits`.

    Notes
    -----
    For the CoG and a Gaussian PSF f_lu is strictly increasing for every
    sigma_psf, but its smallest slope falls fast below sigma_psf ~ 0.4
    (0.08 at 0.43, 9e-4 at 0.25, 1e-9 at 0.15 for 3x3), and with it the
    noise amplification of the correction grows (F_broad, Eq. 41). The
    paper's criterion (delta_tot monotonic on [-1/2, 1/2], sigma_psf >=
    ~0.425) is enforced by ``cog_lut``, not here.
    """
    roi = check_odd_roi("roi", roi, minimum=3)
    if psf is None:
        raise CalibrationError("`psf` is required to build a model LUT")
    if not isinstance(psf, PSF):
        raise ParameterError(f"`psf` must be a startrack.psf.PSF (e.g. PixelGaussian(0.6)), got {psf!r}")
    if response is not None and not (isinstance(response, PixelResponse) and response.is_ideal):
        psf = ResponsePSF(psf, response)
    flux_e = positive_number("flux_e", flux_e, "e-")
    n_nodes = check_count("n_nodes", n_nodes, minimum=3)
    n_y = check_count("n_y_phases", n_y_phases, minimum=1)
    # the stamps, their flux-scaled copy and the estimator's working arrays, per ROI pixel; the grids per ROI
    check_memory(
        f"a model LUT of `n_nodes`={n_nodes} x `n_y_phases`={n_y} noise-free {roi}x{roi} ROIs",
        array_bytes(n_nodes, n_y, roi * roi, itemsize=32) + array_bytes(n_nodes, n_y, itemsize=64),
        hint="use fewer `n_nodes` (the default is 2001)",
    )
    h = roi / 2 if half_range is None else positive_number("half_range", half_range, "px")
    x0 = np.linspace(-h, h, n_nodes)
    y0 = (np.arange(n_y) + 0.5) / n_y - 0.5 if n_y > 1 else np.zeros(1)
    est = get_centroider(estimator, **settings)
    xs, ys = np.meshgrid(x0, y0, indexing="ij")  # (n_nodes, n_y)
    stamps = flux_e * psf.stamp(xs.ravel(), ys.ravel(), roi)
    xm = np.asarray(est(stamps), dtype=float)[:, 0].reshape(n_nodes, n_y)
    name = estimator_name(estimator)
    if not np.all(np.isfinite(xm)):
        bad = x0[~np.isfinite(xm).all(axis=1)]
        raise CalibrationError(
            f"estimator {name!r} returned NaN on noise-free ROIs for true offsets {bad.min():.4g} to "
            f"{bad.max():.4g} px; "
            "cannot build a model LUT there (reduce `half_range`, or raise `flux_e` for a thresholded estimator)"
        )
    xm = xm.mean(axis=1)
    meta = {
        "psf": psf.describe(),
        "method": "model",
        "n_samples": n_nodes,
        "settings": settings_meta(
            dict(settings, n_nodes=n_nodes, flux_e=float(flux_e), n_y_phases=n_y, half_range=float(h))
        ),
        **provenance(),
    }
    i = first_not_increasing(xm)
    if i is not None:
        raise CalibrationError(
            f"the model LUT of {name!r} for {psf.describe()} in a {roi}x{roi} ROI is not invertible: the measured "
            f"offset does not increase between true offsets {x0[i]:.4g} and {x0[i + 1]:.4g} px "
            f"({xm[i]:.6g} -> {xm[i + 1]:.6g})"
            + ("; the S-curve is flat to rounding there (sigma_psf too small for this ROI)" if name == "cog" else
               "; a smaller `half_range` (the centre pixel is [-0.5, 0.5]) or, for a thresholded estimator, a larger "
               "`flux_e` may help")
        )
    return Lut(x0, xm, name, roi, meta)
