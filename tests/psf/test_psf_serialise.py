"""psf_from_dict: every PSF comes back equal from its describe() dict; bad descriptions are refused."""

import numpy as np
import pytest

from startrack import rendering
from startrack.errors import ParameterError
from startrack.psf import Airy, ImagePSF, PixelGaussian, psf_from_dict


def test_round_trip_of_every_psf_type():
    g = PixelGaussian(0.73)
    assert psf_from_dict(g.describe()) == g
    a = Airy(0.55, 8.0, 5.0, samples=7)
    assert psf_from_dict(a.describe()) == a
    yy, xx = np.mgrid[-20:21, -20:21] / 4.0
    img = ImagePSF(np.exp(-(xx**2 + yy**2) / 2.0), 4, centre=(20.2, 19.9), total=0.9)
    back = psf_from_dict(img.describe())
    assert isinstance(back, ImagePSF) and back.describe() == img.describe()
    assert np.array_equal(back.stamp([0.1, -0.3], [0.2, 0.4], 5), img.stamp([0.1, -0.3], [0.2, 0.4], 5))


def test_rendering_reexports_the_same_function():
    assert rendering.psf_from_dict is psf_from_dict


def test_bad_descriptions():
    with pytest.raises(ParameterError, match="type"):
        psf_from_dict({"type": "Moffat", "beta": 2.5})
    with pytest.raises(ParameterError, match="type"):
        psf_from_dict({})
    big = ImagePSF(np.ones((101, 101)), 1).describe()
    assert "image" not in big
    with pytest.raises(ParameterError, match="no image"):
        psf_from_dict(big)
