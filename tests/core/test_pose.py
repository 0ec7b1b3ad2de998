"""The pose convention of the design notes (section 2) is a contract: pin it down."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.errors import ConfigError
from spiralpos.pose import Pose, camera_to_screen_mm, screen_to_camera_px

SHAPE = (1024, 1280)  # H, W


def test_frame_centre_is_the_pose_position():
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    np.testing.assert_allclose(camera_to_screen_mm(pose, [640.0, 512.0], SHAPE), [30.1, 20.2], atol=1e-12)


def test_u_axis_turns_by_theta_into_screen_x():
    theta = 0.7
    pose = Pose(0.0, 0.0, theta, 0.01)
    p = camera_to_screen_mm(pose, [[640.0 + 100, 512.0], [640.0, 512.0 + 100]], SHAPE)
    np.testing.assert_allclose(p[0], [math.cos(theta), math.sin(theta)], atol=1e-12)  # +u
    np.testing.assert_allclose(p[1], [-math.sin(theta), math.cos(theta)], atol=1e-12)  # +v (not mirrored)


def test_top_left_pixel_centre_convention():
    pose = Pose(10.0, 5.0, 0.0, 0.005)
    # pixel (row 0, col 0) has its centre at (u, v) = (0.5, 0.5)
    np.testing.assert_allclose(
        camera_to_screen_mm(pose, [0.5, 0.5], SHAPE),
        [10.0 + 0.005 * (0.5 - 640), 5.0 + 0.005 * (0.5 - 512)],
        atol=1e-12,
    )


@pytest.mark.parametrize("theta", [-3.0, -1.0, 0.0, 0.4, 2.5])
def test_round_trip(rng, theta):
    pose = Pose(float(rng.uniform(0, 80)), float(rng.uniform(0, 40)), theta, float(rng.uniform(0.004, 0.006)))
    uv = rng.uniform(0, 1280, (100, 2))
    back = screen_to_camera_px(pose, camera_to_screen_mm(pose, uv, SHAPE), SHAPE)
    np.testing.assert_allclose(back, uv, atol=1e-9)


def test_pose_validation_and_dict_round_trip():
    with pytest.raises(ConfigError):
        Pose(float("nan"), 0.0)
    with pytest.raises(ConfigError):
        Pose(0.0, 0.0, 0.0, -1.0)
    p = Pose(1.0, 2.0, 3.0, 0.004)
    assert Pose.from_dict(p.to_dict()) == p
