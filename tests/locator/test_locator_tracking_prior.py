"""A tracking fix stays absolute: a prior that is off by whole pitches or far away never
gives status ok with a wrong position (the integer lattice index comes from the image)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator import locate
from spiralpos.locator.limits import DEFAULT_LIMITS
from spiralpos.locator.locate import _locate
from spiralpos.pose import Pose

PITCH_OFFSETS = [(1, 0), (0, -1), (2, 0), (-2, 2), (5, 0), (0, 5), (-5, -5)]


def _wrong(pose, fix) -> bool:
    ex, ey = fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm
    return abs(ex) > 1e-4 or abs(ey) > 1e-4 or abs(ex) > 5 * fix.sigma_x_mm or abs(ey) > 5 * fix.sigma_y_mm


@pytest.mark.parametrize("pose", [Pose(30.0, 20.0, 0.7, 0.0052), Pose(66.0, 33.0, -2.3, 0.0053)])
def test_prior_off_by_pitches_or_far(twin, calibrated_camera, pose):
    rng = np.random.default_rng(4040)
    pattern = twin.pattern
    p = pattern.screen.pitch_mm
    frame = twin.render(pose, rng).image
    priors = [
        Pose(pose.x_mm + i * p, pose.y_mm + j * p, pose.theta_rad, pose.scale_mm_per_px) for i, j in PITCH_OFFSETS
    ]
    priors += [
        Pose(pose.x_mm + 1.0, pose.y_mm, pose.theta_rad, pose.scale_mm_per_px),
        Pose(pose.x_mm - 0.7, pose.y_mm + 0.7, pose.theta_rad, pose.scale_mm_per_px),
        # far away, and turned by a quarter turn (the lattice's other branch)
        Pose(pose.x_mm - 10.0, pose.y_mm + 6.0, pose.theta_rad, pose.scale_mm_per_px),
        Pose(pose.x_mm, pose.y_mm, pose.theta_rad + math.pi / 2, pose.scale_mm_per_px),
    ]
    for prior in priors:
        # the tracking path alone (no cold retry): ok only with the right position
        tr = _locate(frame, pattern, calibrated_camera, prior, "production", DEFAULT_LIMITS)
        assert not (tr.ok and _wrong(pose, tr)), (prior, tr.x_mm - pose.x_mm, tr.y_mm - pose.y_mm)
        # and the public call: a tracking fix that fails falls back to a cold fix
        fix = locate(frame, pattern, calibrated_camera, prior=prior)
        assert fix.ok, (prior, fix.reason)
        assert not _wrong(pose, fix), (prior, fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm)


# The prior's rotation and scale start the lattice refinement.  A prior 3 mrad or 0.3 %
# off (the camera turned or changed height since the last fix, or a prior made from a
# commanded stage position at the nominal scale) put the third harmonic 0.3-0.8 bin off;
# the two passes of the tracking refinement ended short of the peak and the fix was
# 0.1-78 um off at up to 15,000 sigma.  Now an unconverged refinement is redone with the
# capture stage, and never reported.
PRIOR_ERRORS = [
    (3e-3, 0.0),
    (-3e-3, 0.0),
    (1e-2, 0.0),
    (0.0, 3e-3),
    (0.0, -3e-3),
    (0.0, 1e-2),
    (2e-3, 2e-3),
    (0.0, -0.05),
]


@pytest.mark.parametrize("pose", [Pose(14.0, 24.97, 0.6377, 0.0047098), Pose(43.61, 22.32, -1.1628, 0.0047214)])
def test_prior_turned_or_scaled(twin, calibrated_camera, pose):
    rng = np.random.default_rng(4141)
    pattern = twin.pattern
    frame = twin.render(pose, rng).image
    for d_theta, d_scale in PRIOR_ERRORS:
        prior = Pose(
            pose.x_mm + 0.004, pose.y_mm - 0.003, pose.theta_rad + d_theta, pose.scale_mm_per_px * (1.0 + d_scale)
        )
        tr = _locate(frame, pattern, calibrated_camera, prior, "production", DEFAULT_LIMITS)
        assert not (tr.ok and _wrong(pose, tr)), (d_theta, d_scale, tr.x_mm - pose.x_mm, tr.y_mm - pose.y_mm)
        if abs(d_theta) <= 3e-3 and abs(d_scale) <= 3e-3:
            # within the capture stage's reach: still a tracking fix
            assert tr.ok, (d_theta, d_scale, tr.reason)
        fix = locate(frame, pattern, calibrated_camera, prior=prior)
        assert fix.ok and not _wrong(pose, fix), (d_theta, d_scale, fix.reason)


def test_residual_step_of_a_converged_and_a_short_refinement(twin, rng):
    from spiralpos.locator.lattice import core as lat_mod

    pose = Pose(14.0, 24.97, 0.6377, 0.0047098)
    frame = twin.render(pose, rng).image.astype(np.float32)
    pitch = twin.pattern.screen.pitch_mm
    kappa = 2 * math.pi * pose.scale_mm_per_px / pitch
    phi = -pose.theta_rad
    k, p, res, _, used = lat_mod.refine_joint(frame, kappa, phi, iterations=4)
    assert lat_mod.residual_step_rad(res, used, k, p, max(frame.shape)) < lat_mod.MAX_RESIDUAL_RAD
    # one pass from 0.3 % off: far from the peak, and said so
    k, p, res, _, used = lat_mod.refine_joint(frame, kappa * 1.003, phi, iterations=0)
    assert lat_mod.residual_step_rad(res, used, k, p, max(frame.shape)) > 100 * lat_mod.MAX_RESIDUAL_RAD
