"""The renderer's symmetries and limits: lattice shifts and turns, the dark bezel."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.pose import Pose
from spiralpos.twin import CameraModel, ScreenModel, SensorModel, Twin

P = 25.4 / 326.0
SMALL = CameraModel(width_px=96, height_px=80)


def test_render_contract(default_pattern, rng):
    twin = Twin(default_pattern, camera=SMALL)
    r = twin.render(Pose(30.1, 20.2, 0.3, 0.0052), rng)
    assert r.image.shape == (80, 96) and r.image.dtype == np.uint8
    assert r.raw is r.image
    assert r.clean.dtype == np.float64 and r.clean.shape == (80, 96)
    assert r.pose == Pose(30.1, 20.2, 0.3, 0.0052)
    d = r.to_dict()
    assert d["pose"]["x_mm"] == 30.1 and d["camera"]["width_px"] == 96
    # the noise is zero-mean about the clean frame
    assert abs(float(np.mean(r.raw - r.clean))) < 0.2


def test_shift_by_one_pitch_is_invisible(white_pattern):
    twin = Twin(white_pattern, camera=SMALL, screen=ScreenModel(black_level=0.0))
    a = twin.expected(Pose(10.0, 7.0, 0.37, 0.0052))
    b = twin.expected(Pose(10.0 + P, 7.0, 0.37, 0.0052))
    c = twin.expected(Pose(10.0 - 2 * P, 7.0 + 3 * P, 0.37, 0.0052))
    assert np.ptp(a) > 50  # the lattice is resolved: the test is not trivial
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c, a, rtol=0, atol=1e-9)
    # and a shift by a fraction of the pitch is visible
    d = twin.expected(Pose(10.0 + P / 7, 7.0, 0.37, 0.0052))
    assert np.abs(d - a).max() > 10


def test_turn_by_90_degrees_over_the_lattice(white_pattern):
    cam = CameraModel(width_px=90, height_px=90)
    twin = Twin(white_pattern, camera=cam, screen=ScreenModel(layout="square", fill_x=0.8, fill_y=0.8))
    x, y = (100 + 0.5) * P, (80 + 0.5) * P  # an LCD pixel centre
    for th in (0.0, 0.21):
        a = twin.expected(Pose(x, y, th, 0.0052))
        b = twin.expected(Pose(x, y, th + math.pi / 2, 0.0052))
        assert np.ptp(a) > 50
        np.testing.assert_allclose(b, np.rot90(a, 1), rtol=0, atol=1e-8)


def test_beyond_the_screen_edge_is_dark(default_pattern):
    sen = SensorModel(dark_offset_dn=3.0)
    twin = Twin(default_pattern, camera=SMALL, sensor=sen)
    pose = Pose(0.05, 0.1, 0.2, 0.0052)
    clean = twin.expected(pose)
    from spiralpos.pose import camera_to_screen_mm

    rows, cols = np.mgrid[0:80, 0:96]
    xy = camera_to_screen_mm(pose, np.stack([cols + 0.5, rows + 0.5], -1), (80, 96))
    # farther outside than the blur's reach, half a pixel diagonal and the pixel-box
    # correction's 3 px stencil: exactly dark
    reach_mm = (6 * 1.53 + 0.8 + 3) * 0.0052
    outside = (xy[..., 0] < -reach_mm) | (xy[..., 1] < -reach_mm)
    inside = (xy[..., 0] > 0.1) & (xy[..., 1] > 0.1)
    assert outside.sum() > 500 and inside.sum() > 500
    assert np.all(clean[outside] == 3.0)
    assert clean[inside].mean() > 50


def test_threads_do_not_change_the_frame(default_pattern):
    cam = CameraModel(width_px=300, height_px=240)
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    a = Twin(default_pattern, camera=cam).expected(pose)
    b = Twin(default_pattern, camera=cam, threads=2).expected(pose)
    np.testing.assert_array_equal(a, b)


def test_a_lit_lcd_pixel_appears_where_the_pose_convention_says(rng):
    from spiralpos.pose import screen_to_camera_px

    from twin_helpers import ArrayPattern

    fb = np.zeros((200, 300), np.uint8)
    fb[93, 141] = 255  # one lit LCD pixel: centre at ((141 + .5) p, (93 + .5) p)
    twin = Twin(
        ArrayPattern(fb),
        camera=CameraModel(width_px=120, height_px=90),
        screen=ScreenModel(layout="square", fill_x=0.5, fill_y=0.5, black_level=0.0),
    )
    for pose in (Pose(141 * P, 93.2 * P, 0.7, 0.0052), Pose(142 * P, 94 * P, -2.5, 0.0047)):
        ph = twin.photons(pose)
        rows, cols = np.mgrid[0:90, 0:120]
        u = float(np.sum(ph * (cols + 0.5)) / ph.sum())
        v = float(np.sum(ph * (rows + 0.5)) / ph.sum())
        want = screen_to_camera_px(pose, np.array([(141.5) * P, (93.5) * P]), (90, 120))
        assert abs(u - want[0]) < 1e-6 and abs(v - want[1]) < 1e-6


def test_stripe_weights_move_the_emission_centroid(rng):
    from spiralpos.pose import screen_to_camera_px

    from twin_helpers import ArrayPattern

    fb = np.zeros((200, 300), np.uint8)
    fb[93, 141] = 255
    twin = Twin(ArrayPattern(fb), camera=CameraModel(width_px=120, height_px=90), screen=ScreenModel(black_level=0.0))
    # weights 0.9 / 1 / 0.7 on stripes at 1/6, 1/2, 5/6 of the pitch: -0.0256 p = -2.0 um
    dx, dy = twin.emission_centroid_mm()
    assert dx == pytest.approx((0.9 / 6 + 0.5 + 0.7 * 5 / 6) / 2.6 * P - 0.5 * P, rel=1e-12)
    assert dx == pytest.approx(-0.0019977, abs=1e-6) and dy == 0.0
    pose = Pose(141 * P, 93.2 * P, 0.4, 0.0052)
    ph = twin.photons(pose)
    rows, cols = np.mgrid[0:90, 0:120]
    u = float(np.sum(ph * (cols + 0.5)) / ph.sum())
    v = float(np.sum(ph * (rows + 0.5)) / ph.sum())
    want = screen_to_camera_px(pose, np.array([141.5 * P + dx, 93.5 * P + dy]), (90, 120))
    assert abs(u - want[0]) < 1e-6 and abs(v - want[1]) < 1e-6
    assert twin.params()["emission_centroid_offset_mm"]["mono"] == [dx, dy]
