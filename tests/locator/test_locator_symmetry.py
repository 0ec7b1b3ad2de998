"""The spiral-only fix and the spiral's rotational symmetry (integrity.symmetric_views).

Without the LCD lattice's direction, a view of an N-arm zone looks the same at N rotations
about the spiral centre.  A 30-pose check found a spiral-only fix 11.7 mm off at 25 sigma in
the 15-arm zone (the fit had found a self-similar near-copy, 9 um RMS, and no rival): the
fix must say no, or use a rotation the rig knows.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.locator import CameraInfo, locate
from spiralpos.locator.integrity import check_symmetry, symmetric_views
from spiralpos.locator.limits import DEFAULT_LIMITS as LIMITS
from spiralpos.locator.models.camera import RotationPrior
from spiralpos.pose import Pose

SHAPE = (1024, 1280)
WRONG_BEFORE = Pose(82.26470140259576, 13.597751595322638, -1.421306087096222, 0.004693893166813215)


def _centre(pattern):
    return pattern.design.centre_mm


@pytest.mark.parametrize("theta", [0.0, 1.3, -2.9])
def test_outer_zone_view_has_rotated_copies(default_pattern, theta):
    cx, cy = _centre(default_pattern)
    pose = Pose(cx + 30.0, cy + 5.0, theta, 0.0052)
    copies, g = symmetric_views(default_pattern, pose, SHAPE)
    assert g == 15
    # every copy whose view stays on the 88.5 x 49.9 mm screen (r = 30.4 mm): not all 14
    assert 1 <= copies < 14
    assert "15-fold" in check_symmetry(default_pattern, pose, SHAPE)


def test_single_arm_zone_breaks_the_symmetry(default_pattern):
    cx, cy = _centre(default_pattern)
    assert symmetric_views(default_pattern, Pose(cx + 3.0, cy + 0.5, 0.7, 0.0052), SHAPE) == (0, 1)
    assert check_symmetry(default_pattern, Pose(cx + 3.0, cy + 0.5, 0.7, 0.0052), SHAPE) == ""


def test_zone_boundary_leaves_the_common_divisor(default_pattern):
    """A view across r = 20 mm sees 5 and 15 arms: symmetric by 72 degrees, not 24."""
    cx, cy = _centre(default_pattern)
    copies, g = symmetric_views(default_pattern, Pose(cx + 20.0, cy, 0.2, 0.0052), SHAPE)
    assert g == 5
    assert copies >= 1


def test_screen_edge_in_view_breaks_the_symmetry(default_pattern):
    # the view's centre 1 mm inside the left edge: a third of the view is bezel
    _, cy = _centre(default_pattern)
    assert symmetric_views(default_pattern, Pose(1.0, cy + 3.0, 0.0, 0.0052), SHAPE)[0] == 0


def test_a_sliver_of_bezel_does_not_count(default_pattern):
    """Bezel narrower than LIMITS.min_edge_fraction of the view is not trusted to decide."""
    _, cy = _centre(default_pattern)
    half_w = 0.5 * SHAPE[1] * 0.0052
    sliver = 0.5 * LIMITS.min_edge_fraction * SHAPE[0] * 0.0052
    copies, g = symmetric_views(default_pattern, Pose(half_w - sliver, cy + 3.0, 0.0, 0.0052), SHAPE)
    assert g == 15 and copies >= 1


def test_known_rotation_excludes_the_copies(default_pattern):
    cx, cy = _centre(default_pattern)
    pose = Pose(cx + 30.0, cy + 5.0, 0.4, 0.0052)
    assert symmetric_views(default_pattern, pose, SHAPE, rotation_rad=0.45, rotation_slack_rad=0.1)[0] == 0
    # 24 degrees (0.419 rad) is within 0.5 rad of the told rotation: the nearest copies count
    assert symmetric_views(default_pattern, pose, SHAPE, rotation_rad=0.4, rotation_slack_rad=0.5)[0] >= 1
    # a told rotation nearer a copy than the fit: that copy counts, the others do not
    told = 0.4 + 2 * math.pi / 15 - 0.05
    assert symmetric_views(default_pattern, pose, SHAPE, rotation_rad=told, rotation_slack_rad=0.1)[0] == 1


def test_spiral_only_in_the_outer_zone_declines(twin, rng):
    """The pose where the fallback once reported a fix 11.7 mm off: now no_fix with why."""
    frame = twin.render(WRONG_BEFORE, rng).image
    cam = CameraInfo(scale_mm_per_px=WRONG_BEFORE.scale_mm_per_px, scale_tolerance=0.002)
    fix = locate(frame, twin.pattern, cam, method="spiral-only")
    assert not fix.ok
    assert fix.reason  # whichever check the fit meets first: residuals, rival, symmetry


def test_symmetry_is_the_last_safety_net(twin, rng, monkeypatch):
    """A spiral fit that found the true pose, with no rival and small residuals, is still
    refused when nothing tells it from its rotated copies: the fit here is handed the true
    rotation (as if by luck), camera.json has none."""
    import importlib

    locate_module = importlib.import_module("spiralpos.locator.locate")  # the module, not the function
    real_fit = locate_module.fit_spiral
    cx, cy = twin.pattern.design.centre_mm
    for pose in (WRONG_BEFORE, Pose(cx - 28.0, cy + 9.0, 2.2, 0.0052)):

        def lucky_fit(*args, thetas=None, pose=pose, **kw):
            return real_fit(*args, thetas=[pose.theta_rad], **kw)

        monkeypatch.setattr(locate_module, "fit_spiral", lucky_fit)
        cam = CameraInfo(scale_mm_per_px=pose.scale_mm_per_px, scale_tolerance=0.002)
        fix = locate(twin.render(pose, rng).image, twin.pattern, cam, method="spiral-only")
        assert not fix.ok
        assert "15-fold symmetric" in fix.reason, fix.reason
        assert fix.diagnostics.spiral_rms_um < 5.0  # the fit itself was good
        # the same lucky fit with the rig's rotation in camera.json stands
        cam_r = CameraInfo(
            scale_mm_per_px=pose.scale_mm_per_px,
            scale_tolerance=0.002,
            rotation=RotationPrior(rotation_rad=pose.theta_rad + 0.02),
        )
        fix_r = locate(twin.render(pose, rng).image, twin.pattern, cam_r, method="spiral-only")
        assert fix_r.ok, fix_r.reason
        assert abs(fix_r.x_mm - pose.x_mm) < 5 * fix_r.sigma_x_mm


@pytest.mark.parametrize("off_rad", [-0.04, 0.0, 0.03])
def test_spiral_only_with_the_rigs_rotation(twin, rng, off_rad):
    """The camera's rotation known to 0.05 rad: one branch, a fix within its sigma."""
    frame = twin.render(WRONG_BEFORE, rng).image
    cam = CameraInfo(
        scale_mm_per_px=WRONG_BEFORE.scale_mm_per_px,
        scale_tolerance=0.002,
        rotation=RotationPrior(rotation_rad=WRONG_BEFORE.theta_rad + off_rad, tolerance_rad=0.05),
    )
    fix = locate(frame, twin.pattern, cam, method="spiral-only")
    assert fix.ok, fix.reason
    assert fix.source == "spiral"
    assert abs(fix.x_mm - WRONG_BEFORE.x_mm) < 5 * fix.sigma_x_mm
    assert abs(fix.y_mm - WRONG_BEFORE.y_mm) < 5 * fix.sigma_y_mm
    assert abs(math.remainder(fix.theta_rad - WRONG_BEFORE.theta_rad, 2 * math.pi)) < 0.01


