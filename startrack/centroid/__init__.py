"""Centroid estimators behind one registry.

Every estimator takes a batch of ROIs ``(n, k, k)`` (k odd) and an optional
boolean ``mask`` of the same shape and returns an ``(n, 2)`` array of (x, y)
offsets from the ROI centre pixel, in pixels; a row it cannot estimate is NaN.

Registered names (``sorted(CENTROIDERS)``), their classes and main settings:

================ =============== ============================================= =================================
name             class           estimator                                     settings
================ =============== ============================================= =================================
cog              ``cog``         centre of gravity (Eq. 32)                    none
cog_lut          CogLut          full systematic-error correction (Eq. 28)     sigma_psf, roi, lut
cog_linear       CogLinear       linear correction X_c / (1 + F_cut) (Eq. 42)  sigma_psf, roi
cog_threshold    CogThreshold    thresholded CoG                               threshold / read_noise_e, subtract
iwcog            IwCog           iteratively weighted CoG                      sigma_psf, sigma_w, weight, tol
ilsqf            Ilsqf           Nelder-Mead least-squares fit (per ROI)       sigma_psf, background
lsq              Lsq             batched least-squares fit                     sigma_psf, background
gauss_regression GaussRegression 2-D Gaussian regression (Nobach & Honkanen)   filter_sigma
mle              Mle             maximum likelihood, Poisson + read noise      sigma_psf, read_noise_e, background,
                                                                               smear_px
streak_cog       StreakCog       moment-based centroid of a streaked star      smear_px, sigma_psf
================ =============== ============================================= =================================

``accepted_settings(name)`` (:mod:`startrack.registry`) lists every setting
an estimator takes. The modules besides the estimators: ``contract`` (the
estimator contract, :func:`estimate_with_flags`), ``_batch`` (ROI-batch
checks, the estimator base class, chunking), ``_model`` (the separable
Gaussian model, its batched solver and per-star Fisher matrix, shared by
``lsq`` and ``mle``), ``_smeared`` (the same for a streaked star, used by
``lsq`` and ``mle`` with ``smear_px``) and ``streak`` (the moment-based
streak centroid and :func:`streak_roi_size`, the ROI a streak needs).

The estimator contract (``est(rois, mask=None) -> (n, 2)``, optional
``est.with_flags(rois, mask) -> (xy, flags)``) and :func:`estimate_with_flags`
are in ``contract``; the registry (:data:`CENTROIDERS`, :func:`get_centroider`,
:func:`register_centroider`, the ``startrack.centroiders`` entry points and
the one rule for which settings an estimator accepts) is
:mod:`startrack.registry`, re-exported here.

The class names spell acronyms as words (``CogLut``, ``IwCog``, ``Ilsqf``, ``Mle``).

>>> from startrack.centroid import get_centroider
>>> est = get_centroider("cog_lut", sigma_psf=0.6, roi=3)
"""

from __future__ import annotations

from startrack.centroid.centre_of_gravity import CogThreshold, cog
from startrack.centroid.contract import estimate_with_flags
from startrack.centroid.corrected import CogLinear, CogLut
from startrack.centroid.fit import Ilsqf, Lsq
from startrack.centroid.iwcog import IwCog
from startrack.centroid.mle import Mle
from startrack.centroid.regression import GaussRegression
from startrack.centroid.streak import StreakCog, streak_roi_size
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
    "IwCog",
    "Ilsqf",
    "Lsq",
    "GaussRegression",
    "Mle",
    "StreakCog",
    "streak_roi_size",
]

register_centroider("cog", cog)
register_centroider("cog_lut", CogLut)
register_centroider("cog_linear", CogLinear)
register_centroider("cog_threshold", CogThreshold)
register_centroider("iwcog", IwCog)
register_centroider("ilsqf", Ilsqf)
register_centroider("lsq", Lsq)
register_centroider("gauss_regression", GaussRegression)
register_centroider("mle", Mle)
register_centroider("streak_cog", StreakCog)
