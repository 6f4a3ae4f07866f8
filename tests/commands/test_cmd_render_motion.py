"""``startrack render`` with a moving camera (--rate-deg-s, --readout-s) and uniform streaks (--smear-px)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from startrack import io
from startrack.camera import Camera
from startrack.cli import main
from startrack.motion import Exposure, Trajectory, image_streaks
from startrack.rendering import rerender

ALT40 = (172.3689268775693, 57.64932646183326, 303.4219960334409)
SKY = ["render", "--catalog", "bsc5", "--ra-deg", str(ALT40[0]), "--dec-deg", str(ALT40[1]), "--roll-deg",
       str(ALT40[2]), "--fov-deg", "11.4", "--shape", "192", "256", "--mag-limit", "5", "--exposure-s", "0.1"]


def test_sky_field_with_rate_and_rolling_shutter(tmp_path, capsys):
    out = tmp_path / "moving.png"
    rc = main([*SKY, "--rate-deg-s", "0.5", "-1.0", "2.0", "--readout-s", "0.02", "--out", str(out), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["longest_streak_px"] > 1.0 and "streak_cut" in summary
    side = io.read_sidecar(tmp_path / "moving.json")
    assert side["exposure"] == {"length_s": 0.1, "start_s": 0.0, "readout_s": 0.02, "frame_interval_s": None}
    assert side["trajectory"]["rate_deg_s"] == [0.5, -1.0, 2.0] and side["trajectory"]["t0_s"] == 0.05
    assert np.array_equal(rerender(side)[0], io.read_frame(out))
    truth = io.read_truth(tmp_path / "moving.truth.csv")
    cam = Camera.from_fov(11.4, (192, 256))
    tr = Trajectory.constant_rate(ALT40, (0.5, -1.0, 2.0), t0_s=0.05)
    s = image_streaks(cam, tr, Exposure(0.1, readout_s=0.02), truth["ra"], truth["dec"])
    np.testing.assert_allclose(truth["dx"], s["dx"], atol=1e-9)


def test_random_field_with_smear(tmp_path, capsys):
    out = tmp_path / "smear.png"
    rc = main(["render", "--shape", "64", "96", "--stars", "4", "--margin", "15", "--smear-px", "8", "-2",
               "--seed", "2", "--out", str(out)])
    assert rc == 0
    truth = io.read_truth(tmp_path / "smear.truth.csv")
    assert truth["dx"].tolist() == [8.0] * 4 and truth["dy"].tolist() == [-2.0] * 4
    side = io.read_sidecar(tmp_path / "smear.json")
    assert side["smear_px"] == [8.0, -2.0]
    assert np.array_equal(rerender(side)[0], io.read_frame(out))


@pytest.mark.parametrize("extra,needle", [
    (["--rate-deg-s", "nan", "0", "0"], "`rate_deg_s`"),
    (["--rate-deg-s", "0", "0", "0", "--readout-s", "-0.1"], "`readout_s`"),
    (["--readout-s", "0.01"], "`--readout-s`"),
    (["--rate-deg-s", "0", "300", "0"], "longer than the frame"),
    (["--smear-px", "1", "1"], "`--smear-px`"),
])
def test_bad_sky_motion_is_one_line_exit_2(tmp_path, capsys, extra, needle):
    rc = main([*SKY, *extra, "--out", str(tmp_path / "bad.png")])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.glob("bad*"))


def test_wrong_number_of_rates_is_a_parser_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*SKY, "--rate-deg-s", "0", "0", "--out", str(tmp_path / "bad.png")])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1 and "--rate-deg-s" in err


@pytest.mark.parametrize("extra,needle", [
    (["--smear-px", "inf", "0"], "`smear_px`"),
    (["--smear-px", "200", "0"], "longer than the frame"),
    (["--rate-deg-s", "1", "0", "0"], "`--rate-deg-s`"),
])
def test_bad_random_smear_is_one_line_exit_2(tmp_path, capsys, extra, needle):
    rc = main(["render", "--shape", "64", "96", "--stars", "3", *extra, "--out", str(tmp_path / "bad.png")])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.glob("bad*"))
