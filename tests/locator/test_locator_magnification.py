"""No crash at any magnification: an LCD pitch from 1.6 to 4 camera px gives a fix or a
no_fix with its reason (issue 26: below ~2.2 px the lattice refinement raised IndexError)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator import CameraInfo, locate
from spiralpos.locator.lattice.square import measure_lattice
from spiralpos.pose import Pose


@pytest.mark.parametrize("pitch_px", [1.6, 1.85, 2.1, 2.6, 4.0])
def test_a_fix_or_a_reason_at_every_pitch(twin, default_pattern, pitch_px):
    scale = default_pattern.screen.pitch_mm / pitch_px
    pose = Pose(44.0, 25.0, 0.3, scale)
    frame = twin.render(pose, np.random.default_rng(int(100 * pitch_px))).image
    for camera in (None, CameraInfo(scale_mm_per_px=scale)):
        fix = locate(frame, default_pattern, camera)
        if fix.ok:
            # honest: the spiral's (um to mm) where the lattice is not resolved
            assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm
        else:
            assert fix.reason


def test_the_lattice_below_the_sampling_limit_is_refused_with_the_reason(rng):
    # a clean lattice of period 1.9 px (fundamental at 1.05 x Nyquist along u)
    h, w = 128, 160
    kappa = 2 * math.pi / 1.9
    v, u = np.mgrid[0:h, 0:w] + 0.5
    img = (100 + 20 * np.cos(kappa * u) + 20 * np.cos(kappa * v) + rng.normal(0, 1, (h, w))).astype(np.float32)
    lat = measure_lattice(img, period_range_px=(1.5, 2.5), start=(kappa, 0.0))
    assert not lat.success and "sampling limit" in lat.message and "1.90 camera px" in lat.message
