"""The star table through astropy, pandas, ECSV, FITS and JSON: every column, dtype, unit and the flags kept.

The table is a real one: a rendered frame processed with a camera (angles, unit vectors) and truth (errors,
err_arcsec), with flags set on some stars; plus a bool and a string column.
"""

from __future__ import annotations

import numpy as np
import pytest

from startrack.camera import Camera
from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.flags import Flag
from startrack.pipeline import process_frame
from startrack.psf import PixelGaussian
from startrack.rendering import random_stars, render
from startrack.table import Table, column_unit

astropy = pytest.importorskip("astropy")


@pytest.fixture(scope="module")
def star_table():
    rng = np.random.default_rng(17)
    shape = (96, 128)
    det = Detector(shape, read_noise_e=5.0, offset_adu=100.0)
    stars = random_stars(25, shape, (2e3, 5e4), rng=rng, margin=3, min_separation=6.0)
    frame, truth = render(stars, PixelGaussian(0.7), det, rng=rng, stamp_size=9)
    cam = Camera.from_fov(5.0, shape)
    t = process_frame(frame, estimator="cog", roi=3, camera=cam, truth=truth)
    assert len(t) >= 20
    t["flags"] = t["flags"] | np.where(np.arange(len(t)) % 5 == 0, int(Flag.DEFECT | Flag.SATURATED), 0)
    t["inlier"] = np.arange(len(t)) % 2 == 0
    t["label"] = np.array([f"s{i}" for i in range(len(t))])
    t["x"][1] = np.nan  # a bad star: NaN row kept
    return t


def assert_same(a: Table, b: Table):
    assert a.colnames == b.colnames
    for c in a.colnames:
        assert b[c].dtype == a[c].dtype, (c, a[c].dtype, b[c].dtype)
        assert b.unit(c) == a.unit(c), c
        if a[c].dtype.kind == "f":
            np.testing.assert_array_equal(b[c], a[c], err_msg=c)  # bit for bit, NaN where NaN
        else:
            assert b[c].tolist() == a[c].tolist(), c


def test_units_from_column_names(star_table):
    u = {c: star_table.unit(c) for c in star_table.colnames}
    assert u["x"] == u["y"] == u["roi_x"] == u["truth_x"] == u["err_y"] == "pix"
    assert u["flux_e"] == u["roi_sum_e"] == u["truth_flux_e"] == "electron"
    assert u["phi_x"] == "rad" and u["err_arcsec"] == "arcsec" and u["ux"] == ""
    assert u["flags"] is None and u["label"] is None
    assert column_unit("ra_deg") == "deg" and column_unit("dx_px") == "pix" and column_unit("exposure_s") == "s"
    assert column_unit("gain_e_per_adu") == "electron / adu" and column_unit("velocity_kms") == "km / s"
    assert column_unit("x", {"units": {"x": "mm"}}) == "mm"


def test_astropy_round_trip(star_table):
    import astropy.units as au

    at = star_table.to_astropy()
    assert at["x"].unit == au.pix and at["flux_e"].unit == au.electron and at["phi_x"].unit == au.rad
    assert at["flags"].dtype == np.int64 and "flags" in at["flags"].info.description
    assert_same(star_table, Table.from_astropy(at))
    qt = star_table.to_astropy(quantity=True)
    assert isinstance(qt["x"], au.Quantity) and qt["roi_x"].dtype == np.int64
    assert_same(star_table, Table.from_astropy(qt))


def test_pandas_round_trip(star_table):
    pytest.importorskip("pandas")
    df = star_table.to_pandas()
    assert list(df.columns) == star_table.colnames
    assert df["flags"].dtype == np.int64 and df["inlier"].dtype == bool
    assert df.attrs["units"]["x"] == "pix"
    assert_same(star_table, Table.from_pandas(df))


@pytest.mark.parametrize("suffix", [".ecsv", ".fits", ".json", ".csv"])
def test_file_round_trips(star_table, tmp_path, suffix):
    path = tmp_path / f"stars{suffix}"
    star_table.write(path)
    back = Table.read(path)
    if suffix == ".csv":  # CSV has no dtypes: bools and strings come back as text, numbers exactly
        for c in star_table.colnames:
            if star_table[c].dtype.kind in "fi":
                np.testing.assert_array_equal(back[c], star_table[c], err_msg=c)
        return
    assert_same(star_table, back)
    assert back.meta["estimator"] == "cog"  # the meta travels too
    assert back.meta["n_truth"] == star_table.meta["n_truth"]


def test_fits_table_keeps_units_for_other_readers(star_table, tmp_path):
    from astropy.io import fits

    star_table.write(tmp_path / "s.fits")
    with fits.open(tmp_path / "s.fits") as hdul:
        cols = hdul[1].columns
        assert cols["x"].unit == "pix" and cols["flux_e"].unit == "electron" and cols["flags"].format == "K"


def test_qtable_in_other_units_is_converted():
    import astropy.units as au
    from astropy.table import QTable

    qt = QTable({"x": [1.0, 2.0] * au.pix, "ra": [10.0, 20.0] * au.deg, "flux_e": [5.0, 6.0] * au.electron,
                 "temp": [3.0, 4.0] * au.K})
    t = Table.from_astropy(qt)
    np.testing.assert_allclose(t["ra"], np.radians([10.0, 20.0]))
    assert t.unit("temp") == "K"
    with pytest.raises(ParameterError, match="column 'x' is in mm"):
        Table.from_astropy(QTable({"x": [1.0] * au.mm}))


def test_bad_formats(tmp_path):
    t = Table({"x": [1.0]})
    with pytest.raises(ParameterError, match="unknown table suffix"):
        t.write(tmp_path / "a.xyz")
    with pytest.raises(ParameterError, match="`format`"):
        t.write(tmp_path / "a.csv", format="parquet")
    with pytest.raises(ParameterError, match="astropy Table"):
        Table.from_astropy([1, 2])
    with pytest.raises(ParameterError, match="DataFrame"):
        Table.from_pandas({"x": [1]})
    with pytest.raises(ParameterError, match="is a folder"):
        t.write(tmp_path, format="fits")
    assert list(tmp_path.iterdir()) == []


def test_qtable_as_truth_input():
    # process_frame accepts an astropy QTable (and a DataFrame) as truth: the same result as the Table
    import astropy.units as au

    rng = np.random.default_rng(5)
    shape = (64, 64)
    stars = random_stars(8, shape, (5e3, 2e4), rng=rng, margin=4, min_separation=8.0)
    frame, truth = render(stars, PixelGaussian(0.7), Detector(shape, read_noise_e=3.0), rng=rng, stamp_size=9)
    ref = process_frame(frame, estimator="cog", roi=3, truth=truth)
    qt = truth.to_astropy(quantity=True)
    assert qt["x"].unit == au.pix
    got = process_frame(frame, estimator="cog", roi=3, truth=qt)
    np.testing.assert_array_equal(got["err_x"], ref["err_x"])
    assert got.meta["completeness"] == ref.meta["completeness"]
    pytest.importorskip("pandas")
    got = process_frame(frame, estimator="cog", roi=3, truth=truth.to_pandas())
    np.testing.assert_array_equal(got["truth_id"], ref["truth_id"])
