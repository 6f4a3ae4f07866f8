"""FITS frames of unusual shapes: no rows, a single plane in a cube, cubes that are not frames."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.errors import FrameError
from startrack.io import read_frame
from startrack.pipeline import process_frame

fits = pytest.importorskip("astropy.io.fits")


def _write(path, data):
    fits.PrimaryHDU(data).writeto(path)
    return path


@pytest.mark.parametrize("shape", [(0, 64), (64, 0), (0, 0)])
def test_fits_frame_without_pixels_reads_and_gives_an_empty_table(tmp_path, shape):
    f = read_frame(_write(tmp_path / "z.fits", np.zeros(shape, np.int16)))
    assert f.shape == shape and f.dtype == np.int16
    t = process_frame(f, sigma_psf=0.7)
    assert len(t) == 0 and np.isnan(t.meta["background_adu"])


def test_cli_process_of_a_fits_frame_without_rows(tmp_path, capsys):
    from startrack.cli import main

    path = _write(tmp_path / "z.fits", np.zeros((0, 64), np.int16))
    assert main(["process", str(path)]) == 0
    assert "0 stars" in capsys.readouterr().out


@pytest.mark.parametrize("shape", [(1, 8, 9), (1, 1, 8, 9)])
def test_single_plane_cube_is_the_frame(tmp_path, shape):
    data = np.arange(72, dtype=">i2").reshape(shape)
    f = read_frame(_write(tmp_path / "c.fits", data))
    assert f.shape == (8, 9) and f.dtype == np.int16
    np.testing.assert_array_equal(f, data.reshape(8, 9))


def test_colour_cube_becomes_grey(tmp_path):
    data = np.stack([np.full((8, 9), v, np.uint8) for v in (30, 60, 90)])
    f = read_frame(_write(tmp_path / "rgb.fits", data))
    assert f.shape == (8, 9) and np.all(f == 60.0)


@pytest.mark.parametrize("shape", [(5, 8, 9), (0, 8, 9), (2, 3, 8, 9)])
def test_cube_that_is_not_a_frame_is_a_frame_error(tmp_path, shape):
    path = _write(tmp_path / "cube.fits", np.zeros(shape, np.int16))
    with pytest.raises(FrameError, match=r"cube\.fits.*-D cube of shape"):
        read_frame(path)
