"""A view near axis alignment whose weak harmonics disagree must still be an honest fix.

At theta 0.012 rad and exactly 15 camera pixels per LCD pitch (the simulated rig's mount),
the view at (67.5005, 27.689) mm has its stripe-axis fundamental about 0.1 um off and its
2nd harmonic 40-55 nm off, while the 3rd harmonic is good to a few nm.  The harmonics'
Birge ratio is 8-10; at the old limit of 8 the locator refused the view on every frame and
a closed loop parked there could not move again (benchmarks/control.py, real locator).
"""

from __future__ import annotations

import numpy as np
import pytest

from spiralpos.calibration import calibrate_camera
from spiralpos.locator import CameraInfo, locate
from spiralpos.pose import Pose

THETA, SCALE = 0.012, 0.0052


@pytest.fixture(scope="module")
def mount_camera(twin, default_pattern):
    """Calibrated as the simulated rig does: 8 frames at the mount's rotation and scale."""
    rng = np.random.default_rng(3)
    w, h = default_pattern.screen.width_mm, default_pattern.screen.height_mm
    xy = rng.uniform((0.3 * w, 0.2 * h), (0.7 * w, 0.8 * h), (8, 2))
    poses = [Pose(float(x), float(y), THETA, SCALE) for x, y in xy]
    frames = [twin.render(p, rng).image for p in poses]
    return calibrate_camera(frames, poses, default_pattern, CameraInfo(scale_mm_per_px=SCALE))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("xy", [(67.5005, 27.689), (67.4, 27.7)])
def test_disagreeing_harmonics_give_an_honest_fix(twin, default_pattern, mount_camera, xy, seed):
    pose = Pose(xy[0], xy[1], THETA, SCALE)
    fix = locate(twin.render(pose, np.random.default_rng(seed)).image, default_pattern, mount_camera)
    assert fix.ok, fix.reason
    err = np.array([fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm])
    sig = np.array([fix.sigma_x_mm, fix.sigma_y_mm])
    assert np.all(np.abs(err) <= 5 * sig), (err * 1e6, sig * 1e6)
    assert np.all(np.abs(err) <= 30e-6), err * 1e6  # still nanometres: the 3rd harmonic carries it
