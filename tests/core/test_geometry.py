"""Log-spiral identities at random points: constant angle, arc length, curvature, spacing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.errors import ConfigError
from spiralpos.geometry import LogSpiral, wrap_angle_rad


def random_spiral(rng) -> LogSpiral:
    return LogSpiral(
        a_mm=float(rng.uniform(0.5, 20)),
        b=float(rng.uniform(0.02, 0.5)),
        arms=int(rng.integers(1, 16)),
        phase_rad=float(rng.uniform(-math.pi, math.pi)),
        centre_mm=(float(rng.uniform(-50, 50)), float(rng.uniform(-50, 50))),
    )


@pytest.mark.parametrize("trial", range(5))
def test_constant_angle_between_radius_and_tangent(rng, trial):
    sp = random_spiral(rng)
    t = rng.uniform(-20, 20, 200)
    arm = int(rng.integers(sp.arms))
    p = sp.point_mm(t, arm)
    radial = (p - np.array(sp.centre_mm)) / sp.radius_mm(t)[:, None]
    cos_angle = np.sum(radial * sp.tangent(t, arm), axis=1)
    np.testing.assert_allclose(cos_angle, math.cos(sp.alpha_rad), atol=1e-12)
    assert sp.alpha_rad == pytest.approx(math.atan(1 / sp.b))


def test_paper_alpha():
    # the paper: a = 1, b = 0.05 gives alpha = 87.1376 degrees (Eq. 2)
    assert math.degrees(LogSpiral(1.0, 0.05).alpha_rad) == pytest.approx(87.1376, abs=5e-5)


@pytest.mark.parametrize("trial", range(5))
def test_arc_length_against_quadrature(rng, trial):
    sp = random_spiral(rng)
    t0, t1 = sorted(rng.uniform(-10, 10, 2))
    tt = np.linspace(t0, t1, 200001)
    speed = sp.radius_mm(tt) * math.hypot(1, sp.b)  # |dP/dt| = r sqrt(1 + b^2)
    numeric = np.trapezoid(speed, tt)
    assert sp.arc_length_mm(t0, t1) == pytest.approx(numeric, rel=1e-9)
    # the chord of many small steps approaches the closed form too
    p = sp.point_mm(tt)
    assert np.sum(np.hypot(*np.diff(p, axis=0).T)) == pytest.approx(sp.arc_length_mm(t0, t1), rel=1e-8)


@pytest.mark.parametrize("d_mm", [0.001, 0.05, 0.5])
def test_equal_arc_sampling(rng, d_mm):
    sp = random_spiral(rng)
    t = sp.sample_equal_arc(-2.0, 3.0, d_mm)
    s = sp.arc_length_mm(-2.0, t)
    np.testing.assert_allclose(np.diff(s), d_mm, rtol=1e-9, atol=1e-12)
    assert s[0] == pytest.approx(0.0, abs=1e-12)
    assert sp.arc_length_mm(t[-1], 3.0) < d_mm


@pytest.mark.parametrize("trial", range(3))
def test_curvature_against_finite_differences(rng, trial):
    sp = random_spiral(rng)
    t = rng.uniform(-5, 5, 50)
    h = 1e-4
    p0, p1, p2 = sp.point_mm(t - h), sp.point_mm(t), sp.point_mm(t + h)
    d1 = (p2 - p0) / (2 * h)
    d2 = (p2 - 2 * p1 + p0) / h**2
    kappa = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.hypot(*d1.T) ** 3
    np.testing.assert_allclose(kappa, sp.curvature_per_mm(t), rtol=1e-5)


@pytest.mark.parametrize("trial", range(5))
def test_arm_spacing_along_a_ray(rng, trial):
    sp = random_spiral(rng)
    t = rng.uniform(-5, 5, 100)
    arm = rng.integers(sp.arms, size=100)
    p = np.array([sp.point_mm(ti, int(k)) for ti, k in zip(t, arm)])
    c = np.array(sp.centre_mm)
    outward = c + (p - c) * (1 + sp.spacing_ratio)
    a = sp.assign(outward)
    np.testing.assert_allclose(a.phase_residual_rad, 0, atol=1e-9)
    np.testing.assert_array_equal(a.arm, (arm - 1) % sp.arms)  # the next arm outwards
    halfway = c + (p - c) * (1 + sp.spacing_ratio / 2)
    assert np.all(np.abs(sp.assign(halfway).phase_residual_rad) > 0.3 * math.pi / sp.arms)
    np.testing.assert_allclose(sp.radial_spacing_mm(sp.radius_mm(t)), sp.radius_mm(t) * sp.spacing_ratio)


@pytest.mark.parametrize("trial", range(5))
def test_assign_recovers_arm_parameter_and_distance(rng, trial):
    sp = random_spiral(rng)
    t = rng.uniform(-5, 5, 300)
    arm = rng.integers(sp.arms, size=300)
    p = np.stack([sp.point_mm(ti, int(k)) for ti, k in zip(t, arm)])
    a = sp.assign(p)
    np.testing.assert_array_equal(a.arm, arm)
    np.testing.assert_allclose(wrap_angle_rad(a.t - t), 0, atol=1e-9)
    np.testing.assert_allclose(a.phase_residual_rad, 0, atol=1e-9)
    # a small step along the normal (towards the centre side) is a positive distance
    r = sp.radius_mm(t)
    delta = 1e-3 * r * sp.spacing_ratio
    n = np.stack([sp.normal(ti, int(k)) for ti, k in zip(t, arm)])
    moved = sp.assign(p + delta[:, None] * n)
    np.testing.assert_allclose(moved.signed_distance_mm, delta, rtol=2e-3)


@pytest.mark.parametrize(
    "kw,field",
    [
        ({"a_mm": 0.0, "b": 0.1}, "spiral.a_mm"),
        ({"a_mm": 1.0, "b": 0.0}, "spiral.b"),
        ({"a_mm": 1.0, "b": -1.0}, "spiral.b"),
        ({"a_mm": 1.0, "b": 0.1, "arms": 0}, "spiral.arms"),
        ({"a_mm": 1.0, "b": 0.1, "arms": 1.5}, "spiral.arms"),
        ({"a_mm": 1.0, "b": float("nan")}, "spiral.b"),
    ],
)
def test_invalid_spiral_names_the_field(kw, field):
    with pytest.raises(ConfigError) as exc:
        LogSpiral(**kw)
    assert exc.value.field == field
    assert isinstance(exc.value, ValueError)


@settings(max_examples=60, deadline=None)
@given(
    a=st.floats(allow_nan=True, allow_infinity=True),
    b=st.floats(allow_nan=True, allow_infinity=True),
    arms=st.integers(-3, 40),
)
def test_spiral_construction_either_valid_or_config_error(a, b, arms):
    try:
        sp = LogSpiral(a, b, arms)
    except ConfigError:
        return
    assert sp.a_mm > 0 and sp.b > 0 and sp.arms >= 1 and math.isfinite(sp.spacing_ratio)
