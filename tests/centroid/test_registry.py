"""The registry: names, callables, bad calls."""

from __future__ import annotations

import numpy as np
import pytest

from startrack.centroid import CENTROIDERS, CogLut, get_centroider, register_centroider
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


def test_entry_point_factory_with_settings_and_flags_is_loaded(monkeypatch):
    """An entry point written against the contract: a class taking keyword settings, with ``with_flags``."""
    from importlib import metadata

    from startrack import registry as _registry
    from startrack.centroid import estimate_with_flags
    from startrack.flags import Flag
    from startrack.registry import accepted_settings, offer_settings

    class ThirdParty:
        def __init__(self, *, sigma_psf, offset=0.1):
            self.sigma_psf, self.offset = sigma_psf, offset

        def __call__(self, rois, mask=None):
            return self.with_flags(rois, mask)[0]

        def with_flags(self, rois, mask=None):
            n = len(rois)
            return np.full((n, 2), self.offset), np.full(n, int(Flag.NOT_CONVERGED))

    class FakeEntryPoint:
        name = "_test_plugin_cls"

        def load(self):
            return ThirdParty

    def fake_entry_points(group=None):
        return [FakeEntryPoint()] if group == "startrack.centroiders" else []

    monkeypatch.setattr(metadata, "entry_points", fake_entry_points)
    monkeypatch.setattr(_registry, "_ENTRY_POINTS_LOADED", False)
    try:
        assert accepted_settings("_test_plugin_cls") == (frozenset({"sigma_psf", "offset"}), False)
        assert offer_settings("_test_plugin_cls", {"sigma_psf": 0.6, "roi": 5, "offset": None}) == {"sigma_psf": 0.6}
        est = get_centroider("_test_plugin_cls", sigma_psf=0.6, offset=0.2)
        assert isinstance(est, ThirdParty) and est.sigma_psf == 0.6
        xy, flags = estimate_with_flags(est, np.ones((3, 5, 5)))
        np.testing.assert_array_equal(xy, np.full((3, 2), 0.2))
        np.testing.assert_array_equal(flags, np.full(3, int(Flag.NOT_CONVERGED)))
        with pytest.raises(ParameterError, match="_test_plugin_cls"):
            get_centroider("_test_plugin_cls", sigma_psf=0.6, no_such_setting=1)
    finally:
        CENTROIDERS.pop("_test_plugin_cls", None)


def test_accepted_settings_of_the_built_in_estimators():
    from startrack.registry import accepted_settings

    mle_settings = frozenset({"sigma_psf", "read_noise_e", "background", "tol", "max_iter", "smear_px"})
    assert accepted_settings("mle") == (mle_settings, False)
    assert accepted_settings("cog") == (frozenset(), False)  # a plain estimator function takes none
    assert accepted_settings(CENTROIDERS["lsq"]) == accepted_settings("lsq")
    with pytest.raises(ParameterError, match="known estimators"):
        accepted_settings("no_such_estimator")


def test_accepted_settings_of_factories_and_plain_callables():
    from startrack.registry import accepted_settings

    def factory(*, sigma_psf, **more):
        return lambda rois: np.zeros((len(rois), 2))

    def plain(rois, mask=None):
        return np.zeros((len(rois), 2))

    assert accepted_settings(factory) == (frozenset({"sigma_psf"}), True)
    assert accepted_settings(plain) == (frozenset(), False)
    assert accepted_settings(max) == (frozenset(), False)  # a builtin without a readable signature


def test_offer_settings_passes_only_what_the_estimator_takes():
    from startrack.registry import offer_settings

    known = {"sigma_psf": 0.6, "roi": 5, "read_noise_e": 10.0, "lut": None}
    assert offer_settings("cog", known) == {}
    assert offer_settings("cog_threshold", known) == {"read_noise_e": 10.0}
    assert offer_settings("iwcog", known) == {"sigma_psf": 0.6}
    assert offer_settings("cog_lut", known) == {"sigma_psf": 0.6, "roi": 5}  # None values are left out
    assert offer_settings("mle", known) == {"sigma_psf": 0.6, "read_noise_e": 10.0}


def test_class_names_match_the_registry():
    import startrack.centroid as centroid

    assert not hasattr(centroid, "IWCog") and not hasattr(centroid, "ILSQF")  # one name per estimator
    expected = {
        "cog_threshold": centroid.CogThreshold, "iwcog": centroid.IwCog, "ilsqf": centroid.Ilsqf,
        "lsq": centroid.Lsq, "gauss_regression": centroid.GaussRegression, "mle": centroid.Mle,
        "cog_lut": centroid.CogLut, "cog_linear": centroid.CogLinear, "cog": centroid.cog,
    }
    for name, factory in expected.items():
        assert CENTROIDERS[name] is factory
    assert repr(get_centroider("iwcog", sigma_psf=0.8)).startswith("IwCog(sigma_w=0.8")
