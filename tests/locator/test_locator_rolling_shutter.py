"""A rolling-shutter frame taken while the camera moves: the lattice's image is not square,
and the locator, which models a square one, refuses it rather than report a fix 40-375 nm
off (0.05-1 px of motion during the readout gave 3-7 wrong fixes of 10 before the check)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator import locate
from spiralpos.locator.integrity import check_square
from spiralpos.locator.limits import DEFAULT_LIMITS as LIMITS
from spiralpos.pose import Pose


def test_check_square():
    """The norm of anisotropy and shear: a stretch in any direction counts the same."""
    lim = LIMITS.max_non_square_ppm
    assert check_square((0.0, 0.0)) == "" and check_square((0.7 * lim, -0.7 * lim)) == ""
    assert check_square((math.nan, math.nan)) == "" and check_square((math.nan, 2 * lim)) == ""
    assert "not square" in check_square((1.05 * lim, 0.0)) and "not square" in check_square((0.0, -1.05 * lim))
    assert "not square" in check_square((0.75 * lim, 0.75 * lim))


def test_still_frame_is_square(twin, calibrated_camera, rng):
    pose = Pose(52.0, 31.0, -0.9, 0.0053)
    fix = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    assert fix.ok
    an, sh = fix.diagnostics.lattice_non_square_ppm
    assert abs(an) < 12.0 and abs(sh) < 12.0


# (pose, motion during the readout, direction): tracked from a still frame's fix, these
# were ok fixes 12 nm and 249 nm off at 10 and 180 sigma before the check (a cold fix
# without a lens in camera.json meets the straightness test too; a tracking fix does not)
CASES = [(Pose(41.0, 23.0, 0.4, 0.0051), 0.1, 90.0), (Pose(60.0, 14.0, -2.0, 0.0054), 0.5, 30.0)]


@pytest.mark.parametrize("pose, length_px, direction_deg", CASES)
def test_rolling_shutter_move_is_refused(twin, calibrated_camera, pose, length_px, direction_deg):
    prior = locate(twin.render(pose, np.random.default_rng(1)).image, twin.pattern, calibrated_camera)
    assert prior.ok
    d = 0.5 * length_px * pose.scale_mm_per_px
    a = math.radians(direction_deg)
    start = Pose(pose.x_mm - d * math.cos(a), pose.y_mm - d * math.sin(a), pose.theta_rad, pose.scale_mm_per_px)
    end = Pose(pose.x_mm + d * math.cos(a), pose.y_mm + d * math.sin(a), pose.theta_rad, pose.scale_mm_per_px)
    r = twin.render(start, np.random.default_rng(7171), motion_to=end, rolling_shutter=True)
    fix = locate(r.image, twin.pattern, calibrated_camera, prior=prior)
    assert not fix.ok
    assert math.hypot(*fix.diagnostics.lattice_non_square_ppm) > LIMITS.max_non_square_ppm


@pytest.mark.parametrize("k1, centre", [(1e-3, (0.0, 0.0)), (2e-3, (25.0, -15.0))])
def test_a_lens_in_camera_json_no_longer_hides_the_readout(twin, calibrated_camera, k1, centre):
    """Through a lens in camera.json the squareness test reads what the lens's correction
    leaves (within 6 ppm on still views, where the lens alone makes 20-36 ppm): a still view
    passes, 0.1 px of motion during the readout is refused.  Before, the test was skipped
    for such a camera."""
    from dataclasses import replace

    from spiralpos.twin import Twin

    bent = Twin(
        twin.pattern,
        twin.screen,
        replace(twin.camera, k1=k1, distortion_centre_u_px=centre[0], distortion_centre_v_px=centre[1]),
        twin.sensor,
    )
    cam = replace(calibrated_camera, lens=replace(calibrated_camera.lens, k1=k1, centre_px=centre))
    pose = Pose(33.0, 27.0, 2.2, 0.0052)
    still = locate(bent.render(pose, np.random.default_rng(6)).image, twin.pattern, cam)
    assert still.ok, still.reason
    assert max(abs(v) for v in still.diagnostics.lattice_non_square_ppm) < 6.0
    d = 0.05 * pose.scale_mm_per_px
    frame = bent.render(
        Pose(pose.x_mm - d, pose.y_mm, pose.theta_rad, pose.scale_mm_per_px),
        np.random.default_rng(7),
        motion_to=Pose(pose.x_mm + d, pose.y_mm, pose.theta_rad, pose.scale_mm_per_px),
        rolling_shutter=True,
    ).image
    fix = locate(frame, twin.pattern, cam, prior=still)
    assert not fix.ok and "not square" in fix.reason, fix.reason
