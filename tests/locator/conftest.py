"""Shared fixtures of the locator tests: the paper rig's twin and a calibrated camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.pose import Pose


@pytest.fixture(scope="session")
def twin(default_pattern):
    from spiralpos.twin import Twin

    return Twin(default_pattern)


@pytest.fixture(scope="session")
def camera_calibration(twin, default_pattern):
    """The camera calibrated on 6 frames at known poses (away from the test poses): the
    model and the report of its fit."""
    from spiralpos.calibration import fit_camera
    from spiralpos.locator import CameraInfo

    rng = np.random.default_rng(424242)
    frames, poses = [], []
    for _ in range(6):
        pose = Pose(rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), 0.0052)
        frames.append(twin.render(pose, rng).image)
        poses.append(pose)
    return fit_camera(frames, poses, default_pattern, CameraInfo(scale_mm_per_px=0.0052))


@pytest.fixture(scope="session")
def calibrated_camera(camera_calibration):
    """Lattice offsets calibrated on 6 frames at known poses (away from the test poses)."""
    return camera_calibration.camera


@pytest.fixture(scope="session")
def calibrated_response(twin, default_pattern):
    """The screen response fitted to 4 noisy frames at known poses (a sparse grid, for speed)."""
    from spiralpos.calibration.screen_response import calibrate_screen_response

    from locator_views import random_views

    frames, poses = random_views(twin, np.random.default_rng(5150), 4)
    return calibrate_screen_response(frames, poses, default_pattern, step=4)
