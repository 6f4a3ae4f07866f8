"""``startrack sequence render`` and ``startrack sequence track``."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from startrack.cli import main


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli") / "seq"
    rc = main(["sequence", "render", "--ra-deg", "84", "--dec-deg", "-5", "--roll-deg", "30", "--rate-deg-s", "0",
               "0.5", "0", "--frames", "6", "--fps", "10", "--exposure-s", "0.05", "--fov-deg", "11.4", "--shape",
               "768", "1024", "--seed", "2", "--out", str(d)])
    assert rc == 0
    return d


def test_render_then_track_json_and_csv(rendered, tmp_path, capsys):
    capsys.readouterr()
    out_csv = tmp_path / "track.csv"
    rc = main(["sequence", "track", str(rendered), "--fov-deg", "11.4", "--json", "-", "--csv", str(out_csv)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    frames = doc["frames"]
    assert len(frames) == 6 and all(f["solved"] for f in frames)
    assert [f["mode"] for f in frames][:2] == ["lost_in_space", "lost_in_space"]
    assert frames[3]["mode"] == "tracking"
    for key in ("frame", "t_s", "q", "rate_deg_s", "sigma_cross_arcsec", "sigma_roll_arcsec", "n_stars", "time_ms",
                "err_cross_arcsec", "err_roll_arcsec", "err_rate_deg_s"):
        assert key in frames[3]
    assert frames[0]["rate_deg_s"] == [None, None, None]  # JSON null, not a made-up rate
    assert abs(frames[5]["rate_deg_s"][1] - 0.5) < 0.02
    s = doc["summary"]
    assert s["n_false_attitudes"] == 0 and s["fraction_tracked"] > 0.5 and "mean_nees" in s
    with out_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 and rows[3]["mode"] == "tracking" and float(rows[3]["err_cross_arcsec"]) < 20


def test_track_writes_ecsv_and_fits_tables_with_the_csv_values(rendered, tmp_path, capsys):
    pytest.importorskip("astropy")
    from startrack.table import Table

    paths = {fmt: tmp_path / f"track.{fmt}" for fmt in ("csv", "ecsv", "fits")}
    rc = main(["sequence", "track", str(rendered), "--fov-deg", "11.4", "--csv", str(paths["csv"]),
               "--ecsv", str(paths["ecsv"]), "--fits-table", str(paths["fits"])])
    assert rc == 0, capsys.readouterr().err
    ref = Table.read(paths["csv"], format="csv")
    for fmt in ("ecsv", "fits"):
        t = Table.read(paths[fmt], format=fmt)
        assert t.colnames == ref.colnames and len(t) == 6
        assert list(t["mode"]) == list(ref["mode"])
        for c in ("ra_deg", "dec_deg", "roll_deg", "qw", "sigma_cross_arcsec", "err_cross_arcsec"):
            np.testing.assert_allclose(np.asarray(t[c], float), np.asarray(ref[c], float), rtol=1e-12,
                                       equal_nan=True)
        assert t["n_stars"].dtype.kind == "i" and t["solved"].dtype == bool


def test_track_files_need_fps(rendered, capsys):
    files = sorted(str(p) for p in rendered.glob("frame_*.png"))
    assert main(["sequence", "track", *files[:3], "--fov-deg", "11.4"]) == 2
    assert "fps" in capsys.readouterr().err
    assert main(["sequence", "track", *files[:3], "--fov-deg", "11.4", "--fps", "10", "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["frames"]) == 3 and "err_cross_arcsec" not in doc["frames"][0]


def test_track_refuses_to_overwrite_a_frame(rendered, capsys):
    frame = str(rendered / "frame_0000.png")
    assert main(["sequence", "track", str(rendered), "--fov-deg", "11.4", "--csv", frame]) == 2
    assert "input" in capsys.readouterr().err


def test_render_bad_exposure(tmp_path, capsys):
    rc = main(["sequence", "render", "--ra-deg", "0", "--dec-deg", "0", "--frames", "2", "--fps", "10",
               "--exposure-s", "0.5", "--out", str(tmp_path / "s")])
    assert rc == 2 and "frame interval" in capsys.readouterr().err
    assert not (tmp_path / "s" / "sequence.json").exists()


def test_track_a_missing_folder_or_a_broken_sidecar_is_a_one_line_error(rendered, tmp_path, capsys):
    assert main(["sequence", "track", str(tmp_path / "nothere"), "--fov-deg", "11.4"]) == 2
    assert "no such sequence folder or frame file" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "frame_0000.png").write_bytes((rendered / "frame_0000.png").read_bytes())
    (bad / "sequence.json").write_text("{not json")
    assert main(["sequence", "track", str(bad), "--fov-deg", "11.4"]) == 2
    err = capsys.readouterr().err
    assert "not a sequence sidecar" in err and len(err.strip().splitlines()) == 1


def test_render_more_frames_than_the_disk_holds_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "huge"
    rc = main(["sequence", "render", "--ra-deg", "84", "--dec-deg", "-5", "--roll-deg", "0", "--rate-deg-s", "0", "1",
               "0", "--frames", "1e9", "--fps", "10", "--exposure-s", "0.05", "--fov-deg", "11.4", "--shape", "768",
               "1024", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "`n_frames`=1000000000" in err and "GB free" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
