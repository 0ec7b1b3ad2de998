"""The Taylor-carried lattice sums (one pass less) agree with a real pass at the solution."""

from __future__ import annotations

import math

import numpy as np

from spiralpos.locator.frontend import extract_plane
from spiralpos.locator.lattice import core as L
from spiralpos.pose import Pose


def test_extrapolated_sums_match_a_full_pass(twin, rng, monkeypatch):
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    plane = extract_plane(twin.render(pose, rng).image)
    # a tracking start: the true lattice turned by 0.1 mrad (a frame-to-frame rotation)
    kappa0 = 2 * math.pi * pose.scale_mm_per_px / twin.pattern.screen.pitch_mm
    phi0 = float(-pose.theta_rad + 1e-4)
    phi0 = (phi0 + math.pi / 4) % (math.pi / 2) - math.pi / 4
    passes = []
    real_sums = L.harmonic_sums
    monkeypatch.setattr(L, "harmonic_sums", lambda *a: passes.append(1) or real_sums(*a))
    k_ex, p_ex, res_ex, hp_ex, used = L.refine_joint(plane, kappa0, phi0, iterations=1, extrapolate_rad=0.05)
    assert len(passes) == 1  # the second pass was saved
    monkeypatch.setattr(L, "harmonic_sums", real_sums)
    # the same Newton step, then a true pass over the frame at the new k
    k_1, p_1, _, _, _ = L.refine_joint(plane, kappa0, phi0, iterations=1)
    assert k_ex == k_1 and p_ex == p_1
    ka, kb, _, _ = L.joint_k(k_ex, p_ex)
    kvec = np.array([m * (ka if ax == 0 else kb) for ax, m in used])
    hu, hv = L.refinement_window(plane.shape[1]).astype(float), L.refinement_window(plane.shape[0]).astype(float)
    true = dict(zip(used, L.harmonic_sums(plane, kvec, hu, hv)))
    for pm in used:
        f_ex, f_true = res_ex[pm][0], true[pm][0]
        # phase to 1e-5 rad (0.04 nm at the third harmonic's 26 um period; measured ~1e-7)
        assert abs(np.angle(f_ex / f_true)) < 1e-5, pm
        assert abs(abs(f_ex) / abs(f_true) - 1) < 1e-3, pm


def test_no_extrapolation_for_a_far_start(twin, rng):
    # a start a quarter bin away: the first step is too large to carry the sums; the result
    # must equal the plain iteration's
    pose = Pose(50.0, 22.0, 1.6, 0.0052)
    plane = extract_plane(twin.render(pose, rng).image)
    kappa0 = 2 * math.pi * pose.scale_mm_per_px / twin.pattern.screen.pitch_mm * (1 + 2e-3)
    phi0 = (-pose.theta_rad + math.pi / 4) % (math.pi / 2) - math.pi / 4
    a = L.refine_joint(plane, kappa0, phi0, iterations=2, extrapolate_rad=0.05)
    b = L.refine_joint(plane, kappa0, phi0, iterations=2)
    assert a[0] == b[0] and a[1] == b[1]


def test_weighted_frame_from_the_decimated_weight_is_that_of_the_upsampled_one(rng):
    from spiralpos.locator.frontend import upsample_weight

    plane = rng.integers(0, 256, (96, 128), dtype=np.uint8)
    small = rng.random((24, 32)).astype(np.float32)  # whole 4 x 4 blocks
    hu, hv = L.refinement_window(128).astype(float), L.refinement_window(96).astype(float)
    img_s, sw_s, c_s = L.weighted_frame(plane, hu, hv, weight_small=(small, 4))
    full = upsample_weight(small, plane.shape, 4)
    img_f, sw_f, c_f = L.weighted_frame(plane, hu, hv, weight=full)
    # the same weight on whole blocks (tests/locator/test_locator_kernels_lattice.py: bit for
    # bit); the sums in another order, to float32 rounding
    assert abs(c_s - c_f) < 1e-6 * c_f
    np.testing.assert_allclose(img_s, img_f, rtol=0, atol=1e-4)
    np.testing.assert_allclose(sw_s, sw_f, rtol=1e-6)
    # what it is: (I - c) W, c the weighted mean of every 4th row and column
    sub = (slice(None, None, 4), slice(None, None, 4))
    c_ref = float(np.sum(plane[sub].astype(np.float64) * full[sub]) / np.sum(full[sub], dtype=np.float64))
    assert abs(c_f - c_ref) < 1e-9 * c_ref
    np.testing.assert_allclose(img_f, (plane.astype(np.float32) - np.float32(c_f)) * full, rtol=0, atol=1e-4)
    assert sw_f[2] == float(plane.sum(dtype=np.int64))


def test_weighted_frame_takes_one_weight(rng):
    import pytest

    plane = rng.integers(0, 256, (64, 64), dtype=np.uint8)
    hu = hv = L.refinement_window(64).astype(float)
    with pytest.raises(ValueError, match="one of them"):
        L.weighted_frame(plane, hu, hv)
    with pytest.raises(ValueError, match="one of them"):
        L.weighted_frame(
            plane, hu, hv, weight=np.ones((64, 64), np.float32), weight_small=(np.ones((16, 16), np.float32), 4)
        )
