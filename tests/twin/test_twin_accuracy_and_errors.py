"""Residual of the pixel-area integration against a finer reference; bad parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.errors import ConfigError
from spiralpos.pose import Pose
from spiralpos.twin import CameraModel, ScreenModel, SensorModel, Twin, crlb

# (blur sigma px, nodes per axis) -> bound on the max error / local contrast, vs 8 x 8 nodes
# (docs/twin.md states the measured figures; these bounds are 3 x above them)
BOUNDS = {(1.5, 2): 2e-4, (1.0, 2): 7e-4, (1.0, 3): 6e-6, (0.5, 3): 2.5e-4, (0.5, 4): 6e-6}


@pytest.mark.parametrize("sigma_px,nodes", sorted(BOUNDS))
def test_pixel_integration_against_8x8_reference(default_pattern, sigma_px, nodes):
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    ref = Twin(
        default_pattern,
        camera=CameraModel(
            width_px=96, height_px=72, blur_sigma_px=sigma_px, pixel_integration="gauss-legendre", samples_per_px=8
        ),
    ).photons(pose)
    cam = CameraModel(
        width_px=96, height_px=72, blur_sigma_px=sigma_px, pixel_integration="gauss-legendre", samples_per_px=nodes
    )
    got = Twin(default_pattern, camera=cam).photons(pose)
    err = np.abs(got - ref).max() / np.ptp(ref)
    assert err < BOUNDS[(sigma_px, nodes)]


def test_near_axis_alignment_has_no_aliasing_bias(default_pattern):
    # the blur is applied before sampling: a tiny rotation changes the frame smoothly
    twin = Twin(default_pattern, camera=CameraModel(width_px=64, height_px=48))
    a = twin.expected(Pose(30.0, 20.0, 0.0, 0.0052))
    b = twin.expected(Pose(30.0, 20.0, 1e-6, 0.0052))
    assert 0 < np.abs(b - a).max() < 1e-3 * np.ptp(a)


BAD = {
    ScreenModel: [
        ("layout", "pentile"),
        ("fill_x", 0.0),
        ("fill_x", 1.5),
        ("fill_y", float("nan")),
        ("gamma", -1.0),
        ("black_level", 1.0),
        ("backlight_falloff", -0.1),
        ("backlight_gradient_x", 2.0),
        ("stripe_order", "GRB"),
        ("pixel_scatter", 0.6),
        ("scatter_seed", -1),
        ("ambient", 1.0),
    ],
    CameraModel: [
        ("width_px", 0),
        ("height_px", 1.5),
        ("nominal_scale_mm_per_px", 0.0),
        ("blur_sigma_px", -1.0),
        ("defocus_radius_px", float("inf")),
        ("k1", 3.0),
        ("vignetting", 1.0),
        ("samples_per_px", 0),
        ("samples_per_px", 9),
        ("pixel_integration", "midpoint"),
    ],
    SensorModel: [
        ("colour", "cmyk"),
        ("bit_depth", 9),
        ("exposure_photons_per_px", -1.0),
        ("quantum_efficiency", 1.2),
        ("full_well_e", 0.0),
        ("read_noise_e", float("nan")),
        ("dark_offset_dn", 300.0),
        ("gain_dn_per_e", 0.0),
        ("mono_weights", (1.0, 2.0)),
        ("mono_weights", (0.0, 0.0, 0.0)),
        ("colour_matrix", ((1, 0, 0),)),
    ],
}


@pytest.mark.parametrize("cls,field,value", [(c, f, v) for c, lst in BAD.items() for f, v in lst])
def test_bad_parameters_raise_config_error_naming_the_field(cls, field, value):
    with pytest.raises(ConfigError) as exc:
        cls(**{field: value})
    assert exc.value.field.endswith(field)
    assert field in str(exc.value)


@settings(max_examples=60, deadline=None)
@given(
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True), st.integers(), st.text(max_size=3), st.none(), st.booleans()
    )
)
def test_any_bad_blur_is_refused_cleanly(value):
    try:
        cam = CameraModel(blur_sigma_px=value)
    except ConfigError as exc:
        assert exc.field == "camera.blur_sigma_px"
    else:
        assert isinstance(value, (int, float)) and not isinstance(value, bool)
        assert math.isfinite(value) and 0 <= value <= 50 and cam.blur_sigma_px == value


@settings(max_examples=40, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 40), st.text(max_size=3)))
def test_any_bad_bit_depth_or_fill_is_refused_cleanly(value):
    for make, name in (
        (lambda v: SensorModel(bit_depth=v), "sensor.bit_depth"),
        (lambda v: ScreenModel(fill_y=v), "screen_model.fill_y"),
    ):
        try:
            make(value)
        except ConfigError as exc:
            assert exc.field == name


def test_twin_refuses_wrong_arguments(default_pattern, rng):
    twin = Twin(default_pattern, camera=CameraModel(width_px=16, height_px=16))
    with pytest.raises(ConfigError, match="rng"):
        twin.render(Pose(30, 20, 0), 7)
    with pytest.raises(ConfigError, match="pose"):
        twin.render((30, 20, 0), rng)
    with pytest.raises(ConfigError, match=r"twin\.camera"):
        Twin(default_pattern, camera=SensorModel())
    with pytest.raises(ConfigError, match="parameters"):
        crlb(twin, Pose(30, 20, 0), parameters=("x_mm", "z_mm"))


def test_twin_refuses_a_framebuffer_of_the_wrong_shape_or_type(white_pattern):
    class Bad:
        screen = white_pattern.screen
        framebuffer = np.zeros((10, 10), np.uint8)

    with pytest.raises(ConfigError, match=r"pattern\.framebuffer"):
        Twin(Bad())
    Bad.framebuffer = np.zeros((200, 300), np.float64)
    with pytest.raises(ConfigError, match=r"pattern\.framebuffer"):
        Twin(Bad())


@pytest.mark.parametrize(
    "mode,sigma_px,bound",
    [
        ("gaussian", 1.0, 1e-3),
        ("gaussian", 1.5, 3e-4),
        ("gaussian", 2.5, 6e-5),
        ("gaussian-corrected", 0.7, 2e-3),
        ("gaussian-corrected", 1.0, 4e-4),
        ("gaussian-corrected", 1.5, 4e-5),
        ("gaussian-corrected", 2.5, 3e-6),
    ],
)
def test_moment_matched_gaussian_pixel_against_8x8_reference(default_pattern, mode, sigma_px, bound):
    for pose in (Pose(44.2, 24.9, 0.0, 0.0052), Pose(30.1, 20.2, 0.3, 0.0052)):
        cam = CameraModel(
            width_px=96, height_px=72, blur_sigma_px=sigma_px, pixel_integration="gauss-legendre", samples_per_px=8
        )
        ref = Twin(default_pattern, camera=cam).photons(pose)
        got = Twin(
            default_pattern,
            camera=CameraModel(width_px=96, height_px=72, blur_sigma_px=sigma_px, pixel_integration=mode),
        ).photons(pose)
        assert np.abs(got - ref).max() / np.ptp(ref) < bound


def test_default_integration_of_a_bayer_frame_against_the_reference(default_pattern):
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    sen = SensorModel(colour="bayer-gbrg")
    ref = Twin(
        default_pattern,
        sensor=sen,
        camera=CameraModel(width_px=64, height_px=48, pixel_integration="gauss-legendre", samples_per_px=6),
    ).photons(pose)
    got = Twin(default_pattern, sensor=sen, camera=CameraModel(width_px=64, height_px=48)).photons(pose)
    assert np.abs(got - ref).max() / np.ptp(ref) < 4e-5


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(-200, 300),
    y=st.floats(-200, 300),
    th=st.floats(-20, 20),
    s=st.floats(0.001, 0.05),
    colour=st.sampled_from(["mono", "bayer-rggb"]),
    bits=st.sampled_from([8, 12]),
)
def test_any_valid_pose_renders_a_valid_frame(default_pattern, x, y, th, s, colour, bits):
    twin = Twin(
        default_pattern,
        camera=CameraModel(width_px=16, height_px=12),
        sensor=SensorModel(colour=colour, bit_depth=bits),
    )
    r = twin.render(Pose(x, y, th, s), np.random.default_rng(0))
    assert r.raw.shape == (12, 16) and r.raw.dtype == (np.uint8 if bits == 8 else np.uint16)
    assert r.image.shape == ((12, 16, 3) if colour != "mono" else (12, 16))
    assert np.all(np.isfinite(r.clean)) and r.clean.min() >= 0 and r.clean.max() <= 2**bits - 1
