"""A camera tilted against the screen: the view's projection (stretch and keystone),
calibrated from the lattice, and the lattice fix through it.

Without it a lens 50 mm from the screen tilted by 0.1 degree gave calibrated fixes a median
100 nm off (9 of 19 beyond 100 nm) that passed every check; a telecentric 1 degree tilt had
every fix refused as not square."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.errors import ConfigError
from spiralpos.locator import CameraInfo, locate
from spiralpos.locator.models.camera import Projection
from spiralpos.locator.models.lens import view_displacement_px
from spiralpos.pose import Pose

from locator_views import image_motion_px, random_views, readout_move, z_score

TILT = math.radians(1.0)
VIEWS = [
    Pose(30.0, 18.0, 0.7, 0.0052),
    Pose(61.0, 33.0, -2.4, 0.0055),
    Pose(47.0, 12.0, 1.9, 0.0050),
    Pose(20.0, 40.0, -0.2, 0.0053),
]


@pytest.fixture(scope="module")
def tilted_twin(twin):
    """The default twin's camera tilted by 1 degree about v and 0.3 degree about u, its lens
    50 mm from the screen: 69 ppm of stretch, a keystone of 1.8e-6 / px (0.6 px at the
    frame's edge)."""
    from spiralpos.twin import Twin

    cam = replace(twin.camera, tilt_u_rad=TILT, tilt_v_rad=0.3 * TILT, working_distance_mm=50.0)
    return Twin(twin.pattern, twin.screen, cam, twin.sensor)


@pytest.fixture(scope="module")
def truth(tilted_twin):
    """The twin's projection as the locator writes it: (stretch (a, s), keystone p), from
    an exact homography fit of the twin's mapping with its similarity taken out."""
    from scipy.optimize import least_squares

    cam = tilted_twin.camera
    u, v = np.meshgrid(np.linspace(-640, 640, 17), np.linspace(-512, 512, 13))
    x, y = cam.object_offsets(u, v)

    def res(q):
        den = 1 + q[4] * u + q[5] * v
        return np.concatenate([((q[0] * u + q[1] * v) / den - x).ravel(), ((q[2] * u + q[3] * v) / den - y).ravel()])

    q = least_squares(res, [1, 0, 0, 1, 0, 0], x_scale=[1, 1, 1, 1, 1e-6, 1e-6], xtol=1e-15, ftol=1e-15).x
    a = q[:4].reshape(2, 2)
    # A = lambda R (I + N): the symmetric, traceless part of R^T A / lambda
    lam = math.sqrt(np.linalg.det(a))
    ang = math.atan2(a[1, 0] - a[0, 1], a[0, 0] + a[1, 1])
    r = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
    n = r.T @ a / lam - np.eye(2)
    return (0.5 * (n[0, 0] - n[1, 1]), 0.5 * (n[0, 1] + n[1, 0])), (q[4], q[5]), (lam, ang)


@pytest.fixture(scope="module")
def tilted_camera(tilted_twin, default_pattern):
    """camera.json calibrated on 8 frames of the tilted twin at known poses."""
    from spiralpos.calibration import calibrate_camera

    frames, poses = random_views(tilted_twin, np.random.default_rng(8080), 8)
    return calibrate_camera(frames, poses, default_pattern, CameraInfo(scale_mm_per_px=0.0052))


def test_the_locators_projection_is_the_twins(tilted_twin, truth):
    """X = (I + N) x / (1 + p . x) in the pose's frame is the tilted twin's mapping, to the
    second-order terms of N (1e-5 px)."""
    (a, s), p, (lam, ang) = truth
    cam = tilted_twin.camera
    c, sn = math.cos(ang), math.sin(ang)
    for du, dv in ((640.0, 512.0), (-640.0, 100.0), (-20.5, -512.0), (0.0, 0.0)):
        x, y = cam.object_offsets(np.array(du), np.array(dv))
        # the twin's point in the pose's frame: its similarity part taken out
        xs, ys = (c * float(x) + sn * float(y)) / lam, (-sn * float(x) + c * float(y)) / lam
        ddu, ddv = view_displacement_px(du, dv, cam.shape_hw, stretch=(a, s), keystone_per_px=p)
        assert float(ddu) == pytest.approx(xs - du, abs=1e-5) and float(ddv) == pytest.approx(ys - dv, abs=1e-5)


def test_calibration_finds_the_tilt(tilted_camera, truth):
    """The stretch within 3 % and the keystone within 1 % of the twin's, both significant;
    their sigmas small against them."""
    (a, s), p, _ = truth
    cam = tilted_camera
    assert cam.projected
    assert cam.projection.stretch[0] == pytest.approx(a, rel=0.03)
    assert cam.projection.stretch[1] == pytest.approx(s, rel=0.03)
    assert cam.projection.keystone_per_px[0] == pytest.approx(p[0], rel=0.01)
    assert cam.projection.keystone_per_px[1] == pytest.approx(p[1], rel=0.02)
    sa, ss, spu, spv = cam.projection.sigma
    assert 0 < sa < 0.02 * abs(a) and 0 < spu < 0.01 * abs(p[0])


def test_a_straight_camera_has_no_projection(calibrated_camera):
    """The default twin's calibration (6 frames) finds neither a stretch nor a keystone."""
    assert not calibrated_camera.projected and calibrated_camera.projection.sigma == (0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("pose", VIEWS)
def test_fixes_through_the_tilt_are_right_and_honest(tilted_twin, default_pattern, tilted_camera, pose):
    """Cold and tracked: within 4 sigma and 12 nm (the untilted twin's fixes: 1-5 nm), the
    lattice square once the projection's share is out of it."""
    rng = np.random.default_rng([77, int(pose.x_mm)])
    fix = locate(tilted_twin.render(pose, rng).image, default_pattern, tilted_camera)
    assert fix.ok, fix.reason
    moved = Pose(pose.x_mm + 0.011, pose.y_mm - 0.007, pose.theta_rad + 1e-4, pose.scale_mm_per_px)
    tr = locate(tilted_twin.render(moved, rng).image, default_pattern, tilted_camera, prior=fix)
    assert tr.ok and tr.diagnostics.tracked, tr.reason
    for f, p in ((fix, pose), (tr, moved)):
        ex, ey = f.x_mm - p.x_mm, f.y_mm - p.y_mm
        assert abs(ex) < max(4 * f.sigma_x_mm, 1e-9) and abs(ey) < max(4 * f.sigma_y_mm, 1e-9)
        assert math.hypot(ex, ey) < 12e-6
        assert max(abs(v) for v in f.diagnostics.lattice_non_square_ppm) < 10.0


def test_without_the_projection_the_tilt_is_refused_or_wrong(tilted_twin, default_pattern, tilted_camera):
    """The same camera.json with the projection taken out: the halves' scales differ by ~1700
    ppm, the lattice is 69 ppm from square; every fix refused (the keystone, squareness or
    straightness test), none believed."""
    cam = replace(
        tilted_camera,
        projection=replace(tilted_camera.projection, stretch=(0.0, 0.0), keystone_per_px=(0.0, 0.0), sigma=(0.0,) * 4),
    )
    for pose in VIEWS:
        fix = locate(tilted_twin.render(pose, np.random.default_rng(3)).image, default_pattern, cam)
        assert not fix.ok and any(w in fix.reason for w in ("not square", "finer", "since its calibration")), fix.reason


@pytest.mark.parametrize("pose", VIEWS[:2])
def test_the_polish_sees_through_the_tilt(tilted_twin, default_pattern, tilted_camera, calibrated_response, pose):
    """The image model walks each pixel through the lens and the projection in camera.json:
    polished fixes through the 1 degree tilt within 4 sigma and 4 nm; without the projection
    in the model's walk the same start is refused or worse."""
    cam = replace(tilted_camera, screen_response=calibrated_response.response)
    fix = locate(tilted_twin.render(pose, np.random.default_rng(4)).image, default_pattern, cam)
    assert fix.ok and fix.source == "model", fix.diagnostics.polish
    ex, ey = fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm
    assert abs(ex) < 4 * fix.sigma_x_mm and abs(ey) < 4 * fix.sigma_y_mm and math.hypot(ex, ey) < 4e-6
    from spiralpos.locator.polish import polish

    plane = tilted_twin.render(pose, np.random.default_rng(4)).image
    straight = polish(
        plane, default_pattern, calibrated_response.response, fix.pose, distortion=tilted_camera.lens_terms[:4]
    )
    assert not straight.success or math.hypot(straight.pose.x_mm - pose.x_mm, straight.pose.y_mm - pose.y_mm) > 8e-6


def test_the_projections_uncertainty_goes_into_the_position(tilted_twin, default_pattern, tilted_camera):
    """A keystone known 10x less well widens the sigmas (the weight's second moments times
    its sigma), and only them."""
    frame = tilted_twin.render(VIEWS[1], np.random.default_rng(5)).image
    a = locate(frame, default_pattern, tilted_camera)
    worse = replace(
        tilted_camera,
        projection=replace(tilted_camera.projection, sigma=tuple(10 * v for v in tilted_camera.projection.sigma)),
    )
    b = locate(frame, default_pattern, worse)
    assert a.ok and b.ok and (a.x_mm, a.y_mm) == (b.x_mm, b.y_mm)
    assert b.sigma_x_mm > a.sigma_x_mm and b.sigma_y_mm > a.sigma_y_mm


def test_a_rolling_shutter_move_through_a_calibrated_tilt_is_refused(tilted_twin, default_pattern, tilted_camera):
    """The squareness test now holds for cameras with a projection (or a lens) in camera.json:
    what the correction leaves of the non-squareness is the motion's."""
    pose = Pose(41.0, 23.0, 0.4, 0.0051)
    prior = locate(tilted_twin.render(pose, np.random.default_rng(1)).image, default_pattern, tilted_camera)
    assert prior.ok
    rad = math.radians(90.0)
    step = 0.5 * pose.scale_mm_per_px
    to = Pose(pose.x_mm + step * math.cos(rad), pose.y_mm + step * math.sin(rad), pose.theta_rad, pose.scale_mm_per_px)
    frame = tilted_twin.render(pose, np.random.default_rng(2), motion_to=to, rolling_shutter=True).image
    fix = locate(frame, default_pattern, tilted_camera, prior=prior)
    assert not fix.ok and "not square" in fix.reason, fix.reason


def test_camera_json_keeps_the_projection(tmp_path):
    from spiralpos.locator import load_camera

    cam = CameraInfo(
        scale_mm_per_px=0.0052,
        projection=Projection(
            stretch=(6.9e-5, 4.6e-5), keystone_per_px=(-1.8e-6, -5.4e-7), sigma=(3e-7, 3e-7, 8e-10, 9e-10)
        ),
    )
    back = load_camera(cam.save(tmp_path / "camera.json"))
    assert back == cam and back.projected and not CameraInfo().projected


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(
        st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True)),
        st.tuples(st.floats()),
        st.text(max_size=3),
        st.none(),
    )
)
def test_bad_projection_is_one_clear_error(bad):
    ok = isinstance(bad, tuple) and len(bad) == 2 and all(math.isfinite(v) and abs(v) <= 1e-3 for v in bad)
    if ok:
        assert CameraInfo(projection=Projection(keystone_per_px=bad)).projection.keystone_per_px == tuple(
            float(v) for v in bad
        )
        return
    with pytest.raises(ConfigError):
        CameraInfo(projection=Projection(keystone_per_px=bad))


