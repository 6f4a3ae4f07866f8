"""``startrack solve --smear-px``: a streaked catalogue frame solved with the smeared model."""

from __future__ import annotations

import json

import pytest

from startrack.cli import main


@pytest.fixture(scope="module")
def streaked(tmp_path_factory):
    out = tmp_path_factory.mktemp("streak") / "f.png"
    # 1 deg/s about camera y for 0.1 s: about 9 px streaks along x
    rc = main(["render", "--catalog", "bsc5", "--ra-deg", "84", "--dec-deg", "-5", "--fov-deg", "11.4", "--shape",
               "768", "1024", "--rate-deg-s", "0", "1", "0", "--exposure-s", "0.1", "--sigma-psf", "0.7",
               "--out", str(out)])
    assert rc == 0
    return out


def test_streaked_frame_solves_with_smear_auto_and_mle(streaked, capsys):
    capsys.readouterr()
    rc = main(["solve", str(streaked), "--fov-deg", "11.4", "--smear-px", "auto", "--estimator", "mle",
               "--sigma-psf", "0.7", "--json", "-"])
    out = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out)
    assert doc["solved"]
    # the truth: boresight (84, -5) at mid-exposure; a solve good to a few arcsec
    assert abs(doc["ra_deg"] - 84.0) * 3600 < 10 and abs(doc["dec_deg"] + 5.0) * 3600 < 10


def test_bad_smear_px(streaked, capsys):
    assert main(["solve", str(streaked), "--fov-deg", "11.4", "--smear-px", "9", "x"]) == 2
    assert "--smear-px" in capsys.readouterr().err
