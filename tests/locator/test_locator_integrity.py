"""The integrity checks catch wrong coarse solutions."""

from __future__ import annotations

import dataclasses
import math

from spiralpos.locator import spiral_fit as sf
from spiralpos.locator.frontend import edge_points, extract_plane
from spiralpos.locator.integrity import check_agreement, check_mask, mask_agreement
from spiralpos.pose import Pose


def test_mask_agreement_tells_right_from_wrong(twin, rng):
    pat = twin.pattern
    pose = Pose(60.0, 35.0, 0.9, 0.0052)
    plane = extract_plane(twin.render(pose, rng).image)
    p = pat.screen.pitch_mm
    e = edge_points(plane, decimation=4, period_px=p / 0.0052, line_width_px=2 * p / 0.0052)
    fit = sf.refine(pat, e.uv_px, plane.shape, pose.x_mm, pose.y_mm, pose.theta_rad, 0.0052, 2 * p)
    assert fit.success
    right = mask_agreement(pat, fit, e, plane.shape)
    assert right > 0.99 and check_mask(right) == ""
    # the same view put half an arm spacing away, and on another 90-degree branch
    for dx, dy, dth in ((0.25, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (-20.0, 5.0, 0.0)):
        wrong = dataclasses.replace(fit, x_mm=fit.x_mm + dx, y_mm=fit.y_mm + dy, theta_rad=fit.theta_rad + dth)
        a = mask_agreement(pat, wrong, e, plane.shape)
        assert a < 0.9 and check_mask(a)


def test_coarse_fine_agreement_limit():
    p = 0.0779
    assert check_agreement((0.001, -0.002), p) == ""
    assert check_agreement((0.030, 0.0), p)
    assert check_agreement((math.nan, 0.0), p)
