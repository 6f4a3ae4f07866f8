"""What a command may read and overwrite: startrack.commands.paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from startrack.commands.paths import (
    check_distinct_inputs,
    check_out_dir,
    check_output,
    check_outputs,
    file_kind,
    read_table_input,
)
from startrack.detector import Detector
from startrack.errors import ParameterError
from startrack.io import write_frame
from startrack.lut import model_lut
from startrack.plots import check_figure_path, new_figure, save_figure
from startrack.psf import PixelGaussian
from startrack.rendering import render_field, save_render
from startrack.table import Table


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("kinds")
    det = Detector((24, 32), read_noise_e=3.0, offset_adu=100.0)
    frame, truth, settings = render_field((24, 32), 2, PixelGaussian(0.7), det, 1)
    save_render(d / "f.png", frame, truth, settings)
    write_frame(d / "f.fits", frame)
    write_frame(d / "f.tif", frame)
    model_lut("cog", PixelGaussian(0.6), 3, n_nodes=21).save(d / "lut")
    Table({"x": [1.0], "y": [2.0], "flux_e": [3.0], "peak": [1.0], "roi_x": [1], "roi_y": [2],
           "flags": [0]}).to_csv(d / "stars.csv")
    (d / "stars.json").write_text(json.dumps({"frame": "f.png", "n_stars": 0, "stars": []}))
    (d / "solve.json").write_text(json.dumps({"solved": False, "settings": {}}))
    (d / "other.json").write_text("[1, 2]")
    (d / "notes.txt").write_text("hello\n")
    (d / "empty").write_bytes(b"")
    (d / "blob").write_bytes(bytes(range(256)))
    for ext in ("png", "jpg", "tif", "pdf", "svg", "eps"):
        fig = new_figure((1, 1))
        fig.add_subplot().plot([0, 1])
        save_figure(fig, d / f"fig.{ext}")
    (d / "dir").mkdir()
    return d


@pytest.mark.parametrize("name, kind", [
    ("f.png", "frame"), ("f.fits", "frame"), ("f.tif", "frame"), ("f.json", "render-sidecar"),
    ("f.truth.csv", "truth"), ("lut.npz", "lut-table"), ("lut.json", "lut-json"), ("stars.csv", "stars-csv"),
    ("stars.json", "stars-json"), ("solve.json", "solve-json"), ("other.json", "json"), ("notes.txt", "text"),
    ("empty", "empty"), ("blob", "binary"), ("dir", "directory"), ("missing", "missing"),
    ("fig.png", "figure"), ("fig.jpg", "figure"), ("fig.tif", "figure"), ("fig.pdf", "figure"),
    ("fig.svg", "figure"), ("fig.eps", "figure"),
])
def test_file_kind_from_content(files, name, kind):
    assert file_kind(files / name) == kind


@pytest.mark.parametrize("name, kind, ok", [
    ("stars.csv", "stars-csv", True), ("notes.txt", "stars-csv", True), ("empty", "stars-csv", True),
    ("missing.csv", "stars-csv", True), ("f.truth.csv", "stars-csv", False), ("blob", "stars-csv", False),
    ("f.png", "stars-csv", False), ("lut.npz", "stars-json", False), ("f.json", "stars-json", False),
    ("other.json", "stars-json", True), ("stars.json", "stars-json", True), ("solve.json", "stars-json", False),
    ("fig.png", "figure", True), ("fig.jpg", "figure", True), ("f.png", "figure", False),
    ("notes.txt", "figure", False), ("blob", "figure", True), ("f.png", "frame", True), ("fig.png", "frame", False),
    ("lut.json", "lut-json", True), ("f.json", "lut-json", False), ("f.json", "render-sidecar", True),
])
def test_check_output_refuses_another_kind(files, name, kind, ok):
    if ok:
        check_output(files / name, "--x", kind)
    else:
        with pytest.raises(ParameterError, match="`--x` .* refusing to overwrite it"):
            check_output(files / name, "--x", kind)


def test_check_output_inputs_folders_stdout(files, tmp_path):
    with pytest.raises(ParameterError, match="one of the command's inputs"):
        check_output(files / "stars.csv", "--csv", "stars-csv", inputs=[files / "stars.csv"])
    with pytest.raises(ParameterError, match="is a folder"):
        check_output(files / "dir", "--csv", "stars-csv")
    check_output("-", "--csv", "stars-csv", stdout=True)
    with pytest.raises(ParameterError, match="at most one output may go to stdout"):
        check_outputs([("--csv", "-", "stars-csv", True), ("--json", "-", "stars-json", True)])
    with pytest.raises(ParameterError, match="would both write"):
        check_outputs([("--csv", tmp_path / "a", "stars-csv", False), ("--json", tmp_path / "a", "json", False)])
    with pytest.raises(ParameterError, match="is a file; give a folder"):
        check_out_dir(files / "notes.txt")
    check_out_dir(tmp_path / "new" / "deeper")
    with pytest.raises(ParameterError, match="give each one once"):
        check_distinct_inputs([files / "f.png", files / ".." / files.name / "f.png"], "FRAME")
    copy = tmp_path / "g.png"
    copy.write_bytes((files / "f.png").read_bytes())
    check_distinct_inputs([files / "f.png", copy], "FRAME")  # by path: two files
    with pytest.raises(ParameterError, match="have the same content"):
        check_distinct_inputs([files / "f.png", copy], "FRAME", content=True)


def test_read_table_input(files, tmp_path):
    t = read_table_input(files / "f.truth.csv", "--truth")
    assert len(t) == 2 and np.all(np.isfinite(t["x"]))
    (tmp_path / "nn.csv").write_text("x,y\n1,2\nthree,4\n")
    with pytest.raises(ParameterError, match="column 'x' must hold numbers, got 'three'"):
        read_table_input(tmp_path / "nn.csv", "--truth")
    with pytest.raises(ParameterError, match="lacks required column"):
        read_table_input(files / "notes.txt", "--truth")
    with pytest.raises(ParameterError, match="not a text file"):
        read_table_input(files / "blob", "--truth")
    with pytest.raises(ParameterError, match="no such"):
        read_table_input(tmp_path / "none.csv", "--truth")


def test_check_figure_path():
    assert check_figure_path("a.pdf").suffix == ".pdf"
    assert check_figure_path("noext").name == "noext"  # PNG
    with pytest.raises(ParameterError, match="`--overlay` 'o.txt' has suffix '.txt'"):
        check_figure_path("o.txt", "--overlay")
    with pytest.raises(ParameterError, match="`path` must be a file name"):
        check_figure_path(3)
