"""The pipeline settings (startrack.pipeline.PipelineSettings): defaults, checks, process_frame keywords."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from startrack.errors import ParameterError
from startrack.pipeline import PipelineSettings, process_frame, process_frames, solve_frame


def test_fields_are_process_frame_keywords_with_the_same_defaults():
    params = inspect.signature(process_frame).parameters
    fields = {f.name: f.default for f in dataclasses.fields(PipelineSettings)}
    per_frame = {"frame", "predicted", "truth", "mask"}
    assert set(fields) == set(params) - per_frame
    for name, default in fields.items():
        assert params[name].default == default, name


def test_values_are_checked_and_normalised_once():
    s = PipelineSettings(roi=5.0, sigma_psf=[0.6, 0.8], threshold=4, gain_e_per_adu=2, read_noise_e=3, saturation=4095)
    assert s.roi == 5 and isinstance(s.roi, int)
    assert s.sigma_psf == (0.6, 0.8)
    assert s.threshold == 4.0 and s.gain_e_per_adu == 2.0 and s.read_noise_e == 3.0 and s.saturation == 4095.0
    assert PipelineSettings(sigma_psf=np.float32(0.5)).sigma_psf == pytest.approx(0.5)
    assert PipelineSettings(sigma_psf="auto").sigma_psf == "auto"
    assert PipelineSettings().estimator_name == "cog_lut"
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.roi = 3


@pytest.mark.parametrize(
    "kw,name",
    [
        (dict(mode="track"), "`mode`"),
        (dict(background="median"), "`background`"),
        (dict(roi=4), "`roi`"),
        (dict(roi=1), "`roi`"),
        (dict(threshold=-1), "`threshold`"),
        (dict(gain_e_per_adu=0), "`gain_e_per_adu`"),
        (dict(read_noise_e=-1.0), "`read_noise_e`"),
        (dict(sigma_psf="fit"), "`sigma_psf`"),
        (dict(sigma_psf=(0.5, -1.0)), "`sigma_psf`"),
        (dict(search_radius=0), "`search_radius`"),
        (dict(edge_margin=-1), "`edge_margin`"),
        (dict(match_radius=0.0), "`match_radius`"),
    ],
)
def test_bad_settings_name_themselves(kw, name):
    with pytest.raises(ParameterError, match=name):
        PipelineSettings(**kw)
    with pytest.raises(ParameterError, match=name):
        process_frame(np.zeros((0, 0)), estimator="cog", **kw)  # checked before the frame is looked at


def test_process_frames_checks_the_settings_before_any_frame():
    with pytest.raises(ParameterError, match="`roi`"):
        process_frames(["/nonexistent/frame.png"], roi=2)
    with pytest.raises(TypeError):
        process_frames([np.zeros((8, 8))], truth=None)


def test_solve_frame_resolves_sigma_auto_like_the_pipeline():
    with pytest.raises(ParameterError, match="`sigma_psf`"):
        solve_frame(np.zeros((32, 32)), 10.0, sigma_psf="fit")
    with pytest.raises(ParameterError, match="`sigma_psf`"):
        solve_frame(np.zeros((32, 32)), 10.0, sigma_psf=-0.5)
