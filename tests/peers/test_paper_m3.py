"""The paper's method 3 as a peer row: samples of one line, then the centre, never a crash."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos import pattern_preset
from spiralpos.errors import ConfigError
from spiralpos.peers.paper_m3 import PaperMethod3Locator, line_samples
from spiralpos.pose import Pose
from spiralpos.twin import Twin


@pytest.fixture(scope="module")
def paper():
    pat = pattern_preset("paper")
    return pat, Twin(pat)


def test_line_samples_are_ordered_mass_centres_on_the_line():
    import cv2

    img = np.full((1024, 1280), 200, np.uint8)
    # a dark line 30 px wide from (100, 200) to (1100, 800), drawn with sub-pixel precision
    cv2.line(img, (100 * 16, 200 * 16), (1100 * 16, 800 * 16), 20, 30, cv2.LINE_AA, shift=4)
    pts, why = line_samples(img, period_px=15.0, line_width_px=30.0, decimation=4, sample_px=32.0)
    assert not why and len(pts) > 25
    d = np.diff(pts, axis=0)
    direction = np.array([1000.0, 600.0]) / math.hypot(1000, 600)
    assert np.all(d @ direction > 0) or np.all(d @ direction < 0)  # ordered along the line
    steps = np.hypot(*d.T)
    assert np.median(steps) == pytest.approx(32.0, rel=0.05)
    # distance of every sample from the line's axis, px
    off = np.abs((pts - (100, 200)) @ np.array([-direction[1], direction[0]]))
    assert off.max() < 1.0


def test_near_the_centre_method_3_gives_a_position(paper):
    pat, twin = paper
    cx, cy = pat.design.centre_mm
    pose = Pose(cx + 3.0, cy, 0.3)
    fix = PaperMethod3Locator(pat).locate(
        twin.render(pose, np.random.default_rng(3)).image, theta_rad=0.3, scale_mm_per_px=pose.scale_mm_per_px
    )
    assert fix.status == "ok", fix.reason
    # the paper's method on a real-looking frame: hundreds of micrometres, not nanometres
    assert math.hypot(fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm) < 1.0


def test_views_without_a_line_are_no_fix(paper):
    pat, twin = paper
    loc = PaperMethod3Locator(pat)
    far = Pose(80.0, 45.0, 0.0)  # far out, between windings
    for frame in (
        twin.render(far, np.random.default_rng(1)).image,
        np.zeros((1024, 1280), np.uint8),
        np.full((1024, 1280), 255, np.uint8),
    ):
        fix = loc.locate(frame, theta_rad=0.0, scale_mm_per_px=0.0052)
        assert fix.status == "no_fix" and fix.reason


def test_bad_settings():
    with pytest.raises(ConfigError):
        PaperMethod3Locator(pattern_preset("default"))  # 15 arms: not the paper's single arm
    with pytest.raises(ConfigError):
        PaperMethod3Locator(pattern_preset("paper"), sample_px=0.0)