def test_spiral_only_with_a_wrong_rotation_does_not_lie(twin, rng):
    """camera.json's rotation 0.3 rad off the truth: no fix, or a fix within its sigma."""
    frame = twin.render(WRONG_BEFORE, rng).image
    cam = CameraInfo(
        scale_mm_per_px=WRONG_BEFORE.scale_mm_per_px,
        scale_tolerance=0.002,
        rotation=RotationPrior(rotation_rad=WRONG_BEFORE.theta_rad + 0.3, tolerance_rad=0.05),
    )
    fix = locate(frame, twin.pattern, cam, method="spiral-only")
    if fix.ok:
        assert abs(fix.x_mm - WRONG_BEFORE.x_mm) < 5 * fix.sigma_x_mm
        assert abs(fix.y_mm - WRONG_BEFORE.y_mm) < 5 * fix.sigma_y_mm
    else:
        assert fix.reason


def test_production_fixes_ignore_the_rotation(twin, calibrated_camera, rng):
    """With the lattice resolved the rotation comes from it; camera.json's is not used."""
    from dataclasses import replace

    frame = twin.render(WRONG_BEFORE, rng).image
    a = locate(frame, twin.pattern, calibrated_camera)
    b = locate(
        frame,
        twin.pattern,
        replace(
            calibrated_camera, rotation=replace(calibrated_camera.rotation, rotation_rad=WRONG_BEFORE.theta_rad + 0.5)
        ),
    )
    assert a.ok and b.ok
    assert (a.x_mm, a.y_mm, a.theta_rad) == (b.x_mm, b.y_mm, b.theta_rad)