def test_check_keystone():
    from spiralpos.locator.integrity import check_keystone
    from spiralpos.locator.limits import DEFAULT_LIMITS as LIMITS

    lim = 1e-6 * LIMITS.max_keystone_ppm
    assert check_keystone((0.0, 0.0)) == "" and check_keystone((0.9 * lim, -0.9 * lim)) == ""
    assert check_keystone((math.nan, math.nan)) == ""
    assert "since its calibration" in check_keystone((1.2 * lim, 0.0))
    assert "since its calibration" in check_keystone((0.0, -1.2 * lim))
    # a strong modelled keystone widens the limit by its relative part
    rel = LIMITS.max_keystone_relative
    assert check_keystone((1.2 * lim, 0.0), (0.5 * lim / rel, 0.0)) == ""
    assert "since its calibration" in check_keystone((1.6 * lim, 0.0), (0.5 * lim / rel, 0.0))
    # ... and a screen edge in view by its factor
    wide = LIMITS.keystone_border_widening
    assert check_keystone((0.0, 0.95 * wide * lim), border=True) == ""
    assert "since its calibration" in check_keystone((0.0, 1.05 * wide * lim), border=True)


def _knocked(twin, base, extra_deg):
    """``base`` (a twin's camera) tilted ``extra_deg`` more about v and 0.3 times it about u."""
    from spiralpos.twin import Twin

    t = math.radians(extra_deg)
    return Twin(
        twin.pattern,
        twin.screen,
        replace(base, tilt_u_rad=base.tilt_u_rad + t, tilt_v_rad=base.tilt_v_rad + 0.3 * t),
        twin.sensor,
    )


