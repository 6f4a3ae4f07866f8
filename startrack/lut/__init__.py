"""Calibration lookup tables (LUTs) that remove the systematic error of a centroid estimator (paper Eqs. 27-28).

A LUT tabulates f_lu(x0) = x0 + delta_tot(x0) (Eq. 27): the offset an
estimator measures (per axis) for a star whose true offset from the ROI
centre pixel is x0. Applying it inverts f_lu (Eq. 28) by linear
interpolation, with linear extrapolation beyond the table and no clipping
(``docs/paper_notes.md``, "Conventions"). The 2-D Gaussian is separable, so
one table serves x and y.

Three ways to make one:

- :func:`model_lut`: the estimator on noise-free ROIs over a fine grid of
  sub-pixel phases (any registered estimator, or an estimator callable).
- :func:`measured_lut`: measured offsets of stars whose true offsets are
  known (a lab scan, rendered frames), binned by true offset, made monotonic
  by isotonic regression and smoothed.
- :func:`blind_lut`: no truth. Stars at random sub-pixel phases are uniform in
  the ROI centre pixel, so the empirical distribution function of the
  measured offsets F_n maps a measured offset z to its true phase,
  x0 = F_n(z) - 1/2 (Eqs. 26-27 read backwards).

Files: a LUT is saved as ``<name>.npz`` (the table) and ``<name>.json``
(metadata and a SHA-256 checksum of table and metadata), each written
atomically. The model LUTs shipped with the package (:data:`CALIB_DIR`,
``startrack/calib/``) are LUT families, one file per (estimator, ROI size)
holding a table per PSF sigma of a grid; :func:`find_lut` uses them when the
settings match.

Modules: ``table`` (the :class:`Lut` type and its one inverse), ``files``
(the file format), ``family`` (:class:`LutFamily`), ``shipped`` (reading
files, shipped LUTs, :func:`find_lut`), ``model``, ``measured``, ``blind``
(the builders), ``phases`` (phase histograms and their flatness test),
``provenance`` (the metadata a built LUT records).
"""

from __future__ import annotations

from startrack.lut.blind import blind_lut, blind_lut_rms_theory, blind_stars_needed
from startrack.lut.family import LutFamily
from startrack.lut.files import LUT_FORMAT_VERSION
from startrack.lut.measured import isotonic_increasing, measured_lut
from startrack.lut.model import model_lut
from startrack.lut.phases import phase_histogram, uniformity_chi2
from startrack.lut.shipped import CALIB_DIR, find_lut, load_lut, load_lut_family, shipped_luts
from startrack.lut.table import Lut, pool_axes

__all__ = [
    "LUT_FORMAT_VERSION",
    "Lut",
    "LutFamily",
    "model_lut",
    "measured_lut",
    "blind_lut",
    "find_lut",
    "load_lut",
    "load_lut_family",
    "shipped_luts",
    "pool_axes",
    "isotonic_increasing",
    "phase_histogram",
    "uniformity_chi2",
    "blind_lut_rms_theory",
    "blind_stars_needed",
    "CALIB_DIR",
]
