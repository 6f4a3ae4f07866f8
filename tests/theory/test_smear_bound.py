"""The smeared spot and its Cramer-Rao bound (startrack.theory.smear) against independent references."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.errors import ParameterError, ShapeError
from startrack.psf import pixel_integrated_gaussian
from startrack.theory import crlb, smeared_crlb, smeared_spot


def brute_spot(x0, y0, d, k, sigma, steps=4000):
    """Time average of the static pixel-integrated Gaussian over `steps` midpoint times (no smear_nodes)."""
    pix = np.arange(k) - k // 2
    t = (np.arange(steps) + 0.5) / steps - 0.5
    fx = pixel_integrated_gaussian(pix[None, :], (x0 + t * d[0])[:, None], sigma)  # (steps, k)
    fy = pixel_integrated_gaussian(pix[None, :], (y0 + t * d[1])[:, None], sigma)
    return np.einsum("tj,ti->ji", fy, fx) / steps


@pytest.mark.parametrize("n_photons,sigma,rn", [(1e4, 0.6, 10.0), (2e3, 1.0, 10.0), (5e4, 0.45, 3.0), (1e3, 0.8, 0.0)])
def test_zero_smear_is_the_static_bound(n_photons, sigma, rn):
    b = smeared_crlb(n_photons, sigma, rn, (0.0, 0.0))
    ref = crlb(n_photons, sigma, rn)
    assert b.shape == (2,)
    assert abs(b[0] / ref - 1) < 1e-10
    assert abs(b[1] / ref - 1) < 1e-10
    at = smeared_crlb(n_photons, sigma, rn, (0.0, 0.0), average=False, x0=0.3, y0=-0.1)
    assert abs(at[0] / crlb(n_photons, sigma, rn, average=False, x0=0.3, y0=-0.1) - 1) < 1e-10


def test_smeared_spot_matches_brute_force_time_integral():
    d = (7.3, -2.9)
    mu, dmu = smeared_spot([0.21], [-0.37], d, 15, 0.6, smear_deriv=True)
    ref = brute_spot(0.21, -0.37, d, 15, 0.6)
    assert np.abs(mu[0] - ref).max() < 1e-6 * ref.max()  # midpoint rule of 4000 steps: ~1e-7
    h = 1e-4  # central differences of the brute-force integral for all four derivatives

    def diff(p):
        step = np.eye(4)[p] * h
        hi = brute_spot(0.21 + step[0], -0.37 + step[1], (d[0] + step[2], d[1] + step[3]), 15, 0.6)
        lo = brute_spot(0.21 - step[0], -0.37 - step[1], (d[0] - step[2], d[1] - step[3]), 15, 0.6)
        return (hi - lo) / (2 * h)

    fd = [diff(p) for p in range(4)]
    for p in range(4):
        assert np.abs(dmu[0, p] - fd[p]).max() < 1e-5 * np.abs(fd[p]).max(), p


def test_bound_matches_brute_force_fisher():
    """Fisher matrix from finite differences of a brute-force time integral, inverted and rotated by hand."""
    n_photons, sigma, rn, d = 1e4, 0.6, 10.0, np.array([6.0, 2.5])
    x0, y0, k, h = 0.23, -0.17, 31, 1e-4
    mu = n_photons * brute_spot(x0, y0, d, k, sigma)
    gx = n_photons * (brute_spot(x0 + h, y0, d, k, sigma) - brute_spot(x0 - h, y0, d, k, sigma)) / (2 * h)
    gy = n_photons * (brute_spot(x0, y0 + h, d, k, sigma) - brute_spot(x0, y0 - h, d, k, sigma)) / (2 * h)
    w = 1.0 / (mu + rn**2)
    J = np.array([[np.sum(gx * gx * w), np.sum(gx * gy * w)], [np.sum(gx * gy * w), np.sum(gy * gy * w)]])
    C = np.linalg.inv(J)
    e = d / np.hypot(*d)
    ec = np.array([-e[1], e[0]])
    ref = np.sqrt([e @ C @ e, ec @ C @ ec])
    got = smeared_crlb(n_photons, sigma, rn, d, average=False, x0=x0, y0=y0)
    np.testing.assert_allclose(got, ref, rtol=1e-4)


def test_bound_grows_along_and_stays_near_static_across():
    static = crlb(1e4, 0.6, 10.0)
    b = smeared_crlb(1e4, 0.6, 10.0, np.array([[2.0, 0.0], [10.0, 0.0], [20.0, 0.0]]))
    assert np.all(np.diff(b[:, 0]) > 0) and b[2, 0] > 5 * static
    assert np.all(b[:, 1] < 1.4 * static)  # only the spread of the light over more read-noise pixels
    # the bound does not depend on the streak's sign, and a 90 degree turn swaps nothing but the axes
    np.testing.assert_allclose(smeared_crlb(1e4, 0.6, 10.0, (-10.0, 0.0)), b[1], rtol=1e-9)
    np.testing.assert_allclose(smeared_crlb(1e4, 0.6, 10.0, (0.0, 10.0)), b[1], rtol=1e-9)


def test_roi_and_nuisance_parameters():
    free = smeared_crlb(1e4, 0.6, 10.0, (8.0, 3.0), roi=21, fit_flux=True, fit_background=True)
    known = smeared_crlb(1e4, 0.6, 10.0, (8.0, 3.0))
    assert np.all(free >= known * (1 - 1e-9)) and np.all(free < 1.05 * known)
    b = smeared_crlb([1e3, 1e4], 0.6, 10.0, (8.0, 3.0))  # broadcasting
    assert b.shape == (2, 2) and np.all(b[0] > b[1])


@pytest.mark.parametrize("bad", [(np.nan, 1.0), (np.inf, 0.0), (1.0, -np.inf)])
def test_bad_smear_is_refused(bad):
    with pytest.raises(ParameterError, match="smear_px"):
        smeared_crlb(1e4, 0.6, 10.0, bad)
    with pytest.raises(ParameterError, match="smear_px"):
        smeared_spot([0.0], [0.0], bad, 7, 0.6)


def test_bad_shapes_and_settings():
    with pytest.raises(ShapeError, match="smear_px"):
        smeared_crlb(1e4, 0.6, 10.0, (1.0, 2.0, 3.0))
    with pytest.raises(ShapeError, match="smear_px"):
        smeared_spot([0.0, 0.1], [0.0, 0.1], np.zeros((3, 2)), 7, 0.6)
    with pytest.raises(ParameterError, match="fit_background"):
        smeared_crlb(1e4, 0.6, 10.0, (1.0, 2.0), fit_background=True)
    with pytest.raises(ParameterError, match="roi"):
        smeared_crlb(1e4, 0.6, 10.0, (1.0, 2.0), roi=4)
