"""The integer LCD pixel index must be sure before a lattice fix is reported.

A 60-pose probe of the 4K-monitor rig (the paper's camera on a 27-inch 4K screen, whose
default pattern adds a 45-arm zone beyond r = 120 mm) found 4 wrong fixes among 15: three a
whole pitch or two off (the spiral fit good to 33-67 um, 1 sigma, against a half pitch of
78 um) and one 194 mm off (a near-copy under a quarter turn of the lattice).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from spiralpos.locator import CameraInfo, locate
from spiralpos.locator.integrity import (
    check_coarse_precision,
    check_quarter_turn_copies,
    quarter_turn_separation_mm,
)
from spiralpos.locator.limits import DEFAULT_LIMITS as LIMITS
from spiralpos.pose import Pose

SHAPE = (1024, 1280)
# the probe's wrong fixes before the checks: one pitch off in y, and 194 mm off
MONITOR_ONE_PITCH = Pose(480.1622168148528, 175.26445238695635, -0.2201251610336441, 0.005530472788832428)
MONITOR_COPY = Pose(397.30045401356307, 72.14091974276303, -0.5578475602879331, 0.004733867516490329)


@pytest.fixture(scope="module")
def monitor_twin():
    from spiralpos.presets import rig_preset

    return rig_preset("monitor-4k-27").twin()


def test_separation_of_the_15_arm_zone(default_pattern):
    """A quarter turn is 3.75 periods of 24 degrees: the copy sits 6 degrees off, b 6 deg L."""
    cx, cy = default_pattern.design.centre_mm
    pose = Pose(cx + 30.0, cy + 5.0, 0.3, 0.0052)
    expect = default_pattern.design.b * math.radians(6.0) * 0.0052 * math.hypot(*SHAPE)
    assert quarter_turn_separation_mm(default_pattern, pose, SHAPE) == pytest.approx(expect, rel=1e-12)
    assert check_quarter_turn_copies(default_pattern, pose, SHAPE) == ""


def test_a_view_across_zones_takes_the_better_zone(default_pattern):
    """Across r = 20 mm the 5-arm zone (18 degrees off under a quarter turn) decides."""
    cx, cy = default_pattern.design.centre_mm
    pose = Pose(cx + 20.0, cy, 0.3, 0.0052)
    expect = default_pattern.design.b * math.radians(18.0) * 0.0052 * math.hypot(*SHAPE)
    assert quarter_turn_separation_mm(default_pattern, pose, SHAPE) == pytest.approx(expect, rel=1e-12)


def test_the_45_arm_zone_is_too_close_to_its_copy(monitor_twin):
    pat = monitor_twin.pattern
    sep = quarter_turn_separation_mm(pat, MONITOR_COPY, SHAPE)
    assert sep < LIMITS.min_quarter_turn_separation_mm
    assert "quarter turn" in check_quarter_turn_copies(pat, MONITOR_COPY, SHAPE)


def test_a_smaller_field_of_view_separates_less(default_pattern):
    cx, cy = default_pattern.design.centre_mm
    pose = Pose(cx + 30.0, cy + 5.0, 0.3, 0.0052)
    big = quarter_turn_separation_mm(default_pattern, pose, SHAPE)
    small = quarter_turn_separation_mm(default_pattern, pose, (480, 640))
    assert small == pytest.approx(big * math.hypot(480, 640) / math.hypot(*SHAPE), rel=1e-12)
    assert check_quarter_turn_copies(default_pattern, pose, (480, 640)) != ""


@pytest.mark.parametrize("sigma_um, ok", [(1.0, True), (12.9, True), (13.1, False), (60.0, False)])
def test_coarse_precision_against_half_a_pitch(sigma_um, ok):
    pitch = 0.078  # half 39 um; the limit at 3 sigmas: 13 um
    fit = SimpleNamespace(cov=np.diag([(0.5 * sigma_um * 1e-3) ** 2, (sigma_um * 1e-3) ** 2, 1e-6]))
    reason = check_coarse_precision(fit, pitch)
    assert (reason == "") == ok
    if not ok:
        assert "too coarse" in reason


def test_coarse_precision_with_no_covariance():
    assert check_coarse_precision(SimpleNamespace(cov=np.full((3, 3), np.nan)), 0.078) != ""


@pytest.mark.parametrize("pose", [MONITOR_ONE_PITCH, MONITOR_COPY], ids=["one-pitch", "copy"])
def test_monitor_rig_never_reports_the_wrong_integer(monitor_twin, pose):
    rng = np.random.default_rng(20261217)
    frame = monitor_twin.render(pose, rng).image
    fix = locate(frame, monitor_twin.pattern, CameraInfo(scale_mm_per_px=0.0052))
    if fix.ok:
        assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm
        assert abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm
    else:
        assert fix.reason
