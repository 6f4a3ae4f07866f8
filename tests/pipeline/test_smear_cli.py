"""``startrack process --smear-px DX DY|auto`` (through startrack.cli.main)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from streaks_util import streak_frame

from startrack.cli import main

XY = np.array([[60.2, 50.4], [140.7, 120.1], [30.0, 130.0]])


@pytest.fixture(scope="module")
def streaked(tmp_path_factory):
    d = tmp_path_factory.mktemp("streaks")
    f = streak_frame((180, 200), XY, 20000.0, (10.0, 4.0), 0.6, rng=3)
    path = d / "streaks.png"
    cv2.imwrite(str(path), np.clip(np.round(f), 0, 65535).astype(np.uint16))
    return path


@pytest.mark.parametrize("smear", [["10", "4"], ["auto"]])
def test_smear_px_finds_the_streaks(streaked, capsys, smear):
    rc = main(["process", str(streaked), "--sigma-psf", "0.6", "--estimator", "cog", "--smear-px", *smear,
               "--json", "-"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_stars"] == 3
    xy = np.array([[s["x"], s["y"]] for s in out["stars"]])
    d = np.hypot(xy[:, None, 0] - XY[None, :, 0], xy[:, None, 1] - XY[None, :, 1]).min(axis=0)
    assert np.all(d < 0.6)  # CoG noise of 20000 e- over the 29 x 29 ROI of "auto": about 0.14 px per axis
    assert {"smear_dx", "smear_dy", "streak_snr"} <= set(out["stars"][0])


@pytest.mark.parametrize("bad, message", [
    (["10"], "takes two numbers DX DY"),
    (["1", "2", "3"], "takes two numbers DX DY"),
    (["fast", "2"], "takes two numbers DX DY"),
    (["nan", "1"], "finite"),
    (["inf", "1"], "finite"),
    (["0", "500"], "longer than the frame"),
])
def test_bad_smear_px_is_a_one_line_error(streaked, capsys, bad, message):
    rc = main(["process", str(streaked), "--sigma-psf", "0.6", "--smear-px", *bad])
    err = capsys.readouterr().err
    assert rc != 0 and message in err and len(err.strip().splitlines()) == 1
