"""A clipped frame is refused with a reason that says so (its lattice is not the calibrated
one: at 1.3 times the default twin's exposure every fix's harmonics disagreed, at 2 times
fixes were 24-36 nm off)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.locator import locate
from spiralpos.locator.frontend import saturated_fraction
from spiralpos.locator.integrity import check_saturation
from spiralpos.locator.limits import DEFAULT_LIMITS as LIMITS
from spiralpos.pose import Pose
from spiralpos.twin import Twin


def test_fraction_of_uint8():
    a = np.zeros((64, 80), np.uint8)
    a[::4][:, :8] = 255  # 8 of 80 pixels in every sampled row
    assert saturated_fraction(a) == pytest.approx(0.1)
    assert saturated_fraction(np.full((8, 8), 254, np.uint8)) == 0.0


@pytest.mark.parametrize("top", [1023, 4095, 16383, 65535])
def test_fraction_of_uint16_at_its_bit_depth(top):
    a = np.full((40, 50), top // 2, np.uint16)
    a[::4][:, :5] = top
    assert saturated_fraction(a) == pytest.approx(0.1)
    a[a == top] = top - 1  # largest value not a top code: nothing clipped
    assert saturated_fraction(a) == 0.0


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.sampled_from([np.uint8, np.uint16]), st.integers(0, 2**16 - 1))
def test_fraction_is_a_fraction(h, w, dtype, seed):
    rng = np.random.default_rng(seed)
    hi = 256 if dtype == np.uint8 else 2**16
    a = rng.integers(0, hi, (h, w)).astype(dtype)
    f = saturated_fraction(a)
    assert 0.0 <= f <= 1.0 and math.isfinite(f)


def test_check_saturation():
    lim = LIMITS.max_saturated_fraction
    assert check_saturation(0.0) == "" and check_saturation(lim) == "" and check_saturation(math.nan) == ""
    assert "saturated" in check_saturation(1.5 * lim)


@pytest.mark.parametrize("exposure, refused", [(1.0, False), (1.3, True), (2.0, True)])
def test_overexposed_frame(twin, calibrated_camera, exposure, refused):
    bright = Twin(
        twin.pattern,
        sensor=replace(twin.sensor, exposure_photons_per_px=twin.sensor.exposure_photons_per_px * exposure),
    )
    pose = Pose(40.0, 25.0, 0.6, 0.0051)
    fix = locate(bright.render(pose, np.random.default_rng(6161)).image, twin.pattern, calibrated_camera)
    if refused:
        assert not fix.ok and "saturated" in fix.reason
        assert fix.diagnostics.saturated_fraction > LIMITS.max_saturated_fraction
    else:
        assert fix.ok and fix.diagnostics.saturated_fraction == 0.0
        assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm
