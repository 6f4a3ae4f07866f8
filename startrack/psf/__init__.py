"""Point-spread functions: the pixel-integrated Gaussian (paper Eq. 4), Airy, image PSFs, and width fits.

===============================  ===============================================================  =============
PSF                              the interface: pixel fractions of a ``k x k`` stamp, describe()  ``base``
pixel_integrated_gaussian        the 1-D pixel-integrated Gaussian, paper Eq. 4                   ``gaussian``
pixel_integrated_gaussian_deriv  its derivative with respect to the centre x0                     ``gaussian``
gaussian_profiles                the same, batched over many centres (used by the model fits)     ``gaussian``
PixelGaussian                    the paper's PSF, I_ij = Np f(x_i, x0) f(y_j, y0) (Eq. 31)        ``gaussian``
Airy                             diffraction pattern of a circular aperture, pixel-integrated     ``airy``
ImagePSF                         an oversampled PSF image, pixel-integrated and interpolated      ``image``
psf_from_dict                    a PSF rebuilt from its describe() dict                           ``serialise``
fit_star                         centre and widths sigma_x, sigma_y of one star stamp             ``width``
smear_nodes                      time-quadrature nodes and weights of a streaked (moving) spot    ``smear``
===============================  ===============================================================  =============
"""

from __future__ import annotations

from startrack.psf.airy import Airy
from startrack.psf.base import PSF
from startrack.psf.gaussian import (
    PixelGaussian,
    gaussian_profiles,
    pixel_integrated_gaussian,
    pixel_integrated_gaussian_deriv,
)
from startrack.psf.image import ImagePSF
from startrack.psf.serialise import psf_from_dict
from startrack.psf.smear import smear_nodes
from startrack.psf.width import fit_star

__all__ = [
    "PSF",
    "PixelGaussian",
    "Airy",
    "ImagePSF",
    "pixel_integrated_gaussian",
    "pixel_integrated_gaussian_deriv",
    "gaussian_profiles",
    "fit_star",
    "psf_from_dict",
    "smear_nodes",
]
