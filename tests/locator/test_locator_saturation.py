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
    assert saturated_fraction(np.full((8, 8), 100, np.uint8)) == 0.0  # a pile in the lower half: no clip
    assert saturated_fraction(np.zeros((8, 8), np.uint8)) == 0.0


@pytest.mark.parametrize("top", [1023, 4095, 16383, 65535])
def test_fraction_of_uint16_at_its_bit_depth(top):
    # a spread of levels (as a sensor's noise makes), 10 % of the sampled pixels clipped
    a = np.random.default_rng(top).integers(top // 4, top // 2, (40, 50)).astype(np.uint16)
    a[::4][:, :5] = top
    assert saturated_fraction(a) == pytest.approx(0.1)
    a[a == top] = top - 1  # a full well below the top code: still the clip level
    assert saturated_fraction(a) == pytest.approx(0.1)
    tail = np.random.default_rng(top).integers(top // 4, top - 1, (40, 50)).astype(np.uint16)
    assert saturated_fraction(tail) == 0.0  # largest value not piled up: nothing clipped


@pytest.mark.parametrize("shift", [0, 4])
def test_a_clip_below_the_top_code_is_seen(rng, shift):
    # 12-bit data (LSB- or MSB-aligned in 16 bits) whose full well fills at 3900 DN
    a = np.clip(rng.normal(2600, 700, (256, 320)), 0, 3900).astype(np.uint16) << shift
    expected = np.count_nonzero(a[::4] == a.max()) / a[::4].size
    assert 0.02 < expected < 0.1
    assert saturated_fraction(a) == pytest.approx(expected)


def test_msb_aligned_12_bit_frame_at_twice_the_exposure_says_lower_it(twin, calibrated_camera, rng):
    # the case: refused as "harmonics disagree", not as the clipped frame it is
    img = twin.render(Pose(33.0, 27.0, 1.1, 0.0052), rng).image.astype(np.uint32)
    frame12 = np.minimum(img * 32, 4095).astype(np.uint16) << 4  # 2x exposure, top value 65520
    assert frame12.max() == 65520
    fix = locate(frame12, twin.pattern, calibrated_camera)
    assert not fix.ok and "lower the exposure" in fix.reason, fix.reason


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
