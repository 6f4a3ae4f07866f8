"""Damaged LUT files and wrong arguments to load_lut: each a one-line CalibrationError or ParameterError."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from startrack.errors import CalibrationError, ParameterError
from startrack.lut import CALIB_DIR, load_lut, load_lut_family


@pytest.fixture()
def copy(tmp_path):
    """Copy the shipped family ``cog_roi3`` to ``tmp_path/<name>.{npz,json}``; returns the stem."""

    def make(name="lut"):
        for suffix in (".npz", ".json"):
            shutil.copy(CALIB_DIR / f"cog_roi3{suffix}", tmp_path / f"{name}{suffix}")
        return tmp_path / name

    return make


def _one_line_error(cls, fn, *must_contain):
    with pytest.raises(cls) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg, msg
    for s in must_contain:
        assert s in msg, (s, msg)
    return msg


def _edit_header(stem, **changes):
    js = stem.with_suffix(".json")
    header = json.loads(js.read_text())
    header.update(changes)
    js.write_text(json.dumps(header))


def test_flipped_bytes_anywhere_in_the_npz_give_a_calibration_error_or_the_same_table(copy):
    ref = load_lut(CALIB_DIR / "cog_roi3", sigma_psf=0.6)
    stem = copy("flip")
    npz = stem.with_suffix(".npz")
    raw = npz.read_bytes()
    outcomes = {"error": 0, "same": 0}
    for pos in np.linspace(0, len(raw) - 1, 160).astype(int):
        b = bytearray(raw)
        b[pos] ^= 0xFF
        npz.write_bytes(bytes(b))
        try:
            lut = load_lut(stem, sigma_psf=0.6)
        except CalibrationError as exc:
            assert "\n" not in str(exc) and str(stem) in str(exc)
            outcomes["error"] += 1
        else:  # a byte the reader does not use (zip padding, an unused header field): the table is intact
            np.testing.assert_array_equal(lut.measured, ref.measured)
            outcomes["same"] += 1
    assert outcomes["error"] > 100  # most of the file is compressed data covered by the checksum


def test_flipped_byte_in_the_compressed_data_is_not_a_zlib_error(copy):
    stem = copy("z")
    npz = stem.with_suffix(".npz")
    b = bytearray(npz.read_bytes())
    b[100] ^= 0xFF  # inside the first member's deflate stream
    npz.write_bytes(bytes(b))
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "z.npz", "corrupt")


@pytest.mark.parametrize("value", ["abc", None, 5, ["sha256"], {"value": 5}, {"algorithm": "md5", "value": "ab"}])
def test_malformed_checksum_entry(copy, value):
    stem = copy("ck")
    _edit_header(stem, checksum=value)
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "ck.json", "`checksum`")


@pytest.mark.parametrize("value", [[1, 2], "text", 3])
def test_meta_that_is_not_an_object(copy, value):
    stem = copy("meta")
    _edit_header(stem, meta=value)
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "meta.json", "`meta`")


@pytest.mark.parametrize(("key", "value"), [("kind", ["lut"]), ("kind", "table"), ("roi", "3"), ("roi", None),
                                            ("roi", True), ("estimator", 5), ("version", True), ("version", "1")])
def test_header_entries_of_the_wrong_type(copy, key, value):
    stem = copy("h")
    _edit_header(stem, **{key: value})
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "h.json", key)


def test_json_that_is_a_directory(tmp_path):
    (tmp_path / "d.json").mkdir()
    shutil.copy(CALIB_DIR / "cog_roi3.npz", tmp_path / "d.npz")
    _one_line_error(CalibrationError, lambda: load_lut(tmp_path / "d", sigma_psf=0.6), "d.json", "directory")


def test_npz_that_is_a_directory(tmp_path):
    (tmp_path / "d.npz").mkdir()
    shutil.copy(CALIB_DIR / "cog_roi3.json", tmp_path / "d.json")
    _one_line_error(CalibrationError, lambda: load_lut(tmp_path / "d", sigma_psf=0.6), "d.npz", "directory")


@pytest.mark.parametrize("cut", [0, 1, 0.5, -1])
def test_truncated_npz(copy, cut):
    stem = copy("t")
    npz = stem.with_suffix(".npz")
    raw = npz.read_bytes()
    n = int(len(raw) * cut) if isinstance(cut, float) else (len(raw) + cut if cut < 0 else cut)
    npz.write_bytes(raw[:n])
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "t.npz", "truncated or corrupt")


@pytest.mark.parametrize(("content", "what"), [(b"{not json", "not valid JSON"), (b"\xff\xfe\x00binary", "UTF-8"),
                                               (b"", "not valid JSON"), (b"[1, 2]", "not a startrack LUT file")])
def test_json_that_is_not_json(copy, content, what):
    stem = copy("j")
    stem.with_suffix(".json").write_bytes(content)
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "j.json", what)


@pytest.mark.parametrize("given", ["stem", ".json", ".npz"])
def test_missing_npz_next_to_a_json(copy, given):
    stem = copy("m")
    stem.with_suffix(".npz").unlink()
    arg = stem if given == "stem" else stem.with_suffix(given)
    _one_line_error(CalibrationError, lambda: load_lut(arg, sigma_psf=0.6), "m.npz", "missing")


def test_missing_json_next_to_an_npz(copy):
    stem = copy("m")
    stem.with_suffix(".json").unlink()
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "m.json", "missing")


def test_npz_of_text_or_object_arrays(copy):
    stem = copy("s")
    npz = stem.with_suffix(".npz")
    np.savez(npz, true=np.array(["a"]), measured=np.array(["b"]), sigma=np.array(["c"]))
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "s.npz", "real numbers")
    np.savez(npz, true=np.array([object()], dtype=object), measured=np.zeros(1), sigma=np.zeros(1))
    _one_line_error(CalibrationError, lambda: load_lut(stem, sigma_psf=0.6), "s.npz", "corrupt")


@pytest.mark.parametrize("value", [None, 3, 3.5, b"cog_roi3", ["cog_roi3"]])
def test_load_lut_of_a_non_path(value):
    for fn in (load_lut, load_lut_family):
        _one_line_error(ParameterError, lambda fn=fn: fn(value), "`path_or_name`", type(value).__name__)


@pytest.mark.parametrize("value", ["", "   "])
def test_load_lut_of_an_empty_name(value):
    _one_line_error(ParameterError, lambda: load_lut(value), "`path_or_name`", "empty", "cog_roi3")


@pytest.mark.parametrize("value", ["/", ".", "x" * 300])
def test_load_lut_of_a_path_that_cannot_be_a_lut(value):
    _one_line_error(CalibrationError, lambda: load_lut(value), "neither a LUT file")


@pytest.mark.parametrize("value", ["x", "0.6", [0.6], True, {"sigma": 0.6}])
def test_load_lut_sigma_psf_of_the_wrong_type(value):
    _one_line_error(ParameterError, lambda: load_lut("cog_roi3", sigma_psf=value), "`sigma_psf`", repr(value))
    _one_line_error(ParameterError, lambda: load_lut_family("cog_roi3").lut(value), "`sigma_psf`")


def test_sigma_psf_off_the_grid_stays_a_calibration_error():
    for value in (float("nan"), -1.0, 0.61, np.float32(7.0)):
        _one_line_error(CalibrationError, lambda v=value: load_lut("cog_roi3", sigma_psf=v), "not on the grid")
    lut = load_lut("cog_roi3", sigma_psf=np.float64(0.6))  # numpy numbers are numbers
    assert lut.psf == {"type": "PixelGaussian", "sigma": 0.6}