def _step(pose):
    return Pose(pose.x_mm + 0.01, pose.y_mm - 0.006, pose.theta_rad + 1e-4, pose.scale_mm_per_px)


def _keystone_cold_and_tracked(twin, pattern, camera, pose, seed):
    """The keystone readings (ppm, the larger axis) of a cold fix at ``pose`` and of the
    tracking fix from it after a step (both must be ok, the second tracked)."""
    rng = np.random.default_rng(seed)
    fix = locate(twin.render(pose, rng).image, pattern, camera)
    assert fix.ok, fix.reason
    tracked = locate(twin.render(_step(pose), rng).image, pattern, camera, prior=fix)
    assert tracked.ok and tracked.diagnostics.tracked, tracked.reason
    return tuple(max(abs(v) for v in f.diagnostics.lattice_keystone_ppm) for f in (fix, tracked))


def test_a_straight_view_keeps_its_keystone(twin, default_pattern, calibrated_camera):
    """Cold and tracked: the straight twin's scale is the same across the frame to its
    noise (within 20 ppm, a seventeenth of what a 0.1 degree tilt at 50 mm makes)."""
    assert max(_keystone_cold_and_tracked(twin, default_pattern, calibrated_camera, VIEWS[2], 12)) < 20.0


def test_a_calibrated_tilt_keeps_its_keystone(tilted_twin, default_pattern, tilted_camera):
    """Through the calibrated 1 degree tilt the scale changes by ~3500 ppm across the frame's
    width, the model's prediction of it within 30 ppm, cold and tracked."""
    assert max(_keystone_cold_and_tracked(tilted_twin, default_pattern, tilted_camera, VIEWS[3], 13)) < 30.0


