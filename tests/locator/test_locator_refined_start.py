"""The joint lattice refinement from coarse_lattice's start needs no fundamentals-only stage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator.frontend import edge_points, select_plane
from spiralpos.locator.lattice import coarse_lattice, measure_lattice
from spiralpos.pose import Pose


@pytest.mark.parametrize("theta, rel_scale", [(0.0, 1.0), (0.04, 0.9), (0.8, 1.1), (2.3, 1.0), (-1.2, 0.93)])
def test_refined_start_lands_on_the_same_lattice(twin, theta, rel_scale):
    rng = np.random.default_rng([20261216, int(1000 * theta) % 997])
    s = twin.camera.nominal_scale_mm_per_px * rel_scale
    pose = Pose(33.3, 21.7, theta, s)
    plane = select_plane(twin.render(pose, rng).image)
    pr = (8.0, 30.0)
    start = coarse_lattice(plane.astype(np.float32), period_range_px=pr)
    assert start is not None
    per = 2 * math.pi / start[0]
    e = edge_points(plane, decimation=int(np.clip(round(per / 4), 1, 8)), period_px=per,
                    line_width_px=twin.pattern.design.line_width_px * per)
    ws = (e.lit_weight, e.decimation)
    a = measure_lattice(plane, period_range_px=pr, start=start, weight_small=ws, refined_start=True)
    b = measure_lattice(plane, period_range_px=pr, start=start, weight_small=ws, refined_start=False)
    assert a.success and b.success
    # the same peak: kappa to 1e-8 relative (the scale target is 1e-6), phi to 1e-8 rad
    assert abs(a.kappa_rad_per_px / b.kappa_rad_per_px - 1) < 1e-8
    assert abs(a.phi_rad - b.phi_rad) < 1e-8
    # every harmonic's phase to 1e-5 rad: 0.04 nm at the 3rd harmonic's 26 um period,
    # against a per-frame position sigma of ~1 nm
    used = np.isfinite(a.phase_var) & np.isfinite(b.phase_var)
    assert used.sum() >= 4
    d = np.angle(np.exp(1j * (a.phase_rad - b.phase_rad)))[used]
    assert np.max(np.abs(d)) < 1e-5
