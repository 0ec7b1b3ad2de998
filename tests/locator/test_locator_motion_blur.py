"""Frames exposed while the camera moves: a lattice fix is honest or refused.

A uniform move of L px along a lattice axis during the exposure multiplies harmonic m
by sinc(m L / period): at a third of the period the 3rd harmonic is gone, and past it
its sign turns.  The calibrated floor of such a harmonic (camera.json's
``lattice_scatter_mm``, from still frames) must rise with the loss of depth
(``harmonic_contrast``), or the fused position follows its noise-and-edges phase.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from spiralpos.locator import CameraInfo, load_camera, locate
from spiralpos.locator.fusion import CONTRAST_DEAD_BAND, depth_loss, floor_factors, lost_share
from spiralpos.locator.models.camera import LatticeOffsets
from spiralpos.pose import Pose


def _smeared(twin, pose, length_px, direction_rad, rng):
    d = length_px * pose.scale_mm_per_px
    dx, dy = 0.5 * d * math.cos(direction_rad), 0.5 * d * math.sin(direction_rad)
    start = Pose(pose.x_mm - dx, pose.y_mm - dy, pose.theta_rad, pose.scale_mm_per_px)
    end = Pose(pose.x_mm + dx, pose.y_mm + dy, pose.theta_rad, pose.scale_mm_per_px)
    return twin.render(start, rng, motion_to=end)


def _z(fix, truth):
    return max(abs(fix.x_mm - truth.x_mm) / fix.sigma_x_mm, abs(fix.y_mm - truth.y_mm) / fix.sigma_y_mm)


# (pose, smear px, direction on the screen): the first two were fixes 120 nm and 1.16 um
# off at 6.8 and 17 sigma before the floors followed the depth
CASES = [
    (Pose(21.0529, 16.4857, -0.18068, 0.0052185), 7.0, math.radians(-135.8)),
    (Pose(21.0529, 16.4857, -0.18068, 0.0052185), 7.0, math.radians(-90.0)),
    (Pose(45.0, 30.0, 0.35, 0.0050), 5.2, math.radians(0.35 * 180 / math.pi)),
    (Pose(60.0, 12.0, 2.2, 0.0054), 11.0, math.radians(40.0)),
]


@pytest.mark.parametrize("pose, length_px, direction", CASES)
def test_smeared_frame_is_honest_or_refused(twin, calibrated_camera, pose, length_px, direction):
    rng = np.random.default_rng(5151)
    r = _smeared(twin, pose, length_px, direction, rng)
    fix = locate(r.image, twin.pattern, calibrated_camera)
    if fix.ok:
        assert _z(fix, r.pose) < 5.0, (fix.x_mm - r.pose.x_mm, fix.y_mm - r.pose.y_mm, fix.sigma_x_mm)
        assert math.hypot(fix.x_mm - r.pose.x_mm, fix.y_mm - r.pose.y_mm) < 5e-3


def test_the_first_case_needs_the_depth(twin, calibrated_camera):
    # the same frame with the calibration's depth forgotten (camera.json before it): the
    # fix is the confident wrong one this guards against.  (The squareness test now refuses
    # this frame too, its smear reads 24 ppm: off here, to show what the depth alone does.)
    from spiralpos.locator.limits import DEFAULT_LIMITS

    limits = replace(DEFAULT_LIMITS, max_non_square_ppm=math.inf)
    pose, length_px, direction = CASES[0]
    r = _smeared(twin, pose, length_px, direction, np.random.default_rng(5151))
    blind = replace(
        calibrated_camera, lattice=replace(calibrated_camera.lattice, contrast=((math.nan,) * 3, (math.nan,) * 3))
    )
    bad = locate(r.image, twin.pattern, blind, limits=limits)
    good = locate(r.image, twin.pattern, calibrated_camera, limits=limits)
    assert bad.ok and _z(bad, r.pose) > 5.0
    assert not good.ok or _z(good, r.pose) < 5.0


def test_still_frames_keep_their_floors(twin, calibrated_camera, rng):
    # within the dead band nothing changes: a still frame's fix is the same with and
    # without the depth reference
    pose = Pose(33.0, 27.0, 1.1, 0.0049)
    frame = twin.render(pose, rng).image
    blind = replace(
        calibrated_camera, lattice=replace(calibrated_camera.lattice, contrast=((math.nan,) * 3, (math.nan,) * 3))
    )
    a, b = locate(frame, twin.pattern, calibrated_camera), locate(frame, twin.pattern, blind)
    assert a.ok and b.ok
    assert a.x_mm == b.x_mm and a.y_mm == b.y_mm and a.sigma_x_mm == b.sigma_x_mm


def test_calibration_records_the_depth(calibrated_camera):
    hc = np.array(calibrated_camera.lattice.contrast)
    assert hc.shape == (2, 3) and np.all(np.isfinite(hc)) and np.all((hc > 0.005) & (hc < 1.0))


def test_depth_loss_and_floor_factors():
    ref = (0.1, 0.05, 0.2)
    assert np.all(depth_loss([10.0, 5.0, 20.0], 100.0, ref) == 1.0)  # at the reference
    assert np.all(depth_loss([10.0, 5.0, 20.0], 100.0, None) == 1.0)  # no reference
    assert np.all(depth_loss([10.0, 5.0, 20.0], math.nan, ref) == 1.0)  # no level
    loss = depth_loss([10.0, 5.0, 2.0], 100.0, ref)  # the 3rd lost 10x
    assert loss[0] == 1.0 and loss[1] == 1.0 and loss[2] == pytest.approx(10.0)
    f = floor_factors(loss)
    assert f[0] == 1.0 and f[2] == pytest.approx((10.0 / CONTRAST_DEAD_BAND) ** 2)
    # within the dead band: unchanged; a NaN reference entry: unchanged
    assert floor_factors(depth_loss([7.0], 100.0, (0.1,)))[0] == 1.0
    assert depth_loss([1.0], 100.0, (math.nan,))[0] == 1.0
    assert floor_factors(depth_loss([0.0], 100.0, (0.1,)))[0] > 1e6  # gone: no weight


def test_lost_share():
    pitch = 0.0779
    hs = (1, 2, 3)
    scatter = (13e-6, 5.7e-6, 0.1e-6)  # the stripe axis: the 3rd carries it
    amps = np.array([20.0, 8.0, 13.0])
    pv = 2e-6 / amps**2  # phase variance x amplitude^2: one constant
    still = lost_share(pv, amps, np.ones(3), scatter, hs, pitch)
    assert still == 0.0
    gone3 = lost_share(pv, amps * [1.0, 0.5, 0.01], [1.0, 2.0, 100.0], scatter, hs, pitch)
    assert gone3 > 0.9  # what it rested on is gone
    gone1 = lost_share(pv, amps * [0.05, 1.0, 1.0], [20.0, 1.0, 1.0], scatter, hs, pitch)
    assert gone1 < 0.05  # a harmonic it hardly used
    assert lost_share(pv, amps, np.ones(3), None, hs, pitch) == 0.0  # not calibrated


def test_camera_json_keeps_the_depth(tmp_path):
    cam = CameraInfo(lattice=LatticeOffsets(contrast=((0.15, 0.058, 0.1), (0.38, math.nan, 0.042))))
    back = load_camera(cam.save(tmp_path / "camera.json"))
    assert back.lattice.contrast[0] == cam.lattice.contrast[0]
    assert math.isnan(back.lattice.contrast[1][1]) and back.lattice.contrast[1][2] == 0.042
    from spiralpos.errors import ConfigError

    for bad in (((0.1, 0.1), (0.1, 0.1)), ((0.1, 0.1, -0.1), (0.1, 0.1, 0.1)), ((0.1, math.inf, 0.1), (0.1,) * 3), "x"):
        with pytest.raises(ConfigError):
            CameraInfo(lattice=LatticeOffsets(contrast=bad))
