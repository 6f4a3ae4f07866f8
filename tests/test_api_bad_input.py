"""Wrong values and wrong types into the API: a result or a StartrackError naming the parameter, nothing else.

Hypothesis strategies draw frames (every real dtype, any shape down to 0 x 0,
NaN and inf pixels), ROI batches and bad parameter values (strings, None,
NaN, inf, negatives, pairs, dicts, objects); the fixed cases are the ones of
the hardening list.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from startrack import (
    Camera,
    ParameterError,
    ShapeError,
    StartrackError,
    StudyConfig,
    Table,
    crlb,
    get_centroider,
    model_lut,
    process_frame,
    random_stars,
    read_frame,
    render,
    write_frame,
)
from startrack.centroid import estimate_with_flags
from startrack.detector import Detector
from startrack.flags import BAD, Flag
from startrack.psf import Airy, PixelGaussian
from startrack.registry import offer_settings

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# -- strategies ---------------------------------------------------------------------------------------------

#: values no numeric parameter should take silently: wrong types and out-of-range numbers
bad_values = st.one_of(
    st.text(max_size=4),
    st.sampled_from(["5", "5deg", "nan", "", "auto"]),
    st.none(),
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, -1e300, 1e300, 0]),
    st.booleans(),
    st.lists(st.floats(allow_nan=True), min_size=0, max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
    st.just(object()),
    st.just(b"3"),
    st.just(np.array([1.0, 2.0])),
    st.just(1 + 2j),
)

REAL_DTYPES = [np.uint8, np.uint16, np.uint32, np.int16, np.int32, np.float32, np.float64]


@st.composite
def frames(draw, max_side=40):
    """2-D frames of any real dtype, sides 0..max_side, any values of the dtype (NaN and inf for floats)."""
    dtype = np.dtype(draw(st.sampled_from(REAL_DTYPES)))
    shape = draw(st.tuples(st.integers(0, max_side), st.integers(0, max_side)))
    elements = None
    if dtype.kind == "f":
        elements = st.floats(allow_nan=True, allow_infinity=True, width=dtype.itemsize * 8)
    return draw(hnp.arrays(dtype, shape, elements=elements))


@st.composite
def star_frames(draw):
    """A 48 x 48 frame of the renderer with 0-6 stars, as uint16 or float64."""
    n = draw(st.integers(0, 6))
    seed = draw(st.integers(0, 2**16))
    sigma = draw(st.floats(0.45, 1.5))
    stars = random_stars(n, (48, 48), (3e3, 3e4), rng=seed, margin=4)
    frame, _ = render(stars, PixelGaussian(sigma), Detector((48, 48), offset_adu=100), rng=seed)
    return frame if draw(st.booleans()) else frame.astype(np.float64)


@st.composite
def roi_batches(draw):
    """(n, k, k) float ROIs, k in 3, 5, 7, with negative, NaN, inf, zero and huge pixels."""
    k = draw(st.sampled_from([3, 5, 7]))
    n = draw(st.integers(0, 4))
    elements = st.one_of(st.floats(-1e3, 1e5), st.sampled_from([0.0, math.nan, math.inf, -math.inf, 1e300]))
    return draw(hnp.arrays(np.float64, (n, k, k), elements=elements))


#: estimators and the settings they need, for the ROI property
ESTIMATORS = {
    "cog": {}, "cog_lut": {"sigma_psf": 0.7}, "cog_linear": {"sigma_psf": 0.7}, "iwcog": {"sigma_psf": 0.7},
    "cog_threshold": {"threshold": 10.0}, "gauss_regression": {}, "mle": {"sigma_psf": 0.7, "read_noise_e": 10.0},
    "lsq": {"sigma_psf": 0.7}, "ilsqf": {"sigma_psf": 0.7},
}

FRAME = render(random_stars(4, (48, 48), (1e4, 1e4), rng=3, margin=5), PixelGaussian(0.7),
               Detector((48, 48), offset_adu=100), rng=3)[0]

#: process_frame keywords and the value kinds they accept
KEYWORDS = ["threshold", "saturation", "hot_fraction", "gain_e_per_adu", "read_noise_e", "search_radius",
            "edge_margin", "match_radius", "roi", "mode", "background", "camera", "background_options",
            "sigma_psf", "estimator"]


# -- properties ---------------------------------------------------------------------------------------------
@FAST
@given(frame=frames())
def test_any_frame_gives_a_table_or_a_startrack_error(frame):
    # about exceptions only: numpy's RuntimeWarnings on extreme pixel values (overflow, 0 noise) are let pass
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            t = process_frame(frame, estimator="cog")
    except StartrackError:
        return
    assert isinstance(t, Table)
    assert np.all(np.isfinite(t["x"][(np.asarray(t["flags"]) & int(BAD)) == 0]))


@FAST
@given(frame=star_frames(), estimator=st.sampled_from(["cog", "cog_lut", "iwcog", "gauss_regression"]))
def test_rendered_frames_give_finite_positions_on_the_frame(frame, estimator):
    t = process_frame(frame, estimator=estimator, sigma_psf=0.7, saturation=65535)
    good = (np.asarray(t["flags"]) & int(BAD)) == 0
    x, y = np.asarray(t["x"])[good], np.asarray(t["y"])[good]
    assert np.all(np.isfinite(x)) and np.all((x > -1) & (x < 48) & (y > -1) & (y < 48))


@FAST
@given(rois=roi_batches(), name=st.sampled_from(sorted(ESTIMATORS)))
def test_any_roi_batch_gives_rows_and_flags(rois, name):
    est = get_centroider(name, **offer_settings(name, {"roi": rois.shape[-1], **ESTIMATORS[name]}))
    with np.errstate(all="ignore"):
        try:
            xy, flags = estimate_with_flags(est, rois)
        except StartrackError:
            return
    assert xy.shape == (rois.shape[0], 2) and flags.shape == (rois.shape[0],)
    failed = ~np.isfinite(xy).all(axis=1)
    assert np.all(flags[failed] != 0)  # every row without a position says why
    clean = flags == 0
    assert np.all(np.abs(xy[clean]) <= rois.shape[-1] / 2)  # an unflagged estimate lies inside its ROI


@FAST
@given(name=st.sampled_from(KEYWORDS), value=bad_values)
def test_a_bad_process_frame_keyword_is_named(name, value):
    try:
        t = process_frame(FRAME, **{"estimator": "cog", name: value})
    except StartrackError as exc:
        # the registry names an unknown estimator in words: "unknown estimator 'x'; known estimators: ..."
        named = f"`{name}`" in str(exc) or (name == "estimator" and "unknown estimator" in str(exc))
        assert named, (name, value, str(exc))
        return
    except Exception as exc:  # pragma: no cover - the failure this test exists for
        pytest.fail(f"process_frame({name}={value!r}) raised {type(exc).__name__}: {exc}")
    assert isinstance(t, Table)  # a value that is fine (e.g. roi=0 is not; threshold=0 is)


@FAST
@given(value=bad_values)
def test_bad_numbers_into_constructors_are_named(value):
    cases = [
        ("sigma", lambda: PixelGaussian(value)),
        ("wavelength_um", lambda: Airy(value, 8.0, 5.0)),
        ("fov_deg", lambda: Camera.from_fov(value, (64, 64))),
        ("rng", lambda: render(random_stars(2, (32, 32), rng=1), PixelGaussian(0.7), Detector((32, 32)), rng=value)),
        ("n_photons", lambda: crlb(value, 0.7, 10.0)),
        ("sigma_psf", lambda: crlb(1e4, value, 10.0)),
        ("n_nodes", lambda: model_lut("cog", PixelGaussian(0.7), 3, n_nodes=value)),
    ]
    for name, fn in cases:
        try:
            fn()
        except StartrackError as exc:
            assert f"`{name}`" in str(exc), (name, value, str(exc))
        except Exception as exc:  # pragma: no cover
            pytest.fail(f"{name}={value!r} raised {type(exc).__name__}: {exc}")


# -- the fixed cases ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [math.nan, 0, -5.0, math.inf, "65535"])
def test_saturation_must_be_a_finite_level_above_zero(value):
    with pytest.raises(ParameterError, match="`saturation`"):
        process_frame(FRAME, estimator="cog", saturation=value)


def test_saturation_still_flags_saturated_stars():
    t = process_frame(FRAME, estimator="cog", saturation=float(FRAME.max()))
    assert np.any(np.asarray(t["flags"]) & int(Flag.SATURATED))
    t = process_frame(FRAME, estimator="cog", saturation=65535.0)
    assert not np.any(np.asarray(t["flags"]) & int(Flag.SATURATED))


@pytest.mark.parametrize("value", [-0.1, 1.5, math.nan, "0.05"])
def test_hot_fraction_outside_0_1_is_refused(value):
    with pytest.raises(ParameterError, match="`hot_fraction`"):
        process_frame(FRAME, estimator="cog", hot_fraction=value)
    for ok in (0.0, 1.0):
        assert len(process_frame(FRAME, estimator="cog", hot_fraction=ok)) == 4


def test_wrong_types_are_named():
    cases = {
        "threshold": lambda: process_frame(FRAME, estimator="cog", threshold="5"),
        "camera": lambda: process_frame(FRAME, estimator="cog", camera="5deg"),
        "background_options": lambda: process_frame(FRAME, estimator="cog", background_options={"foo": 1}),
        "path": lambda: read_frame(None),
        "rng": lambda: render(random_stars(2, (32, 32), rng=1), PixelGaussian(0.7), Detector((32, 32)), rng="abc"),
        "sigma": lambda: PixelGaussian((0.5, 0.7)),
        "predicted": lambda: process_frame(FRAME, estimator="cog", predicted=[[10.0, 10.0]]),
    }
    for name, fn in cases.items():
        with pytest.raises(StartrackError, match=f"`{name}`"):
            fn()
    with pytest.raises(ParameterError, match="allowed: .*'step'"):
        process_frame(FRAME, estimator="cog", background_options={"foo": 1})
    with pytest.raises(ParameterError, match="allowed: .*'block_size'"):
        process_frame(FRAME, estimator="cog", background="local", background_options={"step": 2, "foo": 1})
    assert len(process_frame(FRAME, estimator="cog", background="local", background_options={"block_size": 16})) == 4


def test_predicted_positions_need_tracking_mode():
    with pytest.raises(ParameterError, match="mode='tracking'"):
        process_frame(FRAME, estimator="cog", mode="acquisition", predicted=np.zeros((1, 2)))
    acq = process_frame(FRAME, estimator="cog")
    trk = process_frame(FRAME, estimator="cog", mode="tracking", predicted=acq.xy())
    np.testing.assert_allclose(trk.xy(), acq.xy(), atol=1e-12)  # same pixels, same ROIs, same estimates


def test_a_camera_for_another_frame_shape_is_refused():
    with pytest.raises(ShapeError, match=r"`camera` was built for frames of shape \(H, W\) = \(64, 48\)"):
        process_frame(FRAME, estimator="cog", camera=Camera.from_fov(10.0, (64, 48)))
    t = process_frame(FRAME, estimator="cog", camera=Camera.from_fov(10.0, FRAME.shape))
    assert "phi_x" in t


def test_write_frame_of_no_pixels_is_refused(tmp_path):
    for shape in [(0, 5), (5, 0), (0, 0)]:
        with pytest.raises(ShapeError, match="`frame` has no pixels"):
            write_frame(tmp_path / "f.png", np.zeros(shape, np.uint16))
    with pytest.raises(StartrackError, match="`frame`"):
        write_frame(tmp_path / "f.fits", np.zeros((4, 4), complex))
    with pytest.raises(StartrackError, match="`path`"):
        write_frame(None, np.zeros((4, 4), np.uint16))
    assert not list(tmp_path.iterdir())


def test_cog_linear_refuses_a_psf_far_wider_than_the_roi():
    with pytest.raises(ParameterError, match=r"`sigma_psf` = 1000000.0 px is too wide .* by 1.5e\+12"):
        get_centroider("cog_linear", sigma_psf=1e6, roi=3)
    est = get_centroider("cog_linear", sigma_psf=1e6)  # without roi: at the first batch
    with pytest.raises(ParameterError, match="too wide"):
        est(np.ones((1, 3, 3)))
    with pytest.raises(ParameterError, match="`sigma_psf` of cog_linear must be a single number"):
        get_centroider("cog_linear", sigma_psf=(0.5, 0.7))
    # inside the range the gain 1 / (1 + F_cut) is applied as before (F_cut = -0.359 at 0.85, paper Sec. 2.4)
    assert get_centroider("cog_linear", sigma_psf=0.85, roi=3).gain_for(3) == pytest.approx(1 / (1 - 0.359), rel=2e-3)
    assert get_centroider("cog_linear", sigma_psf=8.0, roi=3).gain_for(3) < 100


def test_crlb_is_exact_for_any_photon_number():
    """With no pixel noise the bound scales exactly as 1/sqrt(Np); with noise it tends to that bound."""
    ref = crlb(1.0, 0.7, 0.0)
    for n in (1e4, 1e30, 1e200, 1e300):
        assert crlb(n, 0.7, 0.0) == pytest.approx(ref / math.sqrt(n), rel=1e-12)
        assert crlb(n, 0.7, 0.0, average=False) == pytest.approx(crlb(1.0, 0.7, 0.0, average=False) / math.sqrt(n),
                                                                  rel=1e-12)
    assert crlb(1e30, 0.7, 10.0) == pytest.approx(ref / 1e15, rel=1e-12)  # s^2 / Np = 1e-28: shot noise only
    assert crlb(0.0, 0.7, 10.0) == math.inf
    with pytest.raises(ParameterError, match="`n_photons`"):
        crlb(math.inf, 0.7, 10.0)


def test_study_refuses_photon_numbers_beyond_the_renderer():
    with pytest.raises(StartrackError, match="`n_photons` values must be <= 1e\\+15"):
        StudyConfig(n_photons=[1e30])
    assert StudyConfig(n_photons=[1e15]).n_photons == (1e15,)
