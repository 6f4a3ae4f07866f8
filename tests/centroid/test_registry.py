"""The registry: names, callables, bad calls."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.centroid import CENTROIDERS, get_centroider, register_centroider
from startrack.centroid.corrected import CogLut
from startrack.errors import ParameterError, ShapeError


def test_unknown_name_lists_known_ones():
    with pytest.raises(ParameterError) as exc:
        get_centroider("no_such_estimator")
    for name in ("cog", "cog_lut", "mle", "lsq", "gauss_regression"):
        assert name in str(exc.value)


def test_named_with_settings():
    est = get_centroider("cog_lut", sigma_psf=0.6, roi=3)
    assert isinstance(est, CogLut)
    assert "sigma_psf=0.6" in repr(est) and "roi=3" in repr(est)


def test_unknown_setting_is_a_parameter_error():
    with pytest.raises(ParameterError, match="mle"):
        get_centroider("mle", sigma_psf=0.6, no_such_setting=1)


def test_settings_for_plain_function_rejected():
    with pytest.raises(ParameterError, match="cog"):
        get_centroider("cog", sigma_psf=0.6)


def test_callable_with_wrong_output_shape_rejected():
    est = get_centroider(lambda rois, mask=None: np.zeros((len(rois), 3)))
    with pytest.raises(ShapeError, match=r"\(4, 3\)"):
        est(np.ones((4, 3, 3)))


def test_callable_with_right_output_passes():
    est = get_centroider(lambda rois: np.zeros((len(rois), 2)))
    assert est(np.ones((4, 3, 3))).shape == (4, 2)


def test_register_duplicate_raises_and_overwrite():
    def mine(rois, mask=None):
        return np.zeros((len(rois), 2))

    register_centroider("_test_mine", mine)
    try:
        with pytest.raises(ParameterError, match="_test_mine"):
            register_centroider("_test_mine", lambda rois: rois)
        register_centroider("_test_mine", mine, overwrite=True)
        assert get_centroider("_test_mine") is mine
    finally:
        CENTROIDERS.pop("_test_mine", None)


def test_entry_point_group_is_loaded(monkeypatch):
    """A third-party estimator published in the `startrack.centroiders` group becomes a registered name."""
    from importlib import metadata

    from startrack import registry as _registry

    def third_party(rois, mask=None):
        return np.full((len(rois), 2), 0.25)

    class FakeEntryPoint:
        name = "_test_plugin"

        def load(self):
            return third_party

    calls = []

    def fake_entry_points(group=None):
        calls.append(group)
        return [FakeEntryPoint()] if group == "startrack.centroiders" else []

    monkeypatch.setattr(metadata, "entry_points", fake_entry_points)
    monkeypatch.setattr(_registry, "_ENTRY_POINTS_LOADED", False)
    try:
        est = get_centroider("_test_plugin")
        assert calls == ["startrack.centroiders"]
        np.testing.assert_array_equal(est(np.ones((3, 3, 3))), np.full((3, 2), 0.25))
        assert "_test_plugin" in CENTROIDERS
    finally:
        CENTROIDERS.pop("_test_plugin", None)
