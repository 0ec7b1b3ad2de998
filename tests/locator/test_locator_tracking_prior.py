"""A tracking fix stays absolute: a prior that is off by whole pitches or far away never
gives status ok with a wrong position (the integer lattice index comes from the image)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator import locate
from spiralpos.locator.locate import _locate
from spiralpos.pose import Pose

PITCH_OFFSETS = [(1, 0), (0, -1), (2, 0), (-2, 2), (5, 0), (0, 5), (-5, -5)]


def _wrong(pose, fix) -> bool:
    ex, ey = fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm
    return (abs(ex) > 1e-4 or abs(ey) > 1e-4 or abs(ex) > 5 * fix.sigma_x_mm or abs(ey) > 5 * fix.sigma_y_mm)


@pytest.mark.parametrize("pose", [Pose(30.0, 20.0, 0.7, 0.0052), Pose(66.0, 33.0, -2.3, 0.0053)])
def test_prior_off_by_pitches_or_far(twin, calibrated_camera, pose):
    rng = np.random.default_rng(4040)
    pattern = twin.pattern
    p = pattern.screen.pitch_mm
    frame = twin.render(pose, rng).image
    priors = [Pose(pose.x_mm + i * p, pose.y_mm + j * p, pose.theta_rad, pose.scale_mm_per_px)
              for i, j in PITCH_OFFSETS]
    priors += [Pose(pose.x_mm + 1.0, pose.y_mm, pose.theta_rad, pose.scale_mm_per_px),
               Pose(pose.x_mm - 0.7, pose.y_mm + 0.7, pose.theta_rad, pose.scale_mm_per_px),
               # far away, and turned by a quarter turn (the lattice's other branch)
               Pose(pose.x_mm - 10.0, pose.y_mm + 6.0, pose.theta_rad, pose.scale_mm_per_px),
               Pose(pose.x_mm, pose.y_mm, pose.theta_rad + math.pi / 2, pose.scale_mm_per_px)]
    for prior in priors:
        # the tracking path alone (no cold retry): ok only with the right position
        tr = _locate(frame, pattern, calibrated_camera, prior, "production")
        assert not (tr.ok and _wrong(pose, tr)), (prior, tr.x_mm - pose.x_mm, tr.y_mm - pose.y_mm)
        # and the public call: a tracking fix that fails falls back to a cold fix
        fix = locate(frame, pattern, calibrated_camera, prior=prior)
        assert fix.ok, (prior, fix.reason)
        assert not _wrong(pose, fix), (prior, fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm)
