import numpy as np
import pytest

from startrack.errors import ParameterError, ShapeError
from startrack.table import Table, atomic_write_text


def test_columns_and_rows():
    t = Table({"x": [3.0, 1.0, 2.0], "y": [0.0, 1.0, 2.0], "id": [7, 8, 9]})
    assert len(t) == 3 and t.colnames == ["x", "y", "id"]
    s = t.sorted("x")
    np.testing.assert_array_equal(s["id"], [8, 9, 7])
    np.testing.assert_array_equal(t.sorted("x", descending=True)["id"], [7, 9, 8])
    np.testing.assert_array_equal(t[t["x"] > 1.5]["id"], [7, 9])
    np.testing.assert_array_equal(t.xy(), [[3, 0], [1, 1], [2, 2]])


def test_nan_sorts_last():
    t = Table({"f": [np.nan, 2.0, 5.0]})
    np.testing.assert_array_equal(t.sorted("f", descending=True)["f"][:2], [5.0, 2.0])
    assert np.isnan(t.sorted("f")["f"][-1])


def test_unequal_columns_rejected():
    with pytest.raises(ShapeError, match="'y' has length 1"):
        Table({"x": [1, 2], "y": [1]})


def test_csv_round_trip(tmp_path):
    t = Table({"x": [0.1, 1 / 3], "id": [1, 2], "flags": [0, 4]})
    p = tmp_path / "t.csv"
    t.to_csv(p)
    r = Table.from_csv(p, required=("x", "id"))
    np.testing.assert_array_equal(r["x"], t["x"])  # repr(float) round-trips exactly
    assert r["id"].dtype.kind == "i"
    with pytest.raises(ParameterError, match=r"lacks required column\(s\) \['y'\]"):
        Table.from_csv(p, required=("x", "y"))


def test_atomic_write_leaves_no_partial(tmp_path, monkeypatch):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "old")
    import os

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write_text(p, "new")
    assert p.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["a.txt"]


def test_atomic_write_has_normal_permissions(tmp_path):
    import os

    p = tmp_path / "b.txt"
    atomic_write_text(p, "x")
    umask = os.umask(0)
    os.umask(umask)
    assert (p.stat().st_mode & 0o777) == (0o666 & ~umask)
