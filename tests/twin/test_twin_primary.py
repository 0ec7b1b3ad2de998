"""The twin renders single-primary patterns: only that primary's sub-pixels are driven, the
others stay at the black level."""

from __future__ import annotations

import numpy as np
import pytest

from spiralpos.pattern import Pattern
from spiralpos.pose import Pose
from spiralpos.twin import CameraModel, ScreenModel, SensorModel, Twin

SMALL = CameraModel(width_px=192, height_px=160)
POSE = Pose(30.1, 20.2, 0.3, 0.0052)


def with_primary(pattern, primary):
    pat = Pattern(pattern.screen, pattern.design, primary=primary)
    pat.__dict__["framebuffer"] = pattern.framebuffer  # the same design, not rendered again
    return pat


def test_green_pattern_is_the_white_patterns_green_stripes(default_pattern):
    # a sensor that sees green alone can not tell a green pattern from a white one
    sensor = SensorModel(mono_weights=(0.0, 1.0, 0.0))
    white = Twin(default_pattern, camera=SMALL, sensor=sensor).expected(POSE)
    green = Twin(with_primary(default_pattern, "green"), camera=SMALL, sensor=sensor).expected(POSE)
    np.testing.assert_allclose(green, white, rtol=1e-12, atol=1e-9)


def test_dark_primaries_emit_the_black_level(default_pattern):
    # a sensor blind to green sees a green pattern's red and blue sub-pixels at the black
    # level, everywhere on the screen, lines or not: a lattice, but no spiral
    sensor = SensorModel(mono_weights=(1.0, 0.0, 0.6), read_noise_e=0.0)
    green = with_primary(default_pattern, "green")
    ph = Twin(green, ScreenModel(black_level=0.0), camera=SMALL, sensor=sensor).photons(POSE)
    assert np.abs(ph).max() < 1e-6 * sensor.exposure_photons_per_px
    blk = 0.004
    ph = Twin(green, ScreenModel(black_level=blk), camera=SMALL, sensor=sensor).photons(POSE)
    full = Twin(default_pattern, ScreenModel(black_level=1.0 - 1e-12), camera=SMALL, sensor=sensor).photons(POSE)
    np.testing.assert_allclose(ph, blk * full, rtol=1e-6)


@pytest.mark.parametrize("primary,expect", [("green", 0.0), ("red", -1 / 3), ("blue", 1 / 3)])
def test_emission_centroid_is_the_sub_pixel(default_pattern, primary, expect):
    pat = with_primary(default_pattern, primary)
    exact = Twin(pat, ScreenModel(black_level=0.0), camera=SMALL, sensor=SensorModel(mono_weights=(1.0, 0.6, 0.2)))
    cx, cy = exact.emission_centroid_mm(0)
    assert cx == pytest.approx(expect * pat.screen.pitch_mm, abs=1e-12) and cy == pytest.approx(0.0, abs=1e-12)
    # frame.json records it, and the pattern's primary
    d = exact.params()
    assert d["pattern"]["pattern"]["primary"] == primary
    assert d["emission_centroid_offset_mm"]["mono"][0] == pytest.approx(expect * pat.screen.pitch_mm, abs=1e-12)
    # with the black level b the dark stripes pull it: the weighted mean of the stripes'
    # centres (-1/3, 0, 1/3), the shown one's weight w, the dark ones' b w
    w, b = np.array([1.0, 0.6, 0.2]), ScreenModel().black_level
    k = {"red": 0, "green": 1, "blue": 2}[primary]
    a = b * w
    a[k] = w[k]
    leaky = Twin(pat, camera=SMALL, sensor=SensorModel(mono_weights=tuple(w)))
    want = float(a @ np.array([-1 / 3, 0.0, 1 / 3]) / a.sum()) * pat.screen.pitch_mm
    assert leaky.emission_centroid_mm(0)[0] == pytest.approx(want, abs=1e-12)


def test_white_frames_do_not_change(default_pattern, rng):
    # the single-primary path leaves white patterns' rendering alone (same numbers)
    t = Twin(default_pattern, camera=SMALL)
    assert t._dark is None
    a = t.render(POSE, np.random.default_rng(3)).image
    b = Twin(default_pattern, camera=SMALL).render(POSE, np.random.default_rng(3)).image
    np.testing.assert_array_equal(a, b)
