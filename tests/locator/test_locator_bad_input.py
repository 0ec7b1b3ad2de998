"""Bad input: a FrameError with one clear line, or no_fix with a reason; never ok, never a crash."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from spiralpos.errors import ConfigError, FrameError, SpiralposError
from spiralpos.locator import CameraInfo, locate
from spiralpos.locator.models.camera import Readout
from spiralpos.pose import Pose

CAM = CameraInfo(scale_mm_per_px=0.0052)
# the same camera read out row by row (its lattice refined with the readout's slopes too)
CAMS = pytest.mark.parametrize(
    "cam",
    [CAM, CameraInfo(scale_mm_per_px=0.0052, readout=Readout(rolling_shutter=True))],
    ids=["global-shutter", "rolling-shutter"],
)


def _no_fix_or_frame_error(frame, pattern, cam=CAM):
    try:
        fix = locate(frame, pattern, cam)
    except FrameError as exc:
        assert str(exc) and "\n" not in str(exc)
        return None
    assert fix.status == "no_fix" and fix.reason
    return fix


@pytest.mark.parametrize(
    "frame",
    [
        None,
        "frame.png",
        [[1, 2], [3, 4]],
        np.zeros((0, 0), np.uint8),
        np.zeros((1, 1), np.uint8),
        np.zeros((100, 100), np.float32),
        np.full((100, 100), np.nan),
        np.zeros((100, 100), bool),
        np.zeros((100, 100, 4), np.uint8),
        np.zeros((100,), np.uint8),
        np.zeros((10, 10, 10, 3), np.uint8),
    ],
)
def test_not_an_image(default_pattern, frame):
    with pytest.raises(FrameError):
        locate(frame, default_pattern, CAM)


def test_enormous_frame_is_refused_at_once(default_pattern):
    big = np.broadcast_to(np.zeros(1, np.uint8), (20000, 20000))
    with pytest.raises(FrameError):
        locate(big, default_pattern, CAM)


@CAMS
@pytest.mark.parametrize("value, dtype", [(0, np.uint8), (255, np.uint8), (65535, np.uint16), (128, np.uint8)])
def test_uniform_frames(default_pattern, value, dtype, cam):
    _no_fix_or_frame_error(np.full((512, 640), value, dtype), default_pattern, cam)


@CAMS
def test_pure_noise(default_pattern, rng, cam):
    _no_fix_or_frame_error(rng.integers(0, 256, (1024, 1280), dtype=np.uint8), default_pattern, cam)


@CAMS
def test_something_else(default_pattern, rng, cam):
    """A photograph of something else: blobs and a checkerboard."""
    img = np.kron((np.indices((16, 20)).sum(axis=0) % 2) * 200 + 20, np.ones((64, 64))).astype(np.uint8)
    import cv2

    cv2.circle(img, (600, 500), 180, 0, -1)
    img = cv2.GaussianBlur(img, (9, 9), 3)
    _no_fix_or_frame_error(img, default_pattern, cam)


@CAMS
def test_frame_of_a_different_pattern(default_pattern, rng, cam):
    """The paper's one-arm pattern, seen far out where the default design has 15 arms."""
    from spiralpos.presets import pattern_preset
    from spiralpos.twin import Twin

    other = pattern_preset("paper")
    img = Twin(other).render(Pose(80.0, 40.0, 0.4, 0.0052), rng).image
    fix = _no_fix_or_frame_error(img, default_pattern, cam)
    assert fix is None or not fix.ok


def test_bad_method_and_pattern(default_pattern):
    with pytest.raises(ConfigError):
        locate(np.zeros((100, 100), np.uint8), default_pattern, method="magic")
    with pytest.raises(SpiralposError):
        locate(np.zeros((100, 100), np.uint8), "/nonexistent/pattern.json")


@CAMS
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    frame=hnp.arrays(
        dtype=st.sampled_from([np.uint8, np.uint16]),
        shape=st.tuples(st.integers(64, 160), st.integers(64, 160)),
        elements=st.integers(0, 255),
    )
)
def test_random_small_frames_never_ok(default_pattern, frame, cam):
    _no_fix_or_frame_error(frame, default_pattern, cam)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.one_of(
        hnp.arrays(
            dtype=st.sampled_from([np.float32, np.float64, np.int32, np.int8, np.complex64]),
            shape=st.tuples(st.integers(1, 80), st.integers(1, 80)),
        ),
        hnp.arrays(dtype=np.uint8, shape=st.tuples(st.integers(0, 63), st.integers(0, 200))),
        hnp.arrays(
            dtype=np.uint8, shape=st.tuples(st.integers(64, 80), st.integers(64, 80), st.sampled_from([2, 4, 5]))
        ),
    )
)
def test_wrong_dtype_or_shape_raises_frame_error(default_pattern, frame):
    with pytest.raises(FrameError):
        locate(frame, default_pattern, CAM)


def test_a_few_lit_pixels_in_a_black_frame(default_pattern):
    """Found by the property test above (CI, 2026-12-18): a black 101 x 64 uint16 frame with 7
    lit pixels made the lattice search return a period of 7e23 px, and the front end's blur
    a kernel size no int holds (an OpenCV error, not a no_fix)."""
    frame = np.zeros((64, 101), np.uint16)
    for (r, c), v in zip(
        ((0, 0), (4, 68), (5, 41), (9, 5), (11, 22), (12, 2), (45, 93)), (7, 131, 9, 152, 194, 211, 42)
    ):
        frame[r, c] = v
    _no_fix_or_frame_error(frame, default_pattern)
    _no_fix_or_frame_error(frame.astype(np.uint8), default_pattern)


@CAMS
def test_a_uniform_frame_with_a_few_dark_pixels_on_top(default_pattern, cam):
    """Found by the property test above (2026-12-18 evening): a 136 x 104 frame at 228 with 14
    dark pixels in its top two rows made 20 edge points, a spiral-only fix by the marker
    (ok, sigma 1.2 mm), because the mask test, with fewer than 50 decisive points in a view
    that lies within two line widths of a zone's start, had passed as full agreement."""
    frame = np.full((136, 104), 228, np.uint8)
    for (r, c), v in zip(
        (
            (0, 0),
            (0, 1),
            (0, 7),
            (0, 9),
            (0, 20),
            (0, 28),
            (0, 48),
            (0, 52),
            (1, 9),
            (1, 20),
            (1, 28),
            (1, 40),
            (1, 60),
            (1, 61),
        ),
        (0, 196, 59, 140, 72, 52, 0, 156, 1, 0, 198, 137, 0, 1),
    ):
        frame[r, c] = v
    _no_fix_or_frame_error(frame, default_pattern, cam)
