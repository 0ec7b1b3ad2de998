"""Both peer pipelines on twin frames: a pose within tolerance, and no_fix without tags."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from spiralpos.errors import ConfigError, FrameError
from spiralpos.peers import AprilTagLocator, CharucoLocator, peer_preset
from spiralpos.pose import Pose
from spiralpos.twin import Twin

# Tolerances (twin at the default rig: 5.2 um/px, blur 1.5 px, 8-bit noise).  Both peers
# see the LCD's RGB stripes as a shift of every lit edge: a bias of about 2.5 um in x,
# the same for every view (benchmarks/peers.py measures it); the scatter about it is
# about 0.1 um (ChArUco) and 0.5 um (AprilTag) per axis.  The tolerance covers bias plus
# five times the scatter.
POS_TOL_UM = {"apriltag": 6.0, "charuco": 3.5}
THETA_TOL_RAD = {"apriltag": 2e-3, "charuco": 1e-3}
LOCATORS = {"apriltag": AprilTagLocator, "charuco": CharucoLocator}


@pytest.fixture(scope="module")
def peers():
    out = {}
    for kind, cls in LOCATORS.items():
        pat = peer_preset(kind)
        out[kind] = (pat, Twin(pat), cls(pat))
    return out


POSES = [Pose(30.31, 20.17, 0.4, 0.0052), Pose(71.0, 9.3, -2.6, 0.0049), Pose(12.2, 41.0, 1.57, 0.0055)]


@pytest.mark.parametrize("kind", ["apriltag", "charuco"])
@pytest.mark.parametrize("pose", POSES, ids=["mid", "right-top", "left-bottom"])
def test_twin_frame_gives_the_pose(peers, kind, pose, rng):
    pat, twin, loc = peers[kind]
    fix = loc.locate(twin.render(pose, rng).image)
    assert fix.status == "ok", fix.reason
    err_um = math.hypot(fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm) * 1e3
    assert err_um < POS_TOL_UM[kind]
    assert abs(math.remainder(fix.theta_rad - pose.theta_rad, 2 * math.pi)) < THETA_TOL_RAD[kind]
    assert fix.scale_mm_per_px == pytest.approx(pose.scale_mm_per_px, rel=5e-3)
    assert fix.n_points >= 3 and fix.rms_residual_px < 2.0


@pytest.mark.parametrize("kind", ["apriltag", "charuco"])
def test_views_without_the_pattern_are_no_fix(peers, kind, rng):
    pat, twin, loc = peers[kind]
    off_screen = twin.render(Pose(-20.0, -20.0, 0.3), rng).image  # the dark bezel
    spiral = Twin(__import__("spiralpos").pattern_preset("default")).render(Pose(30.0, 20.0, 0.3), rng).image
    for frame in (
        off_screen,
        spiral,
        np.zeros((1024, 1280), np.uint8),
        np.full((1024, 1280), 255, np.uint8),
        rng.integers(0, 256, (1024, 1280), dtype=np.uint8),
    ):
        fix = loc.locate(frame)
        assert fix.status == "no_fix" and fix.reason and math.isnan(fix.x_mm)


@pytest.mark.parametrize("kind", ["apriltag", "charuco"])
def test_colour_and_16_bit_frames(peers, kind, rng):
    import cv2

    pat, twin, loc = peers[kind]
    img = twin.render(POSES[0], rng).image
    a = loc.locate(img)
    b = loc.locate(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    c = loc.locate(img.astype(np.uint16) * 16)
    assert a.ok and b.ok and c.ok
    assert (b.x_mm, b.y_mm) == pytest.approx((a.x_mm, a.y_mm), abs=1e-9)
    assert (c.x_mm, c.y_mm) == pytest.approx((a.x_mm, a.y_mm), abs=2e-3)


def test_malformed_frames_and_options_raise_spiralpos_errors(peers):
    loc = peers["apriltag"][2]
    for bad in (
        [[1, 2], [3, 4]],
        np.zeros((0, 5), np.uint8),
        np.zeros((4, 4), np.uint8),
        np.zeros((10, 10, 2), np.uint8),
        np.full((20, 20), np.nan),
        np.zeros((20, 20), bool),
        np.full((20, 20), -1.0),
    ):
        with pytest.raises(FrameError):
            loc.locate(bad)
    with pytest.raises(ConfigError):
        AprilTagLocator(peer_preset("charuco"))
    with pytest.raises(ConfigError):
        CharucoLocator(peer_preset("charuco"), downscale=0)
    with pytest.raises(ConfigError):
        CharucoLocator(peer_preset("charuco"), blur=3)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(arrays(st.sampled_from([np.uint8, np.uint16, np.float32]), st.tuples(st.integers(1, 300), st.integers(1, 300))))
def test_arbitrary_arrays_are_no_fix_or_frame_error(peers, frame):
    for kind in ("apriltag", "charuco"):
        try:
            fix = peers[kind][2].locate(frame)
        except FrameError:
            continue
        assert fix.status == "no_fix"


@pytest.mark.parametrize("shape", [(8, 8), (8, 300), (9, 11), (20, 20), (79, 81)])
def test_tiny_frames_are_no_fix(peers, shape, rng):
    # pupil-apriltags itself crashes on an image of 2 x 2 px: such images never reach it
    frame = rng.integers(0, 256, shape, dtype=np.uint8)
    for kind in ("apriltag", "charuco"):
        assert peers[kind][2].locate(frame).status == "no_fix"
