"""Centroid estimators behind one registry.

Every estimator takes a batch of ROIs ``(n, k, k)`` (k odd) and an optional
boolean ``mask`` of the same shape and returns an ``(n, 2)`` array of (x, y)
offsets from the ROI centre pixel, in pixels; a row it cannot estimate is NaN.

Registered names (``sorted(CENTROIDERS)``):

============== ============================================== ====================
name           estimator                                      settings
============== ============================================== ====================
cog            centre of gravity (Eq. 32)                     none
cog_lut        full systematic-error correction (Eq. 28)      sigma_psf, roi, lut
cog_linear     linear correction X_c / (1 + F_cut) (Eq. 42)   sigma_psf, roi
cog_threshold  thresholded CoG                                threshold / read_noise_e, subtract
iwcog          iteratively weighted CoG                       sigma_psf, sigma_w, weight, tol, max_iter
ilsqf          Nelder-Mead least-squares fit (per ROI)        sigma_psf, background
lsq            batched least-squares fit                      sigma_psf, background
gauss_regression 2-D Gaussian regression (Nobach & Honkanen)  filter_sigma
mle            maximum likelihood, Poisson + read noise       sigma_psf, read_noise_e, background
============== ============================================== ====================

>>> from startrack.centroid import get_centroider
>>> est = get_centroider("cog_lut", sigma_psf=0.6, roi=3)
"""

from __future__ import annotations

from startrack.centroid.cog import CogThreshold, cog
from startrack.centroid.contract import estimate_with_flags
from startrack.centroid.corrected import CogLinear, CogLut
from startrack.centroid.fit import ILSQF, Lsq
from startrack.centroid.iwcog import IWCog
from startrack.centroid.mle import Mle
from startrack.centroid.regression import GaussRegression
from startrack.registry import CENTROIDERS, get_centroider, register_centroider

__all__ = [
    "CENTROIDERS",
    "get_centroider",
    "register_centroider",
    "estimate_with_flags",
    "cog",
    "CogThreshold",
    "CogLut",
    "CogLinear",
    "IWCog",
    "ILSQF",
    "Lsq",
    "GaussRegression",
    "Mle",
]

register_centroider("cog", cog)
register_centroider("cog_lut", CogLut)
register_centroider("cog_linear", CogLinear)
register_centroider("cog_threshold", CogThreshold)
register_centroider("iwcog", IWCog)
register_centroider("ilsqf", ILSQF)
register_centroider("lsq", Lsq)
register_centroider("gauss_regression", GaussRegression)
register_centroider("mle", Mle)
