"""Single-primary patterns: uncalibrated fixes at nanometres, whatever the sensor's colour.

A white pattern's uncalibrated fix is micrometres off (the sensor's unequal weights of the
R, G, B stripes move the lattice's light centroid) and says so (p/8 of sigma).  A pattern
with one primary lit puts its light at that sub-pixel's centre by the layout: no
calibration needed, every harmonic used, the dark sub-pixels' black level fitted out.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator import CameraInfo, locate
from spiralpos.locator.models.primary import LAYOUT_SIGMA_MM, leak_shifts, primary_lattice
from spiralpos.locator.models.screen_response import ScreenResponse
from spiralpos.pattern import Pattern
from spiralpos.pose import Pose
from spiralpos.twin import SensorModel, Twin

UNCALIBRATED = CameraInfo(scale_mm_per_px=0.0052)
# a sensor whose weights of R, G, B are far from symmetric: white's uncalibrated x is
# p/4 (19.5 um) off, and a green pattern's dark R and B stripes leak 14 nm into the
# x fundamental at the twin's black level of 1/1000
RED_HEAVY = SensorModel(mono_weights=(1.0, 0.6, 0.2))


def _shown(pattern, primary):
    pat = Pattern(pattern.screen, pattern.design, primary=primary)
    pat.__dict__["framebuffer"] = pattern.framebuffer  # the same design, not rendered again
    return pat


@pytest.fixture(scope="module")
def green(default_pattern):
    return _shown(default_pattern, "green")


@pytest.fixture(scope="module")
def red(default_pattern):
    return _shown(default_pattern, "red")


def _random_pose(rng) -> Pose:
    return Pose(
        rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), 0.0052 * rng.uniform(0.97, 1.03)
    )


def test_green_fixes_uncalibrated_are_within_their_nanometre_sigma(green, rng):
    twin = Twin(green, sensor=RED_HEAVY)
    errors = []
    for _ in range(4):
        pose = _random_pose(rng)
        fix = locate(twin.render(pose, rng).image, green, UNCALIBRATED)
        assert fix.ok, fix.reason
        assert fix.source == "lattice"
        e = np.array([fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm])
        s = np.array([fix.sigma_x_mm, fix.sigma_y_mm])
        assert np.all(s < 5e-6), s  # nanometres, not white's 9.7 um
        assert np.all(s > LAYOUT_SIGMA_MM)
        assert np.all(np.abs(e) < 4.0 * s), (e, s)
        errors.append(e)
    errors = np.array(errors)
    # the leak (14 nm in the x fundamental) is fitted out, not averaged in
    assert abs(errors[:, 0].mean()) < 3e-6
    assert np.sqrt(np.mean(errors**2)) < 2.5e-6


def test_white_is_micrometres_off_where_green_is_not(default_pattern, green):
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    fw = locate(
        Twin(default_pattern, sensor=RED_HEAVY).render(pose, np.random.default_rng(1)).image,
        default_pattern,
        UNCALIBRATED,
    )
    fg = locate(Twin(green, sensor=RED_HEAVY).render(pose, np.random.default_rng(1)).image, green, UNCALIBRATED)
    assert fw.ok and fg.ok
    p = default_pattern.screen.pitch_mm
    assert abs(fw.x_mm - pose.x_mm) > p / 5 and fw.sigma_x_mm == pytest.approx(p / 8, rel=0.01)
    assert abs(fg.x_mm - pose.x_mm) < 4 * fg.sigma_x_mm < 2e-5


def test_red_pattern_offset_is_a_third_of_a_pitch(red, green):
    p = red.screen.pitch_mm
    ref = primary_lattice(red)
    assert ref.offset_mm == pytest.approx((-p / 3, 0.0), abs=1e-15)
    assert np.allclose(ref.harmonic_offsets_mm, ((-p / 3, -p / 3), (0.0, 0.0)), rtol=0, atol=1e-15)
    assert primary_lattice(green).offset_mm == (0.0, 0.0)
    pose = Pose(47.3, 31.9, -2.1, 0.0051)
    frame = Twin(red, sensor=SensorModel(mono_weights=(0.45, 1.0, 0.85))).render(pose, np.random.default_rng(2)).image
    fix = locate(frame, red, UNCALIBRATED)
    assert fix.ok, fix.reason
    assert abs(fix.x_mm - pose.x_mm) < 4 * fix.sigma_x_mm and fix.sigma_x_mm < 5e-6
    assert abs(fix.y_mm - pose.y_mm) < 4 * fix.sigma_y_mm
    # the same frame taken for a green pattern's: the whole drawing and the lattice both
    # read p/3 to the right of where the red stripes are
    as_green = locate(frame, green, UNCALIBRATED)
    assert as_green.ok, as_green.reason
    assert as_green.x_mm - pose.x_mm == pytest.approx(p / 3, abs=1e-5)
    assert as_green.y_mm - pose.y_mm == pytest.approx(0.0, abs=1e-5)


def test_a_white_calibration_does_not_apply_to_a_green_pattern(green, default_pattern):
    # camera.json's lattice describes the white pattern's light (here: 8.75 um off, every
    # harmonic), its polish a white screen response; a green pattern's fix uses neither
    cam = CameraInfo(
        scale_mm_per_px=0.0052,
        lattice={
            "offset_mm": (8.75e-3, 0.0),
            "offset_sigma_mm": (1e-6, 1e-6),
            "harmonic_offsets_mm": ((0.0, 0.0), (0.0, 0.0)),
        },
        screen_response=ScreenResponse(),
    )
    pose = Pose(60.2, 14.8, 0.9, 0.0052)
    fix = locate(Twin(green).render(pose, np.random.default_rng(3)).image, green, cam)
    assert fix.ok, fix.reason
    assert abs(fix.x_mm - pose.x_mm) < 4 * fix.sigma_x_mm < 2e-5
    assert fix.source == "lattice" and fix.diagnostics.polish.startswith("not polished: the screen response models")


def test_leak_shifts_by_layout(green, default_pattern):
    (xs, sigma), ys = leak_shifts(green, (1, 2, 3))
    assert xs == pytest.approx((1.0, -0.5, 0.0), abs=1e-12) and sigma > 0 and ys is None
    assert leak_shifts(default_pattern, (1, 2, 3)) == (None, None)