@pytest.mark.parametrize("calibrated", [False, True])
def test_a_tilt_since_the_calibration_is_refused(
    twin, tilted_twin, default_pattern, calibrated_camera, tilted_camera, calibrated
):
    """A camera tilted 0.1 degree (lens 50 mm away) since its calibration: straight before
    (its fixes had been 100-150 nm off, passing every other test), or calibrated at 1 degree
    and now at 1.1: the keystone test refuses it, naming the cause."""
    base = tilted_twin.camera if calibrated else replace(twin.camera, working_distance_mm=50.0)
    moved = _knocked(twin, base, 0.1)
    cam = tilted_camera if calibrated else calibrated_camera
    for pose in VIEWS[:2]:
        fix = locate(moved.render(pose, np.random.default_rng(14)).image, default_pattern, cam)
        assert not fix.ok and "since its calibration" in fix.reason, fix.reason
        assert max(abs(v) for v in fix.diagnostics.lattice_keystone_ppm) > 200.0


@pytest.mark.parametrize("calibrated", [False, True])
def test_a_camera_knocked_during_a_track_is_refused(
    twin, tilted_twin, default_pattern, calibrated_camera, tilted_camera, calibrated
):
    """The camera tilted 0.1 degree between two frames of a track: the tracking fix from the
    last good one is refused, and so is the cold fix ``locate`` falls back to.  (Before the
    keystone was read on tracking fixes, they were ok and 25-105 nm off at sigma 1-1.7 nm:
    10 views of a 0.5 degree tilt knocked to 0.6, 9 ok.)"""
    base = tilted_twin.camera if calibrated else replace(twin.camera, working_distance_mm=50.0)
    before = tilted_twin if calibrated else twin
    after = _knocked(twin, base, 0.1)
    cam = tilted_camera if calibrated else calibrated_camera
    for k, pose in enumerate(VIEWS[:2]):
        rng = np.random.default_rng([15, k])
        fix = locate(before.render(pose, rng).image, default_pattern, cam)
        assert fix.ok, fix.reason
        tracked = locate(after.render(_step(pose), rng).image, default_pattern, cam, prior=fix)
        assert not tracked.ok and "since its calibration" in tracked.reason, tracked.reason


