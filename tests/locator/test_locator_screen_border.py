"""Views across the screen's top or bottom edge: the sigma must cover the border's bias.

In the 4630-pose benchmark, fixes of views crossing a horizontal screen edge had y errors
up to 8.4 nm with a reported sigma of 1.2-1.6 nm (more than 5 sigma: "wrong" by the issue's
rule); the locator now adds BORDER_SYSTEMATIC_MM to the axis normal to a border in view.
"""

from __future__ import annotations

import numpy as np
import pytest

from spiralpos.locator import locate
from spiralpos.locator.uncertainty import BORDER_SYSTEMATIC_MM
from spiralpos.locator.view import borders_in_view
from spiralpos.pose import Pose

# poses of the benchmark's wrong fixes (seed 2026: indices 1684, 3216, 3660, 2743)
BORDER_POSES = [
    (41.909, 47.541, -1.288, 0.005503),
    (42.280, 1.626, -0.375, 0.005490),
    (44.130, 46.863, -0.378, 0.005311),
    (58.111, 0.891, 0.274, 0.005540),
]


def test_borders_in_view(default_pattern):
    w, h = default_pattern.screen.width_mm, default_pattern.screen.height_mm
    shape = (1024, 1280)
    assert borders_in_view(default_pattern, Pose(w / 2, h / 2, 0.3, 0.0052), shape) == (False, False)
    assert borders_in_view(default_pattern, Pose(w / 2, 1.0, 0.3, 0.0052), shape) == (False, True)
    assert borders_in_view(default_pattern, Pose(1.0, h / 2, 0.0, 0.0052), shape) == (True, False)
    assert borders_in_view(default_pattern, Pose(1.0, 1.0, 2.0, 0.0052), shape) == (True, True)


@pytest.mark.parametrize("pose", BORDER_POSES)
def test_border_views_are_honest(twin, default_pattern, calibrated_camera, pose):
    p = Pose(*pose)
    fix = locate(twin.render(p, np.random.default_rng(7)).image, default_pattern, calibrated_camera)
    assert fix.ok, fix.reason
    assert fix.sigma_y_mm >= BORDER_SYSTEMATIC_MM
    err = np.array([fix.x_mm - p.x_mm, fix.y_mm - p.y_mm])
    sig = np.array([fix.sigma_x_mm, fix.sigma_y_mm])
    assert np.all(np.abs(err) <= 5 * sig), (err * 1e6, sig * 1e6)
    assert np.all(np.abs(err) <= 20e-6), err * 1e6


# bottom-edge views where coarse_lattice's half-frame start lies ~0.16 FFT bins from the
# frame's lattice peaks (seed 2026: indices 4538, 4922): the joint refinement of every
# harmonic straight from that start stopped 0.06-0.12 bins short (scale 1.2e-3 and
# 4e-4 off, y 1.4 / 0.44 um at sigma < 3 nm); the fundamentals-only stage first captures it
EDGE_START_POSES = [(57.734888, 0.084185, -2.920237, 0.00524172), (42.545389, 0.158395, -0.807405, 0.00469098)]


@pytest.mark.parametrize("pose", EDGE_START_POSES)
def test_edge_views_with_a_poor_lattice_start(twin, default_pattern, calibrated_camera, pose):
    p = Pose(*pose)
    fix = locate(twin.render(p, np.random.default_rng(11)).image, default_pattern, calibrated_camera)
    assert fix.ok, fix.reason
    assert abs(fix.scale_mm_per_px / p.scale_mm_per_px - 1) < 1e-5
    err = np.array([fix.x_mm - p.x_mm, fix.y_mm - p.y_mm])
    sig = np.array([fix.sigma_x_mm, fix.sigma_y_mm])
    assert np.all(np.abs(err) <= 5 * sig), (err * 1e6, sig * 1e6)
