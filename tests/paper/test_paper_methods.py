"""The paper's three methods: exact where they must be, clean failures where they can not be."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from spiralpos.errors import ConfigError
from spiralpos.geometry import LogSpiral
from spiralpos.paper import methods as m

B = 0.05
ALPHA = math.atan(1.0 / B)
PC = (2.5, 2.5)


def _spiral(rng, b=B):
    c = rng.uniform(3.5, 4.5, size=2)
    return LogSpiral(a_mm=1.0, b=b, centre_mm=(float(c[0]), float(c[1])))


def _arc_samples(sp, d, half=120):
    """Equal-arc samples around the foot of P_c, and the exact tangents there."""
    from spiralpos.paper.simulate import foot_parameter

    t0 = foot_parameter(sp, PC)
    k = sp.a_mm * math.hypot(1.0, sp.b) / sp.b
    s = k * math.exp(sp.b * t0) + d * np.arange(-half, half + 1)
    t = sp.t_at_arc_length(s[s > 0])  # near the centre the arc runs out
    return sp.point_mm(t), sp.tangent(t), t


def _t_samples(sp, dt, half=120):
    from spiralpos.paper.simulate import foot_parameter

    t = foot_parameter(sp, PC) + dt * np.arange(-half, half + 1)
    return sp.point_mm(t), t


def _err(res, sp):
    return math.hypot(res.centre[0] - sp.centre_mm[0], res.centre[1] - sp.centre_mm[1])


# -- exact cases ---------------------------------------------------------------------------
@pytest.mark.parametrize("d", [0.05, 0.01, 1e-3])
def test_methods_1_and_3_exact_with_exact_tangents(rng, d):
    for _ in range(5):
        sp = _spiral(rng)
        pts, tan, _ = _arc_samples(sp, d)
        r1 = m.method1_tangent_slope(pts, PC, alpha_rad=ALPHA, offset_points=20, tangents=tan)
        r3 = m.method3_general_system(pts, PC, offset_points=20, tangents=tan)
        assert r1.success and r3.success, (r1.message, r3.message)
        assert _err(r1, sp) < 1e-9
        assert _err(r3, sp) < 1e-9
        # method 3 finds the constant angle without being told it
        assert r3.alpha_rad == pytest.approx(ALPHA, abs=1e-9)


def test_chords_of_uniform_t_samples_make_method3_exact(rng):
    # P(t + dt) - P(t) = a e^(bt) e^(it) (e^((b+i) dt) - 1): the chord keeps a constant
    # angle to the radius, so system (8) holds exactly at the true centre.
    for _ in range(5):
        sp = _spiral(rng)
        pts, _ = _t_samples(sp, 0.01)
        r3 = m.method3_general_system(pts, PC, offset_points=20)
        assert r3.success, r3.message
        assert _err(r3, sp) < 1e-9
        assert 0 < r3.iterations <= 10


def test_method1_and_method2_exact_with_the_chords_constant_angle(rng):
    # With uniform-t samples the forward chord meets the radius at arg(e^((b+i)dt) - 1);
    # given that angle, methods 1 and 2 (one chord, so Eq. 4 is a mean of one slope) are exact.
    dt = 0.01
    alpha_chord = float(np.angle(np.exp((B + 1j) * dt) - 1.0))
    for _ in range(5):
        sp = _spiral(rng)
        pts, _ = _t_samples(sp, dt)
        r1 = m.method1_tangent_slope(pts, PC, alpha_rad=alpha_chord, offset_points=20)
        r2 = m.method2_compensated_slope(pts, PC, alpha_rad=alpha_chord, offset_points=20, lines=1, weighting="uniform")
        assert r1.success and r2.success
        assert _err(r1, sp) < 1e-9
        assert _err(r2, sp) < 1e-9
        np.testing.assert_allclose(r1.centre, r2.centre, atol=1e-12)


def test_forward_difference_errors_follow_the_expected_laws(rng):
    # Forward differences turn every tangent by kappa d / 2: method 1 errs by about d / 2
    # and method 3 by about b d / 2 (the design notes' prototype finding).
    d = 1e-3
    e1, e3 = [], []
    for _ in range(10):
        sp = _spiral(rng)
        pts, _, _ = _arc_samples(sp, d, half=300)
        e1.append(_err(m.method1_tangent_slope(pts, PC, alpha_rad=ALPHA, offset_points=200), sp))
        e3.append(_err(m.method3_general_system(pts, PC, offset_points=200), sp))
    assert np.mean(e1) == pytest.approx(d / 2, rel=0.05)
    assert np.mean(e3) == pytest.approx(B * d / 2, rel=0.1)


def test_method2_default_bias_is_the_weighted_mean_offset(rng):
    # One-sided window, w_j = 1/j, 60 lines: bias sum(w j)/sum(w) = 60 / H_60 times method 1's.
    d = 1e-4
    ratio = []
    for _ in range(5):
        sp = _spiral(rng)
        pts, _, _ = _arc_samples(sp, d, half=2200)
        r1 = m.method1_tangent_slope(pts, PC, alpha_rad=ALPHA, offset_points=2000)
        r2 = m.method2_compensated_slope(pts, PC, alpha_rad=ALPHA, offset_points=2000)
        ratio.append(_err(r2, sp) / _err(r1, sp))
    h60 = sum(1.0 / j for j in range(1, 61))
    assert np.mean(ratio) == pytest.approx(60 / h60, rel=0.02)
    # a window on both sides cancels the chords' bias: far better than method 1
    sp = _spiral(rng)
    pts, _, _ = _arc_samples(sp, d, half=2200)
    both = m.method2_compensated_slope(pts, PC, alpha_rad=ALPHA, offset_points=2000, window="both")
    assert _err(both, sp) < 1e-3 * d


def test_slope_average_equals_angle_average_to_first_order(rng):
    sp = _spiral(rng)
    pts, _, _ = _arc_samples(sp, 1e-4, half=300)
    ra = m.method2_compensated_slope(pts, PC, alpha_rad=ALPHA, offset_points=200)
    rs = m.method2_compensated_slope(pts, PC, alpha_rad=ALPHA, offset_points=200, average="slope")
    assert ra.success and rs.success
    assert math.dist(ra.centre, rs.centre) < 1e-2 * _err(ra, sp)


def test_handedness_and_sample_order(rng):
    sp = _spiral(rng)
    pts, tan, _ = _arc_samples(sp, 1e-3)
    # samples walked inwards: same centre
    r_rev = m.method1_tangent_slope(pts[::-1], PC, alpha_rad=ALPHA, tangents=-tan[::-1])
    assert r_rev.success and _err(r_rev, sp) < 1e-9
    # the mirror image (a clockwise spiral) needs handedness="cw"
    mirror = pts * np.array([1.0, -1.0]) + np.array([0.0, 5.0])
    mtan = tan * np.array([1.0, -1.0])
    truth = (sp.centre_mm[0], 5.0 - sp.centre_mm[1])
    r_cw = m.method1_tangent_slope(mirror, PC, alpha_rad=ALPHA, tangents=mtan, handedness="cw")
    assert r_cw.success and math.dist(r_cw.centre, truth) < 1e-9
    r_wrong = m.method1_tangent_slope(mirror, PC, alpha_rad=ALPHA, tangents=mtan)
    assert not r_wrong.success or math.dist(r_wrong.centre, truth) > 0.01
    # method 3 needs no handedness at all
    r3 = m.method3_general_system(mirror, PC, tangents=mtan)
    assert r3.success and math.dist(r3.centre, truth) < 1e-9


def test_result_is_complete_and_frozen(rng):
    sp = _spiral(rng)
    pts, _, _ = _arc_samples(sp, 1e-2)
    r = m.method1_tangent_slope(pts, PC, alpha_rad=ALPHA)
    assert r.points_used.shape == (3, 2) and len(r.indices) == 3
    assert r.indices[1] == m.nearest_sample_index(pts, PC)
    assert r.indices[2] - r.indices[1] == 20
    assert r.rounding_bound > 0 and r.sin_angle > 0
    with pytest.raises(AttributeError):
        r.success = False  # type: ignore[misc]


# -- clean failures ------------------------------------------------------------------------
def test_parallel_tangents_fail_cleanly():
    x = np.linspace(0.0, 5.0, 201)
    line = np.stack([x, 2.5 + 0.0 * x], axis=1)  # a straight line: all tangents parallel
    for res in (
        m.method1_tangent_slope(line, PC, alpha_rad=ALPHA),
        m.method2_compensated_slope(line, PC, alpha_rad=ALPHA),
        m.method3_general_system(line, PC),
    ):
        assert not res.success
        assert "parallel" in res.message
        assert all(math.isnan(c) for c in res.centre)


def test_nearly_parallel_tangents_fail_not_far_away(rng):
    # Tangents that differ by 1e-9 rad would put the centre ~1e9 away: refused.
    sp = _spiral(rng)
    pts, tan, _ = _arc_samples(sp, 1e-3)
    t_bad = np.repeat(tan[120:121], len(tan), axis=0)
    t_bad[140] = m._rotate(t_bad[140], 1e-9)
    for res in (
        m.method1_tangent_slope(pts, PC, alpha_rad=ALPHA, tangents=t_bad),
        m.method3_general_system(pts, PC, tangents=t_bad),
    ):
        assert not res.success and "parallel" in res.message


def test_rounding_limited_geometry_is_refused(rng):
    # Three points 20 samples of 1e-6 apart: in double precision method 3's centre is
    # moved by more than 1e-3 of its distance by rounding alone.
    sp = _spiral(rng)
    pts, _, _ = _arc_samples(sp, 1e-6)
    r3 = m.method3_general_system(pts, PC, offset_points=20)
    assert not r3.success and "ill-conditioned" in r3.message
    assert r3.rounding_bound > 1e-3


def test_non_convergence_fails_cleanly(rng):
    sp = _spiral(rng)
    pts, _, _ = _arc_samples(sp, 1e-2)
    far = (sp.centre_mm[0] + 3.0, sp.centre_mm[1] - 2.0)
    r = m.method3_general_system(pts, PC, start=far, max_iterations=1)
    assert not r.success
    assert "converge" in r.message or "convex" in r.message or "decreases" in r.message
    assert all(math.isnan(c) for c in r.centre) and r.iterations >= 1


def test_too_few_samples_fail_cleanly(rng):
    sp = _spiral(rng)
    pts, _, _ = _arc_samples(sp, 1e-2, half=10)
    for res in (
        m.method1_tangent_slope(pts, PC, alpha_rad=ALPHA),
        m.method2_compensated_slope(pts, PC, alpha_rad=ALPHA),
        m.method3_general_system(pts, PC),
    ):
        assert not res.success and "outside the samples" in res.message


def test_a_gap_in_the_samples_is_refused(rng):
    sp = _spiral(rng)
    pts, _, _ = _arc_samples(sp, 1e-2)
    gappy = np.delete(pts, np.arange(125, 135), axis=0)  # the curve left and re-entered
    r = m.method1_tangent_slope(gappy, PC, alpha_rad=ALPHA)
    assert not r.success and "contiguous" in r.message


@pytest.mark.parametrize(
    "bad",
    [
        np.array([[0.0, 1.0], [np.nan, 2.0], [1.0, 1.0]]),
        np.array([[0.0, 1.0], [np.inf, 2.0], [1.0, 1.0]]),
        np.zeros((5, 3)),
        np.zeros(4),
    ],
)
def test_bad_points_raise_config_error(bad):
    for fn, kw in (
        (m.method1_tangent_slope, {"alpha_rad": ALPHA}),
        (m.method2_compensated_slope, {"alpha_rad": ALPHA}),
        (m.method3_general_system, {}),
    ):
        with pytest.raises(ConfigError) as exc:
            fn(bad, PC, **kw)
        assert isinstance(exc.value, ValueError) and "points" in str(exc.value)


@pytest.mark.parametrize(
    "kw",
    [
        {"alpha_rad": 0.0},
        {"alpha_rad": math.nan},
        {"offset_points": 0},
        {"tangent": "sideways"},
        {"min_sin": -1.0},
        {"handedness": "up"},
    ],
)
def test_bad_options_raise_config_error(kw):
    pts = np.stack([np.arange(50.0), np.zeros(50)], axis=1)
    kw = {"alpha_rad": ALPHA, **kw}
    with pytest.raises(ConfigError):
        m.method1_tangent_slope(pts, PC, **kw)


# -- property: never a success with a non-finite centre ----------------------------------------
_coords = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    pts=arrays(np.float64, st.tuples(st.integers(3, 60), st.just(2)), elements=_coords),
    pc=st.tuples(_coords, _coords),
    k=st.integers(1, 5),
)
def test_no_success_with_non_finite_centre(pts, pc, k):
    for res in (
        m.method1_tangent_slope(pts, pc, alpha_rad=ALPHA, offset_points=k),
        m.method2_compensated_slope(pts, pc, alpha_rad=ALPHA, offset_points=k, lines=2),
        m.method3_general_system(pts, pc, offset_points=k),
    ):
        assert isinstance(res, m.CentreResult)
        if res.success:
            assert all(math.isfinite(c) for c in res.centre)
        else:
            assert res.message and all(math.isnan(c) for c in res.centre)


@settings(max_examples=60, deadline=None)
@given(cx=st.floats(0.5, 4.5), cy=st.floats(0.5, 4.5), d=st.floats(1e-4, 0.05), b=st.floats(0.02, 0.3))
def test_random_spirals_either_succeed_close_or_fail(cx, cy, d, b):
    if math.hypot(cx - 2.5, cy - 2.5) < 0.8:
        return
    sp = LogSpiral(a_mm=1.0, b=b, centre_mm=(cx, cy))
    pts, _, _ = _arc_samples(sp, d, half=150)
    k = max(1, round(0.2 / d))
    k = min(k, 80)
    for res in (
        m.method1_tangent_slope(pts, PC, alpha_rad=math.atan(1 / b), offset_points=k),
        m.method3_general_system(pts, PC, offset_points=k),
    ):
        if res.success:
            assert _err(res, sp) < 10 * d  # never a far-away answer
