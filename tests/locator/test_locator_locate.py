"""locate() on seeded twin frames at representative poses, against the truth and the CRLB."""

from __future__ import annotations

import pytest

from spiralpos.geometry import wrap_angle_rad
from spiralpos.locator import CameraInfo, locate
from spiralpos.pose import Pose

CASES = [
    # (x, y, theta, scale factor): mid-screen, the 5-arm and 1-arm zones, near the marker,
    # a corner, rotations over the circle, scale +-10 %
    (30.1, 20.2, 0.3, 1.00),
    (60.5, 30.0, -2.2, 1.08),
    (50.0, 22.0, 1.6, 0.92),
    (47.0, 26.0, 2.9, 1.00),
    (75.0, 42.0, -0.8, 1.05),
]


def _check(fix, pose, tol_nm):
    assert fix.ok, fix.reason
    ex, ey = (fix.x_mm - pose.x_mm) * 1e6, (fix.y_mm - pose.y_mm) * 1e6
    assert abs(ex) < tol_nm[0] and abs(ey) < tol_nm[1], (ex, ey, tol_nm)
    assert abs(wrap_angle_rad(fix.theta_rad - pose.theta_rad)) < 2e-5
    assert abs(fix.scale_mm_per_px / pose.scale_mm_per_px - 1) < 2e-5


@pytest.mark.parametrize("x, y, theta, k", CASES)
def test_representative_poses(twin, calibrated_camera, rng, x, y, theta, k):
    pose = Pose(x, y, theta, 0.0052 * k)
    fix = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    # tolerance: 6 reported sigma (sigma itself is checked against the CRLB below)
    _check(fix, pose, (6e6 * fix.sigma_x_mm, 6e6 * fix.sigma_y_mm))
    assert fix.source == "lattice" and fix.diagnostics.arms_used >= 2


def test_sigma_against_crlb(twin, calibrated_camera, rng):
    """The reported sigma lies between the CRLB and 10x it; the error within 5 sigma."""
    from spiralpos.twin import crlb

    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    bound = crlb(twin, pose)
    fix = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    assert fix.ok
    for got, lb in ((fix.sigma_x_mm, bound.sigma["x_mm"]), (fix.sigma_y_mm, bound.sigma["y_mm"])):
        assert lb <= got <= 10 * lb
    _check(fix, pose, (5e6 * fix.sigma_x_mm, 5e6 * fix.sigma_y_mm))


def test_inside_the_marker(twin, calibrated_camera, rng):
    cx, cy = twin.pattern.design.centre_mm
    pose = Pose(cx + 0.3, cy - 0.2, 1.0, 0.0052)
    fix = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    assert fix.diagnostics.marker_in_view
    _check(fix, pose, (6e6 * fix.sigma_x_mm, 6e6 * fix.sigma_y_mm))


def test_partly_off_screen(twin, calibrated_camera, rng):
    pose = Pose(1.5, 47.9, 0.7, 0.0052)  # bottom-left corner: about half the view is bezel
    fix = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    if fix.ok:
        _check(fix, pose, (6e6 * fix.sigma_x_mm, 6e6 * fix.sigma_y_mm))
    else:
        assert fix.reason


def test_uncalibrated_camera_is_honest(twin, rng):
    """Without the lattice calibration the offset is unknown: sigma says so."""
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    fix = locate(twin.render(pose, rng).image, twin.pattern)
    assert fix.ok
    assert abs(fix.x_mm - pose.x_mm) < 3 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 3 * fix.sigma_y_mm


def test_tracking_with_prior(twin, calibrated_camera, rng):
    pose = Pose(40.0, 12.0, -1.0, 0.0052)
    first = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    moved = Pose(40.0 + 0.0123, 12.0 - 0.0071, -1.0 + 1e-4, 0.0052)
    fix = locate(twin.render(moved, rng).image, twin.pattern, calibrated_camera, prior=first)
    _check(fix, moved, (6e6 * fix.sigma_x_mm, 6e6 * fix.sigma_y_mm))


