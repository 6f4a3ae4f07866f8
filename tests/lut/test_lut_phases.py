"""Phase histograms and their flatness test."""

from __future__ import annotations

import numpy as np

from startrack.lut import phase_histogram, uniformity_chi2


def test_uniformity_chi2(model06, acq06):
    g = np.random.default_rng(14)
    flat = uniformity_chi2(g.uniform(-0.5, 0.5, (4000, 2)))
    assert flat["dof"] == 19 and flat["p_value"] > 1e-3 and flat["n"] == 8000
    meas, true = acq06
    raw = uniformity_chi2(meas)
    corrected = uniformity_chi2(model06.apply(meas))
    assert raw["chi2_per_dof"] > 20 and corrected["p_value"] > 1e-3  # the CoG piles phases up (Eq. 26)


def test_phase_histogram_pools_axes_and_drops_nan():
    z = np.array([[0.1, -0.3], [0.45, np.nan], [0.7, 0.0]])  # 0.7 is outside [-1/2, 1/2]
    counts, edges = phase_histogram(z, bins=4)
    np.testing.assert_allclose(edges, [-0.5, -0.25, 0.0, 0.25, 0.5])
    assert counts.tolist() == [1, 0, 2, 1]  # -0.3 | - | 0.0, 0.1 | 0.45
