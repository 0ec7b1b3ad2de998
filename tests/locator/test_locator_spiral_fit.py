"""The coarse spiral fit on edge points sampled from the pattern geometry (no image)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator.frontend import EdgePoints
from spiralpos.locator.spiral_fit import fit_spiral, model_residuals
from spiralpos.pose import Pose, screen_to_camera_px


def _edge_points(pattern, pose, shape_hw, rng, noise_px=0.05):
    """Both edges of every arm crossing the view, from the exact geometry."""
    des = pattern.design
    half = 0.5 * des.line_width_px * pattern.screen.pitch_mm
    pts, nrm = [], []
    for zi, zone in enumerate(des.zones):
        sp = des.spiral(zi)
        r_lo = zone.r_min_mm
        r_hi = des.zones[zi + 1].r_min_mm if zi + 1 < len(des.zones) else 200.0
        for arm in range(sp.arms):
            t0, t1 = sp.t_at_radius(r_lo), sp.t_at_radius(r_hi)
            t = sp.sample_equal_arc(float(t0), float(t1), 0.02, arm)
            xy = sp.point_mm(t, arm)
            n = sp.normal(t, arm)
            for sgn in (-1.0, 1.0):
                e = xy + sgn * half * n
                pts.append(e)
                nrm.append(sgn * n)  # image gradient points away from the ink
    s = np.concatenate(pts)
    n = np.concatenate(nrm)
    uv = screen_to_camera_px(pose, s, shape_hw)
    h, w = shape_hw
    inside = (uv[:, 0] > 0) & (uv[:, 0] < w) & (uv[:, 1] > 0) & (uv[:, 1] < h)
    inside &= pattern.screen.contains_mm(s[:, 0], s[:, 1])
    uv = uv[inside] + rng.normal(0, noise_px, (inside.sum(), 2))
    c, sn = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    ncam = np.stack([c * n[inside, 0] + sn * n[inside, 1], -sn * n[inside, 0] + c * n[inside, 1]], axis=1)
    k = uv.shape[0]
    return EdgePoints(uv, ncam, np.ones(k), 200.0, 0.0, 4, 0.2, False, 1, np.zeros(k, bool))


@pytest.mark.parametrize("x, y, theta", [(30.1, 20.2, 0.3), (70.0, 40.0, -2.5), (50.0, 28.0, 1.7), (10.0, 10.0, 3.0)])
def test_fit_recovers_pose_from_geometry(default_pattern, rng, x, y, theta):
    pose = Pose(x, y, theta, 0.0052)
    shape = (1024, 1280)
    e = _edge_points(default_pattern, pose, shape, rng)
    thetas = [theta + m * math.pi / 2 for m in range(4)]
    fit = fit_spiral(default_pattern, e, shape, thetas=thetas, scale=pose.scale_mm_per_px)
    assert fit.success, fit.message
    # 0.05 px point noise over thousands of points: well below a micrometre
    assert abs(fit.x_mm - x) < 1e-3 and abs(fit.y_mm - y) < 1e-3
    assert abs(fit.theta_rad - theta) < 1e-9
    assert fit.ambiguity > 2.0 and fit.arms_seen >= 2


def test_residuals_vanish_on_edges(default_pattern):
    des = default_pattern.design
    sp = des.spiral(2)
    t = np.linspace(sp.t_at_radius(20.5), sp.t_at_radius(24.0), 50)  # on the screen at every angle
    half = 0.5 * des.line_width_px * default_pattern.screen.pitch_mm
    e_mm, grad, kind = model_residuals(default_pattern, sp.point_mm(t, 3) + half * sp.normal(t, 3), 2 * half)
    assert np.all(kind == 0)
    assert np.max(np.abs(e_mm)) < 2e-4  # first-order distance: error ~ d^2 / r
    assert np.allclose(np.hypot(grad[:, 0], grad[:, 1]), 1.0)


@pytest.mark.parametrize("x, y, theta", [(30.1, 20.2, 0.3), (70.0, 40.0, -2.5), (44.3, 25.1, 0.9)])
def test_branch_bound_changes_nothing(default_pattern, rng, monkeypatch, x, y, theta):
    """The bound on hopeless branches' grids (spiral_fit.BRANCH_BOUND) only saves time:
    the same fit as the full grids, with the lattice's 4 branches and the spiral-only 15."""
    import spiralpos.locator.spiral_fit as sf

    pose = Pose(x, y, theta, 0.0052)
    shape = (1024, 1280)
    e = _edge_points(default_pattern, pose, shape, rng)
    cases = [
        dict(thetas=[theta + m * math.pi / 2 for m in range(4)], scale=0.0052),
        dict(thetas=[theta + m * math.pi / 2 for m in range(4)], scale=0.0052, wide=True),
        dict(thetas=None, scale=0.0052 * 1.001, fit_theta=True),
    ]
    for kw in cases:
        fits = []
        for bound in (sf.BRANCH_BOUND, None):
            monkeypatch.setattr(sf, "BRANCH_BOUND", bound)
            fits.append(fit_spiral(default_pattern, e, shape, **kw))
        a, b = fits
        assert a.success and b.success
        assert (a.x_mm, a.y_mm, a.theta_rad, a.ambiguity, a.rms_um, a.inliers, a.arms_seen) == (
            b.x_mm,
            b.y_mm,
            b.theta_rad,
            b.ambiguity,
            b.rms_um,
            b.inliers,
            b.arms_seen,
        )
        if kw["thetas"] is not None:  # (the spiral-only fit of bare geometry is ambiguous: its own check)
            assert abs(a.x_mm - x) < 5e-3 and abs(a.y_mm - y) < 5e-3


