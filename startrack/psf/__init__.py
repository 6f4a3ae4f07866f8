"""Point-spread functions: the pixel-integrated Gaussian (paper Eq. 4), Airy, image PSFs, and width fits."""

from __future__ import annotations

from .models import (
    PSF,
    Airy,
    ImagePSF,
    PixelGaussian,
    gaussian_profiles,
    pixel_integrated_gaussian,
    pixel_integrated_gaussian_deriv,
)
from .width import fit_star

__all__ = ['PSF', 'PixelGaussian', 'Airy', 'ImagePSF', 'pixel_integrated_gaussian', 'pixel_integrated_gaussian_deriv', 'gaussian_profiles', 'fit_star']
