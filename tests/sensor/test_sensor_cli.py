"""`startrack render` with sensor options: the frame, its sidecar and the defects-and-hits table."""

from __future__ import annotations

import json

import numpy as np
import pytest

from startrack.cli import main
from startrack.io import read_frame
from startrack.rendering import rerender
from startrack.table import Table


def test_render_with_sensor_options_rerenders(tmp_path):
    out = tmp_path / "f.png"
    rc = main(["render", "--shape", "96", "128", "--stars", "5", "--hot-pixels", "1e-3", "--cosmic-rate", "3000",
               "--prnu", "0.01", "--vignetting", "0.2", "--crosstalk", "0.05", "--dead-columns", "1",
               "--sensor-seed", "3", "--out", str(out)])
    assert rc == 0
    side = json.loads((tmp_path / "f.json").read_text())
    assert side["sensor"]["hot_pixels"] == 1e-3 and side["sensor"]["seed"] == 3
    assert side["sensor"]["crosstalk"] == [0.05, 0.05]
    ev = Table.from_csv(tmp_path / "f.sensor.csv")
    assert {"hot", "dead_column", "cosmic"} <= set(ev["kind"])
    frame, _, _ = rerender(side)
    assert np.array_equal(frame, read_frame(out))


def test_render_without_sensor_options_has_no_sensor(tmp_path):
    assert main(["render", "--shape", "32", "32", "--stars", "2", "--out", str(tmp_path / "g.png")]) == 0
    assert "sensor" not in json.loads((tmp_path / "g.json").read_text())
    assert not (tmp_path / "g.sensor.csv").exists()


@pytest.mark.parametrize("opts, text", [
    (["--hot-pixels=-1e-4"], "hot_pixels"),
    (["--prnu", "2"], "prnu"),
    (["--dead-pixels", "1.5"], "dead_pixels"),
    (["--cosmic-rate=-5"], "cosmic_rate"),
    (["--crosstalk-kernel", "0", ".1", "0", ".1", ".7", ".1", "0", ".1", "0"], "sum to 1"),
    (["--crosstalk", "0.1", "--crosstalk-xy", "0.1", "0.1"], "not both"),
])
def test_bad_sensor_options(tmp_path, capsys, opts, text):
    assert main(["render", "--shape", "32", "32", "--stars", "2", "--out", str(tmp_path / "b.png"), *opts]) == 2
    assert text in capsys.readouterr().err


def test_calibrate_model_with_a_pixel_response(tmp_path):
    from startrack.lut import load_lut, model_lut
    from startrack.lut.model import ResponsePSF
    from startrack.psf import PixelGaussian
    from startrack.sensor import PixelResponse

    out = tmp_path / "xt"
    assert main(["calibrate", "model", "--sigma-psf", "0.3", "--roi", "3", "--crosstalk", "0.12", "--nodes", "201",
                 "--out", str(out)]) == 0
    lut = load_lut(str(out) + ".npz")
    ref = model_lut("cog", ResponsePSF(PixelGaussian(0.3), PixelResponse(crosstalk=0.12)), 3, n_nodes=201)
    np.testing.assert_allclose(lut.measured, ref.measured)
    assert main(["calibrate", "model", "--sigma-psf", "0.3", "--crosstalk=-0.1", "--out", str(tmp_path / "b")]) == 2
    assert main(["calibrate", "model", "--sigma-psf", "0.3", "--crosstalk", "0.1", "--crosstalk-xy", "0.1", "0.1",
                 "--out", str(tmp_path / "c")]) == 2