def test_refine_without_statistics_is_the_same_fit(default_pattern, rng):
    from spiralpos.locator.spiral_fit import refine

    pose = Pose(52.0, 31.0, -1.1, 0.0052)
    shape = (1024, 1280)
    e = _edge_points(default_pattern, pose, shape, rng)
    width = default_pattern.design.line_width_px * default_pattern.screen.pitch_mm
    kw = dict(fit_theta=False, iterations=6)
    full = refine(default_pattern, e.uv_px, shape, 52.01, 30.995, -1.1, 0.0052, width, **kw)
    bare = refine(default_pattern, e.uv_px, shape, 52.01, 30.995, -1.1, 0.0052, width, stats=False, **kw)
    assert full.success and bare.success
    assert (bare.x_mm, bare.y_mm, bare.theta_rad, bare.line_width_mm) == (
        full.x_mm,
        full.y_mm,
        full.theta_rad,
        full.line_width_mm,
    )
    assert abs(full.x_mm - 52.0) < 1e-3 and full.arms_seen >= 2
    assert math.isnan(bare.rms_um) and bare.arms_seen == 0


def test_arm_count_is_the_number_of_distinct_zone_arm_winding_triples(default_pattern, rng):
    from spiralpos.locator.spiral_fit import _count_arms

    des = default_pattern.design
    cx, cy = des.centre_mm
    for _ in range(20):
        # points across several zones and windings, some on the same arm
        centre = np.array([cx, cy]) + rng.uniform(-40.0, 40.0, 2)
        pts = centre + rng.normal(0.0, rng.uniform(0.5, 8.0), (int(rng.integers(5, 400)), 2))
        r = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
        triples = set()
        for p, z in zip(pts, des.zone_index(r)):
            sp = des.spiral(int(z))
            a = sp.assign(p[None, :])
            wind = int(np.floor((a.t[0] + sp.phase_rad) / (2 * math.pi) + 0.5))
            triples.add((int(z), int(a.arm[0]), wind))
        assert _count_arms(default_pattern, pts) == len(triples)


@pytest.mark.parametrize("seed", [0, 3, 4])
def test_view_of_the_single_arm_zone_with_the_marker_cut(twin, calibrated_camera, seed):
    # 3.1 mm from the spiral centre, the marker cut by the frame's edge: the log-polar
    # coherence was 0.26 at the true centre (which the rays found) and 0.33 at a side peak
    # 13 mm away, and 5 of 8 noise draws gave no fix (these three among them); the rays'
    # centre is now a second set of starts when the best coherence is weak
    from spiralpos.locator import locate
    from spiralpos.pose import Pose

    pose = Pose(46.666463364996254, 22.907635199785474, -2.638590089457482, 0.004875700171073823)
    fix = locate(twin.render(pose, np.random.default_rng(seed)).image, twin.pattern, calibrated_camera)
    assert fix.ok, fix.reason
    assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm
