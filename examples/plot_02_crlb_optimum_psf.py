"""
The Cramer-Rao bound and the best PSF width
===========================================

A star's position cannot be measured better than the Cramer-Rao lower bound
(CRLB). On a pixel grid with read noise the bound depends on how wide the PSF
is: too narrow and the pixels cannot tell where inside a pixel the star is,
too wide and the light is spread over many noisy pixels. The minimum is the
optimum PSF width of the paper (Sec. 5.3).
"""

import matplotlib.pyplot as plt
import numpy as np

from startrack import theory

sigmas = np.linspace(0.3, 1.6, 27)
read_noise_e = 10.0
fig, ax = plt.subplots(figsize=(6.4, 4))
for n_photons, colour in ((1e3, "tab:blue"), (1e4, "tab:orange")):
    bound = np.array([theory.crlb(n_photons, s, read_noise_e) for s in sigmas])
    best = theory.optimum_sigma(n_photons, read_noise_e).sigma_psf
    ax.semilogy(sigmas, bound, color=colour, label=f"CRLB, Np = {n_photons:.0e}")
    ax.axvline(best, color=colour, ls=":", lw=1)
    # the plain 3x3 centre of gravity and the LUT-corrected one (paper Eqs. 38 and 40)
    cog = [theory.centroid_error(n_photons, s, 3, read_noise_e) for s in sigmas]
    lut = [theory.centroid_error(n_photons, s, 3, read_noise_e, correction="full") for s in sigmas]
    ax.semilogy(sigmas, cog, color=colour, ls="--", lw=1, label=f"CoG 3x3, Np = {n_photons:.0e}")
    ax.semilogy(sigmas, lut, color=colour, ls="-.", lw=1, label=f"CoG + LUT 3x3, Np = {n_photons:.0e}")
    print(f"Np {n_photons:.0e}: best sigma_psf {best:.3f} px, CRLB there "
          f"{theory.crlb(n_photons, best, read_noise_e):.4f} px")
ax.set_xlabel("sigma_psf, px")
ax.set_ylabel("RMS position error per axis, px")
ax.set_title(f"read noise {read_noise_e:g} e-; dotted: optimum PSF width")
ax.legend(fontsize=7, ncol=2)
fig.tight_layout()
