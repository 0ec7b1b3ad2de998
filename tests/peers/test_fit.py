"""The orthographic pose solver is exact on exact correspondences and refuses bad ones."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from spiralpos.errors import ConfigError
from spiralpos.peers.fit import fit_pose
from spiralpos.pose import Pose, camera_to_screen_mm

HW = (1024, 1280)


def _corners(rng, n=24):
    return rng.uniform((0, 0), (HW[1], HW[0]), size=(n, 2))


@pytest.mark.parametrize("theta", [-math.pi + 1e-9, -2.0, -0.3, 0.0, 1e-6, 0.7, math.pi / 2, 3.0])
@pytest.mark.parametrize("scale", [0.0047, 0.0052, 0.0057])
@pytest.mark.parametrize("model", ["similarity", "affine"])
def test_exact_on_synthetic_corners(rng, theta, scale, model):
    pose = Pose(rng.uniform(0, 88), rng.uniform(0, 50), theta, scale)
    uv = _corners(rng)
    xy = camera_to_screen_mm(pose, uv, HW)
    fit = fit_pose(xy, uv, HW, model=model)
    assert fit.success, fit.reason
    assert fit.x_mm == pytest.approx(pose.x_mm, abs=1e-10)
    assert fit.y_mm == pytest.approx(pose.y_mm, abs=1e-10)
    assert math.remainder(fit.theta_rad - theta, 2 * math.pi) == pytest.approx(0, abs=1e-11)
    assert fit.scale_mm_per_px == pytest.approx(scale, rel=1e-11)
    assert fit.rms_residual_px < 1e-8 and fit.n_used == len(uv)


def test_affine_reads_position_under_anisotropy(rng):
    uv = _corners(rng)
    a = np.array([[0.0052, 0.0001], [-0.00005, 0.0051]])
    xy = np.array([30.0, 20.0]) + (uv - (HW[1] / 2, HW[0] / 2)) @ a.T
    fit = fit_pose(xy, uv, HW, model="affine")
    assert fit.success and (fit.x_mm, fit.y_mm) == pytest.approx((30.0, 20.0), abs=1e-12)
    assert np.allclose(fit.affine, a, atol=1e-15)
    sim = fit_pose(xy, uv, HW, model="similarity")
    assert sim.success and sim.rms_residual_px > 1.0  # the similarity can not follow it


def test_outliers_are_rejected(rng):
    pose = Pose(40.0, 25.0, 0.4, 0.0052)
    uv = _corners(rng, 40)
    xy = camera_to_screen_mm(pose, uv, HW)
    noisy = uv + rng.normal(0, 0.05, uv.shape)
    noisy[:3] += (25.0, -40.0)  # three mis-assigned corners
    fit = fit_pose(xy, noisy, HW)
    assert fit.success and fit.n_used == 37
    assert math.hypot(fit.x_mm - 40.0, fit.y_mm - 25.0) < 0.0052 * 0.05
    keep_all = fit_pose(xy, noisy, HW, reject_k=math.inf)
    assert keep_all.n_used == 40 and math.hypot(keep_all.x_mm - 40.0, keep_all.y_mm - 25.0) > 0.01


def test_poorly_posed_problems_are_failures_not_answers(rng):
    pose = Pose(40.0, 25.0, 0.4, 0.0052)
    uv = _corners(rng, 6)
    xy = camera_to_screen_mm(pose, uv, HW)
    few = fit_pose(xy[:2], uv[:2], HW)
    assert not few.success and "need 3" in few.reason and math.isnan(few.x_mm)
    same = fit_pose(np.repeat(xy[:1], 5, 0), np.repeat(uv[:1], 5, 0), HW)
    assert not same.success
    line_uv = np.stack([np.linspace(0, 1000, 6), np.full(6, 300.0)], axis=1)
    line = fit_pose(camera_to_screen_mm(pose, line_uv, HW), line_uv, HW, model="affine")
    assert not line.success and "degenerate" in line.reason
    mirrored = fit_pose(xy * (-1, 1), uv, HW, model="affine")
    assert not mirrored.success and "mirrored" in mirrored.reason
    nan = xy.copy()
    nan[0] = np.nan
    assert fit_pose(nan, uv, HW).n_used == 5  # a NaN point is dropped, not propagated
    with pytest.raises(ConfigError):
        fit_pose(xy, uv[:3], HW)
    with pytest.raises(ConfigError):
        fit_pose(xy, uv, HW, model="projective")


@settings(max_examples=60, deadline=None)
@given(
    arrays(
        np.float64,
        st.tuples(st.integers(0, 12), st.just(2)),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=64),
    ),
    arrays(np.float64, st.tuples(st.integers(0, 12), st.just(2)), elements=st.floats(-1e6, 1e6)),
)
def test_any_input_gives_a_result_or_a_config_error(xy, uv):
    try:
        fit = fit_pose(xy, uv, HW)
    except ConfigError:
        assert len(xy) != len(uv)
        return
    assert fit.success in (True, False)
    if fit.success:
        assert all(math.isfinite(v) for v in (fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px))
    else:
        assert fit.reason and math.isnan(fit.x_mm)