def test_a_knock_below_the_limit_is_in_the_sigma(twin, default_pattern, calibrated_camera):
    """A tilt changed by 0.01 degree (lens 50 mm away) reads ~25-40 ppm, inside the keystone
    test's limit, and moves the fixes by 5-15 nm: the reading's part beyond its noise goes
    into the sigma (without it 1.3 nm, and these fixes up to ~10 sigma off)."""
    from spiralpos.locator.lattice.curvature import KEYSTONE_NOISE

    after = _knocked(twin, replace(twin.camera, working_distance_mm=50.0), 0.01)
    seen = []
    for k, pose in enumerate(VIEWS):
        rng = np.random.default_rng([16, k])
        fix = locate(twin.render(pose, rng).image, default_pattern, calibrated_camera)
        assert fix.ok, fix.reason
        tracked = locate(after.render(_step(pose), rng).image, default_pattern, calibrated_camera, prior=fix)
        if not tracked.ok:
            continue
        ks = max(abs(v) for v in tracked.diagnostics.lattice_keystone_ppm)
        p = _step(pose)
        err = np.array([tracked.x_mm - p.x_mm, tracked.y_mm - p.y_mm])
        sig = np.array([tracked.sigma_x_mm, tracked.sigma_y_mm])
        assert np.all(np.abs(err) <= 4 * sig), (err * 1e6, sig * 1e6, ks)
        seen.append((float(np.max(np.abs(err))), ks > 1e6 * KEYSTONE_NOISE and bool(np.all(sig > 3e-6))))
    assert len(seen) >= 3 and max(e for e, _ in seen) > 5e-6  # the knock did move them
    assert any(inflated for _, inflated in seen)  # and the sigma took it


def test_a_rolling_shutter_through_the_tilt(tilted_twin, tilted_camera):
    """A rolling-shutter camera.json through the calibrated tilt: the projection's share of
    the readout's slopes is taken out (its stretch alone is 69 ppm, a readout of 0.07 px), so
    a still view reads no motion and 0.02 / 0.5 px during the readout are read and fixed,
    where the global-shutter camera.json's fix is off at 4.5 sigma / refused."""
    rolling = replace(tilted_camera, readout=replace(tilted_camera.readout, rolling_shutter=True))
    still = locate(
        tilted_twin.render(Pose(33.0, 27.0, 2.2, 0.0052), np.random.default_rng(7)).image, tilted_twin.pattern, rolling
    )
    assert still.ok and math.hypot(*still.diagnostics.readout_motion_px) < 0.005
    for pose, length, direction in (
        (Pose(58.03, 12.37, 1.64, 0.005055), 0.02, 135.0),
        (Pose(60.0, 14.0, -2.0, 0.0054), 0.5, 30.0),
    ):
        start, end = readout_move(pose, length, direction)
        r = tilted_twin.render(start, np.random.default_rng(7), motion_to=end, rolling_shutter=True)
        fix = locate(r.image, tilted_twin.pattern, rolling)
        assert fix.ok, fix.reason
        assert z_score(fix, r.pose) < 3.0
        np.testing.assert_allclose(
            fix.diagnostics.readout_motion_px, image_motion_px(start, end, r.image.shape), atol=4e-3
        )
