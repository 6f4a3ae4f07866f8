"""
A small Monte Carlo study
=========================

A study renders noisy spots exactly as the paper does (pixel-integrated
Gaussian PSF, Poisson photons plus Gaussian read noise), runs several
estimators on the *same* trials and reports each one's RMS error with its
Monte Carlo standard error, beside the analytic error and the CRLB. This one
is tiny (2000 trials per cell); ``startrack study run`` runs large ones,
resumably and on Dask. The CRLB is that of an unbounded pixel grid: on a 3x3
ROI, wide PSFs lose light outside the ROI, and every estimator falls behind
the bound.
"""

import matplotlib.pyplot as plt
import numpy as np

from startrack.study import StudyConfig, run_study

cfg = StudyConfig(scenario="tracking", sigma_psf=[0.5, 0.6, 0.7, 0.8, 1.0], n_photons=[1e4], roi=[3],
                  estimators=["cog", "cog_lut", "mle"], n_trials=2000, seed=1)
res = run_study(cfg)
t = res.table

fig, ax = plt.subplots(figsize=(6.4, 4))
for name in ("cog", "cog_lut", "mle"):
    rows = t["estimator"] == name
    ax.errorbar(t["sigma_psf"][rows], t["rms_x"][rows], yerr=t["rms_x_se"][rows], marker="o", ms=4, capsize=2,
                label=name)
crlb = t["estimator"] == "cog"
ax.plot(t["sigma_psf"][crlb], t["crlb"][crlb], "k--", label="CRLB")
ax.set_yscale("log")
ax.set_xlabel("sigma_psf, px")
ax.set_ylabel("RMS x error, px")
ax.set_title("Np = 1e4, read noise 10 e-, 3x3 ROI, 2000 trials per point")
ax.legend(fontsize=8)
fig.tight_layout()

for name in ("cog", "cog_lut", "mle"):
    rows = t["estimator"] == name
    print(f"{name:8s} RMS/CRLB: " + ", ".join(f"{r:.2f}" for r in np.asarray(t['rms_x'][rows] / t['crlb'][rows])))
