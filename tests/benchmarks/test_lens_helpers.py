"""benchmarks/lens.py's lens tuples: (k1, k2, centre u, v[, p1, p2]) and the corner figure."""

from __future__ import annotations

import math

import pytest

from benchmark_modules import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("lens")


def test_lens_tuples_and_their_corner_displacement(bench):
    assert bench._tangential((1e-3, 0.0, 0.0, 0.0)) == (0.0, 0.0)
    assert bench._tangential((0.0, 0.0, 0.0, 0.0, 1e-4, -4e-5)) == (1e-4, -4e-5)
    # radial: 820 |k1 + k2| px at every corner
    assert bench._corner_px((1e-3, -2e-4, 0.0, 0.0)) == pytest.approx(0.5 * math.hypot(1280, 1024) * 8e-4)
    # tangential p2 alone at the corner (640, 512): R p2 (rho^2 + 2 x^2, 2 x y), rho = 1
    r = 0.5 * math.hypot(1280, 1024)
    x, y = 640 / r, 512 / r
    want = r * 1e-4 * math.hypot(1 + 2 * x * x, 2 * x * y)
    assert bench._corner_px((0.0, 0.0, 0.0, 0.0, 0.0, 1e-4)) == pytest.approx(want, rel=1e-9)
    assert all(len(lens) in (4, 6) for lens in bench.LENSES)
    assert any(bench._tangential(lens) != (0.0, 0.0) for lens in bench.LENSES)