def test_spiral_only_fallback_is_honest(twin, rng):
    """Forced spiral-only: micrometres, and a sigma that covers the error."""
    pose = Pose(46.0, 26.5, 0.4, 0.0052)  # near the centre, where the scale matters least
    cam = CameraInfo(scale_mm_per_px=0.0052, scale_tolerance=0.01)
    fix = locate(twin.render(pose, rng).image, twin.pattern, cam, method="spiral-only")
    if not fix.ok:  # the fallback may decline (ambiguous without the lattice), never lie
        assert fix.reason
        return
    assert fix.source == "spiral"
    assert abs(fix.x_mm - pose.x_mm) < 3 * fix.sigma_x_mm + 2e-3
    assert abs(fix.y_mm - pose.y_mm) < 3 * fix.sigma_y_mm + 2e-3
    assert fix.sigma_x_mm > 1e-4  # no nanometre claim without the lattice


def test_low_magnification_rig_does_not_lie(rng):
    """A rig that barely resolves the lattice: a fix within its sigma, or no fix."""
    from spiralpos.presets import rig_preset

    rig = rig_preset("low-mag")
    tw = rig.twin()
    pose = Pose(30.0, 20.0, 0.5, 0.0195)
    fix = locate(tw.render(pose, rng).image, tw.pattern, CameraInfo(scale_mm_per_px=0.0195))
    if fix.ok:
        assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm + 1e-6
        assert abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm + 1e-6
    else:
        assert fix.reason


def test_marker_not_in_view_at_the_screen_edge(twin, calibrated_camera, rng):
    # 43 mm from the centre, the view half on the dark bezel: wide ink, but not the marker
    pose = Pose(87.0, 32.0, 0.4, 0.0052)
    fix = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    assert fix.ok, fix.reason
    assert not fix.diagnostics.marker_in_view


def test_marker_in_view_from_the_pose(default_pattern):
    from spiralpos.locator.view import marker_in_view

    cx, cy = default_pattern.design.centre_mm
    r = default_pattern.design.marker_radius_mm
    half_w = 1280 / 2 * 0.0052
    assert marker_in_view(default_pattern, Pose(cx, cy, 0.0, 0.0052), (1024, 1280))
    # the disk's rim just inside / just outside the frame's right edge (theta 0: u along x)
    assert marker_in_view(default_pattern, Pose(cx - half_w - 0.9 * r, cy, 0.0, 0.0052), (1024, 1280))
    assert not marker_in_view(default_pattern, Pose(cx - half_w - 1.1 * r, cy, 0.0, 0.0052), (1024, 1280))
    assert not marker_in_view(default_pattern, Pose(87.0, 32.0, 0.4, 0.0052), (1024, 1280))


@pytest.mark.parametrize(
    "pose",
    [
        Pose(44.2552, 24.9325, 0.8, 0.0052),  # on the marker
        Pose(45.1, 26.4, -2.2, 0.0050),  # its rim in view
        Pose(60.0, 49.2, 1.9, 0.0054),
    ],  # across the bottom edge
    ids=["marker", "marker-rim", "bezel"],
)
def test_tracking_near_wide_ink_stays_on_the_tracking_path(twin, calibrated_camera, rng, pose):
    """Tracking takes 'marker or bezel in view' from the prior's pose, not from the frame:
    such views are still located from the prior (not by the cold start that a failed
    tracking fix falls back to) and right."""
    first = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    assert first.ok, first.reason
    moved = Pose(pose.x_mm - 0.0094, pose.y_mm + 0.0061, pose.theta_rad, pose.scale_mm_per_px)
    fix = locate(twin.render(moved, rng).image, twin.pattern, calibrated_camera, prior=first)
    assert fix.ok, fix.reason
    assert fix.diagnostics.tracked and not first.diagnostics.tracked
    _check(fix, moved, (6e6 * fix.sigma_x_mm, 6e6 * fix.sigma_y_mm))
