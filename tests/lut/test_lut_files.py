"""LUT files: save and load, the checksum, atomic writes, and refusing broken or foreign files."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from startrack.errors import CalibrationError
from startrack.lut import LUT_FORMAT_VERSION, Lut, load_lut, model_lut
from startrack.lut.files import save_pair
from startrack.psf import PixelGaussian


def test_save_load_roundtrip(tmp_path, model06):
    npz, js = model06.save(tmp_path / "m06")
    assert npz.name == "m06.npz" and js.name == "m06.json"
    for p in (tmp_path / "m06", npz, js, str(npz)):
        back = load_lut(p)
        np.testing.assert_array_equal(back.true, model06.true)
        np.testing.assert_array_equal(back.measured, model06.measured)
        assert (back.estimator, back.roi, back.method, back.psf) == ("cog", 3, "model", model06.psf)
        assert back.settings == model06.settings
    hdr = json.loads(js.read_text())
    assert hdr["version"] == LUT_FORMAT_VERSION and hdr["checksum"]["algorithm"] == "sha256"
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]


def test_truncated_table_is_refused(tmp_path, model06):
    npz, _ = model06.save(tmp_path / "t")
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    with pytest.raises(CalibrationError, match="truncated or corrupt"):
        load_lut(tmp_path / "t")


def test_truncated_metadata_is_refused(tmp_path, model06):
    _, js = model06.save(tmp_path / "t")
    js.write_text(js.read_text()[:40])
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_lut(tmp_path / "t")


def test_edited_table_is_refused(tmp_path, model06):
    npz, _ = model06.save(tmp_path / "e")
    with np.load(npz) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["measured"][1000] += 1e-4  # still monotonic: only the checksum can tell
    np.savez_compressed(npz, **arrays)
    with pytest.raises(CalibrationError, match="checksum mismatch"):
        load_lut(tmp_path / "e")


def test_edited_metadata_is_refused(tmp_path, model06):
    _, js = model06.save(tmp_path / "e")
    hdr = json.loads(js.read_text())
    hdr["roi"] = 5
    js.write_text(json.dumps(hdr))
    with pytest.raises(CalibrationError, match="checksum mismatch"):
        load_lut(tmp_path / "e")


def test_unknown_version_is_refused(tmp_path, model06):
    _, js = model06.save(tmp_path / "v")
    hdr = json.loads(js.read_text())
    hdr["version"] = 99
    js.write_text(json.dumps(hdr))
    with pytest.raises(CalibrationError, match=r"`version` 99.*reads versions \[1\]"):
        load_lut(tmp_path / "v")


def test_missing_and_foreign_files(tmp_path, model06):
    npz, js = model06.save(tmp_path / "x")
    js.unlink()
    with pytest.raises(CalibrationError, match="missing"):
        load_lut(npz)
    with pytest.raises(CalibrationError, match="neither a LUT file"):
        load_lut(tmp_path / "nothing")
    (tmp_path / "y.json").write_text('{"hello": 1}')
    np.savez(tmp_path / "y.npz", a=np.zeros(2))
    with pytest.raises(CalibrationError, match="not a startrack LUT"):
        load_lut(tmp_path / "y")


def test_non_monotonic_table_in_a_valid_file_is_refused(tmp_path):
    # a file with a correct checksum whose table is not invertible (made by hand)
    true = np.linspace(-1, 1, 5)
    meas = np.array([-1.0, -0.2, -0.3, 0.5, 1.0])
    hdr = {"format": "startrack-lut", "version": 1, "kind": "lut", "estimator": "cog", "roi": 3, "meta": {}}
    save_pair(tmp_path / "nm", {"true": true, "measured": meas}, hdr)
    with pytest.raises(CalibrationError, match=r"not strictly increasing between node 1 and node 2"):
        load_lut(tmp_path / "nm")


def test_save_never_leaves_a_half_written_file(tmp_path, model06, monkeypatch):
    old = Lut(model06.true, model06.measured * 1.0, "cog", 3, {"method": "model"})
    old.save(tmp_path / "a")
    before = {p: (tmp_path / p).read_bytes() for p in ("a.npz", "a.json")}
    import startrack.table as table

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(table.os, "replace", boom)
    new = model_lut("cog", PixelGaussian(0.7), 3)
    with pytest.raises(OSError, match="disk full"):
        new.save(tmp_path / "a")
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["a.json", "a.npz"]  # no temporary files left
    assert {p: (tmp_path / p).read_bytes() for p in before} == before  # the old pair is untouched
    load_lut(tmp_path / "a")


def test_half_replaced_pair_is_detected(tmp_path, model06):
    # a crash between the two renames leaves a new .npz beside the old .json: refused, not mixed
    model06.save(tmp_path / "p")
    old_json = (tmp_path / "p.json").read_bytes()
    model_lut("cog", PixelGaussian(0.7), 3).save(tmp_path / "p")
    (tmp_path / "p.json").write_bytes(old_json)
    with pytest.raises(CalibrationError, match="checksum mismatch"):
        load_lut(tmp_path / "p")
