"""Monte Carlo studies of centroid estimators: scenarios, sweeps, results tables.

A study sweeps PSF radius sigma_psf, photon number Np, ROI size and pixel
noise s_eta over a product grid, renders noisy spots as the paper does
(pixel-integrated Gaussian, Poisson(I_ij) + N(0, s_eta^2), no background;
``docs/paper_notes.md``, "Conventions") and runs a set of estimators on the
*same* trials, then reports per cell the RMS x error, the normalised error
sigma_n,x = sigma_x / sigma_psf (paper Sec. 5.1) with Monte Carlo standard
errors, the bias, the fractions of wrong-ROI offsets, and beside them the
analytic error (:func:`startrack.theory.centroid_error`) and the CRLB
(:func:`startrack.theory.crlb`).

Scenarios (ROI level)
---------------------
``"tracking"``
    The true centre (x0, y0) is uniform in [-1/2, 1/2] about the ROI centre
    pixel; no search.
``"acquisition"``
    The centre is uniform within a pixel; the maximum of a noisy
    (k_max + 2 m) x (k_max + 2 m) patch is searched within +-m px (m =
    ``search_radius``, 3 by default) of the true pixel, and each k x k ROI is
    centred on that maximum pixel, which is sometimes the wrong one (paper
    Sec. 5.2, Fig. 6c/d). The error is measured against the true centre
    relative to the chosen ROI centre. One patch serves every ROI size.

Scenario (frame level)
----------------------
``"frame"``
    Whole frames (``frame_shape``, ``frame_stars`` stars of flux Np each,
    uniform positions) rendered by :func:`startrack.rendering.render` and
    processed by :func:`startrack.pipeline.process_frame` (background
    estimate, detection, maximum search, ROI cut, estimator); errors against
    the truth table. Stars not detected count as failed. ``n_trials`` counts
    stars.

Work is split into tasks of ``block_size`` trials of one (sigma_psf, Np,
s_eta) group. Every task draws from its own ``SeedSequence(seed,
spawn_key=(cell key words..., block))``, so the results are the same
whichever scheduler ran the tasks, in whatever order. Each finished task is
appended to ``tasks.jsonl`` in the output folder; a study started again on
the same folder resumes, and a folder holding another configuration is
refused.

Modules: :mod:`~startrack.study.config` (what a study computes),
:mod:`~startrack.study.engine` (trials, estimators, one task),
:mod:`~startrack.study.schedulers` (local and Dask),
:mod:`~startrack.study.aggregate` (the results table),
:mod:`~startrack.study.minima` (minimum over sigma_psf),
:mod:`~startrack.study.runner` (:func:`run_study`, the output folder).

Examples
--------
>>> from startrack.study import StudyConfig, run_study
>>> cfg = StudyConfig(scenario="tracking", sigma_psf=[0.6], n_photons=[1e4],
...                   roi=[3], estimators=["cog"], n_trials=2000, seed=1)
>>> res = run_study(cfg)
>>> round(float(res.table["rms_x"][0]), 2)   # Eq. 38 gives 0.039 px
0.04
"""

from __future__ import annotations

from startrack.study.config import SCENARIOS, EstimatorSpec, StudyConfig, grid, load_config_toml
from startrack.study.minima import find_minima
from startrack.study.runner import StudyResult, load_study, run_study, simulate_errors

__all__ = [
    "SCENARIOS",
    "EstimatorSpec",
    "StudyConfig",
    "StudyResult",
    "grid",
    "run_study",
    "load_study",
    "find_minima",
    "simulate_errors",
    "load_config_toml",
]