@pytest.mark.parametrize("bad", [math.nan, math.inf, True, "0.1"])
def test_camera_rotation_checked(bad):
    from spiralpos.errors import ConfigError

    with pytest.raises(ConfigError, match="rotation_rad"):
        CameraInfo(rotation=RotationPrior(rotation_rad=bad))


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, math.nan, False])
def test_camera_rotation_tolerance_checked(bad):
    from spiralpos.errors import ConfigError

    with pytest.raises(ConfigError, match=r"rotation.tolerance_rad"):
        CameraInfo(rotation=RotationPrior(tolerance_rad=bad))


def test_camera_rotation_round_trip(tmp_path):
    from spiralpos.locator import load_camera

    cam = CameraInfo(scale_mm_per_px=0.0052, rotation=RotationPrior(rotation_rad=-1.25, tolerance_rad=0.02))
    back = load_camera(cam.save(tmp_path / "camera.json"))
    assert back.rotation.rotation_rad == -1.25 and back.rotation.tolerance_rad == 0.02
    assert load_camera(CameraInfo().save(tmp_path / "c2.json")).rotation.rotation_rad is None


def test_spiral_only_sigma_covers_the_turns_curvature(rng):
    """Low-magnification rig, scale told 0.15 % off (tolerance 1 %), 11.8 mm from the centre:
    the self-similar turn (0.03 rad here) moves the fix off its linearised direction by
    r phi^2 / 2, 5.5 linear sigmas in x before the covariance took the curvature."""
    from spiralpos.presets import rig_preset

    tw = rig_preset("low-mag").twin()
    pose = Pose(56.003562047882724, 25.8684448250467, 1.4223306722821665, 0.020232868150360062)
    cam = CameraInfo(
        scale_mm_per_px=0.020201682930453393,
        scale_tolerance=0.01,
        rotation=RotationPrior(rotation_rad=1.4546260697280289, tolerance_rad=0.05),
    )
    fix = locate(tw.render(pose, rng).image, tw.pattern, cam, method="spiral-only")
    assert fix.ok, fix.reason
    assert abs(fix.x_mm - pose.x_mm) < 3 * fix.sigma_x_mm
    assert abs(fix.y_mm - pose.y_mm) < 3 * fix.sigma_y_mm


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-5.0, 95.0), y=st.floats(-5.0, 55.0), theta=st.floats(-4.0, 4.0), scale=st.floats(0.004, 0.03))
def test_symmetric_views_is_a_count_of_copies(default_pattern, x, y, theta, scale):
    """For any pose: 0 <= copies < g, g divides the arm counts of some zones, and a copy
    found is itself a view with the same order (the relation is symmetric)."""
    pose = Pose(x, y, theta, scale)
    copies, g = symmetric_views(default_pattern, pose, SHAPE)
    assert g >= 1 and 0 <= copies < g
    assert any(z.arms % g == 0 for z in default_pattern.design.zones)
    if copies:
        cx, cy = default_pattern.design.centre_mm
        a = 2 * math.pi / g
        dx, dy = x - cx, y - cy
        turned = Pose(
            cx + math.cos(a) * dx - math.sin(a) * dy, cy + math.sin(a) * dx + math.cos(a) * dy, theta + a, scale
        )
        assert symmetric_views(default_pattern, turned, SHAPE)[1] == g


def test_a_corner_of_bezel_does_not_break_the_symmetry(default_pattern):
    """A defocused frame (blur 8 px) once gave a spiral-only fix 30 mm off, on a copy whose
    view had one corner 0.8 mm off the screen (2 % of its area), which the ink-mask test
    can not verify: bezel is judged by area now, and that view has copies."""
    fitted = Pose(30.161055584264048, 3.867628647728707, -1.0749834269166243, 0.005612712752913446)
    copies, g = symmetric_views(default_pattern, fitted, SHAPE)
    assert g == 15 and copies >= 1


def test_defocused_spiral_only_does_not_lie(rng):
    """The defocused view of that fix: no fix, or one within its sigma."""
    from dataclasses import replace

    from spiralpos.presets import rig_preset
    from spiralpos.twin import Twin

    rig = rig_preset("paper")
    tw = Twin(
        rig.twin().pattern, screen=rig.screen_model, camera=replace(rig.camera, blur_sigma_px=8.0), sensor=rig.sensor
    )
    pose = Pose(60.3690077751042, 5.336089894955225, 0.202721273139145, 0.005609907799013939)
    cam = CameraInfo(scale_mm_per_px=pose.scale_mm_per_px * 1.0005, scale_tolerance=0.002)
    fix = locate(tw.render(pose, rng).image, tw.pattern, cam)
    if fix.ok:
        assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm
        assert abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm
    else:
        assert fix.reason
