"""Table and FITS outputs of ``startrack process`` and ``startrack solve``: --csv, --ecsv, --fits-table, --wcs,
--write-fits, and the aberration options; bad outputs are refused before any work, nothing half-written."""

from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest

from startrack.cli import main
from startrack.commands.outputs import fits_layout
from startrack.detector import Detector
from startrack.psf import PixelGaussian
from startrack.rendering import render_field, save_render
from startrack.table import Table

pytest.importorskip("astropy")

FRAME = "tetra3_2019-07-29T204726_Alt40_Azi-45_Try1.tiff"


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    d = tmp_path_factory.mktemp("outputs")
    shape = (120, 160)
    det = Detector(shape, read_noise_e=8.0, offset_adu=100.0)
    frame, truth, settings = render_field(shape, 12, PixelGaussian(0.7), det, 5, flux_range_e=(3e3, 5e4),
                                          min_separation=10.0)
    save_render(d / "field.png", frame, truth, settings)
    return d


def test_process_ecsv_and_fits_table_hold_the_csv_table(field, tmp_path):
    args = ["process", str(field / "field.png"), "--sigma-psf", "0.7", "--estimator", "cog"]
    assert main(args + ["--csv", str(tmp_path / "s.csv"), "--ecsv", str(tmp_path / "s.ecsv"),
                        "--fits-table", str(tmp_path / "s.fits")]) == 0
    ref = Table.from_csv(tmp_path / "s.csv")
    for name in ("s.ecsv", "s.fits"):
        t = Table.read(tmp_path / name)
        assert t.colnames == ref.colnames
        for c in ref.colnames:
            np.testing.assert_array_equal(t[c], ref[c], err_msg=c)
        assert t["flags"].dtype == np.int64 and t.meta["estimator"] == "cog"
    assert fits_layout(tmp_path / "s.fits") == "table"
    # a previous FITS table is replaced; a frame is not
    assert main(args + ["--fits-table", str(tmp_path / "s.fits")]) == 0
    shutil.copy(field / "field.png", tmp_path / "other.png")
    assert main(args + ["--ecsv", str(tmp_path / "other.png")]) == 2
    assert main(args + ["--fits-table", str(field / "field.png")]) == 2  # an input


def test_fits_outputs_that_are_folders_or_stdout_are_refused(field, tmp_path, capsys):
    d = tmp_path / "dir.fits"
    d.mkdir()
    base = ["process", str(field / "field.png"), "--sigma-psf", "0.7"]
    assert main(base + ["--fits-table", str(d)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(base + ["--fits-table", "-"]) == 2
    assert "not '-'" in capsys.readouterr().err
    assert main(base + ["--ecsv", "-", "--json", "-"]) == 2
    for opt in ("--wcs", "--write-fits", "--fits-table"):
        assert main(["solve", str(field / "field.png"), "--fov-deg", "10", opt, str(d)]) == 2
        assert "is a folder" in capsys.readouterr().err
    assert list(d.iterdir()) == []


def test_wcs_of_an_unsolved_frame_is_not_written(field, tmp_path, capsys):
    out = tmp_path / "w.fits"
    rc = main(["solve", str(field / "field.png"), "--fov-deg", "10", "--wcs", str(out), "--write-fits",
               str(tmp_path / "f.fits"), "--ecsv", str(tmp_path / "s.ecsv")])
    assert rc == 1
    err = capsys.readouterr().err
    assert "not written: the frame is not solved" in err and "--wcs" in err
    assert not out.exists() and not (tmp_path / "f.fits").exists()
    t = Table.read(tmp_path / "s.ecsv")  # the detections are still written, without sky positions
    assert np.all(np.isnan(t["ra_deg"])) and np.all(t["cat_id"] == -1)


def test_bad_aberration_options(field, capsys):
    base = ["solve", str(field / "field.png"), "--fov-deg", "10"]
    for v, msg in (("nan,0,0", "finite"), ("3e5,0,0", "speed of light"), ("1,2", "three numbers")):
        assert main(base + ["--observer-velocity", v]) == 2
        assert msg in capsys.readouterr().err
    assert main(base + ["--aberration"]) == 2  # no epoch in the name, none given
    assert "epoch" in capsys.readouterr().err
    assert main(base + ["--aberration", "--epoch", "nan"]) == 2
    assert main(["solve", str(field / "field.png"), str(field / "field.png"), "--wcs", "x.fits"]) == 2


@pytest.mark.realdata
def test_solve_real_frame_writes_wcs_fits_and_tables(real_dir, tmp_path, capsys):
    from astropy.io import fits
    from astropy.wcs import WCS, FITSFixedWarning

    frame = real_dir / FRAME
    rc = main(["solve", str(frame), "--fov-deg", "11.4", "--wcs", str(tmp_path / "w.fits"), "--write-fits",
               str(tmp_path / "f.fits"), "--fits-table", str(tmp_path / "s.fits"), "--csv", str(tmp_path / "s.csv")])
    assert rc == 0
    capsys.readouterr()
    assert fits_layout(tmp_path / "w.fits") == "header" and fits_layout(tmp_path / "f.fits") == "image"
    stars = Table.read(tmp_path / "s.fits")
    m = stars[np.flatnonzero(stars["cat_id"] >= 0)]
    assert len(m) >= 12 and stars.unit("ra_deg") == "deg"
    with fits.open(tmp_path / "f.fits") as hdul:
        w = WCS(hdul[0].header)
        assert hdul[0].data.shape == (768, 1024)
    with fits.open(tmp_path / "w.fits") as hdul, warnings.catch_warnings():
        warnings.simplefilter("ignore", FITSFixedWarning)  # NAXIS = 0 in a header-only file
        w2 = WCS(hdul[0].header)
    for wcs in (w, w2):
        ra, dec = wcs.all_pix2world(m["x"], m["y"], 0)
        np.testing.assert_allclose(ra, m["ra_deg"], atol=1e-7)
        np.testing.assert_allclose(dec, m["dec_deg"], atol=1e-7)
    # the CSV and the FITS table agree
    csv = Table.from_csv(tmp_path / "s.csv")
    np.testing.assert_array_equal(csv["ra_deg"], stars["ra_deg"])
    # a second run may replace its own outputs, but --wcs may not replace the FITS frame
    assert main(["solve", str(frame), "--fov-deg", "11.4", "--wcs", str(tmp_path / "f.fits")]) == 2
    assert main(["solve", str(frame), "--fov-deg", "11.4", "--wcs", str(tmp_path / "w.fits")]) == 0
