"""The lattice's scale gradient from the curvature of its phase (phase_curvature): exact for a
quadratic phase under any weight, zero for a straight lattice, and what the lattice stage
reports for a synthetic keystoned lattice."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from spiralpos.locator.lattice.curvature import (
    KEYSTONE_NOISE,
    block_grid,
    grid_step,
    raw_moments,
    scale_gradient_per_px,
    weight_moments,
)
from spiralpos.locator.uncertainty import unexplained_keystone_variance_mm2


def _blobby_weight(rng, rows, cols):
    """A lit weight with dark bands and holes, as the spiral's arms and marker leave it."""
    v, u = np.mgrid[0:rows, 0:cols]
    w = 0.5 + 0.5 * np.cos(2 * math.pi * (u * 0.013 + v * 0.021) + rng.uniform(0, 6))
    for _ in range(4):
        cu, cv, r = rng.uniform(0, cols), rng.uniform(0, rows), rng.uniform(5, 25)
        w *= 1 - np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * r * r))
    return np.clip(w, 0, 1)


def harmonic_sums(weight, uu, vv, psi):
    """(F, dF / dk, d2F / dk2) of the measure weight e^{i psi} on the grid, as the lattice
    stage has them at its solution (F = sum w e^{i psi}, dF = -i sum w x e^{i psi}, ...)."""
    u, v = uu[None, :], vv[:, None]
    e = weight * np.exp(1j * psi)
    f = e.sum()
    fu, fv = -1j * (e * u).sum(), -1j * (e * v).sum()
    fuu, fuv, fvv = -(e * u * u).sum(), -(e * u * v).sum(), -(e * v * v).sum()
    return f, np.array([fu, fv]), np.array([[fuu, fuv], [fuv, fvv]])


def test_weight_moments_are_the_central_moments(rng):
    w = rng.uniform(0, 1, (30, 40))
    uu, vv = np.arange(40) * 4.0 - 80, np.arange(30) * 4.0 - 60
    mom = weight_moments(w, uu, vv)
    u, v = np.meshgrid(uu, vv)
    cu, cv = (w * u).sum() / w.sum(), (w * v).sum() / w.sum()
    for p in range(5):
        for q in range(5):
            want = (w * (u - cu) ** p * (v - cv) ** q).sum() / w.sum()
            assert mom[q, p] == pytest.approx(want, rel=1e-10, abs=1e-6 * 80.0 ** (p + q))
    assert weight_moments(np.zeros((3, 4)), uu[:4], vv[:3]) is None


@pytest.mark.parametrize("phi", [0.0, 0.3, -0.7, 1.2])
@pytest.mark.parametrize("keystone", [(2e-6, -1e-6), (0.0, 0.0), (-3e-7, 1.8e-6)])
def test_a_quadratic_phase_is_read_back_under_any_weight(rng, phi, keystone):
    """A keystone p gives harmonic m of axis a the phase -m (k_a . y)(p . y) (plus any linear
    term): g = -(p + (p . e_a) e_a) per axis, -1.5 p in the mean, whatever the weight."""
    rows, cols = 64, 80
    uu, vv = (np.arange(cols) + 0.5) * 16 - 640, (np.arange(rows) + 0.5) * 16 - 512
    w = _blobby_weight(rng, rows, cols)
    kappa = 0.41
    p = np.array(keystone)
    u, v = np.meshgrid(uu, vv)
    res = {}
    for ax, e in ((0, (math.cos(phi), math.sin(phi))), (1, (-math.sin(phi), math.cos(phi)))):
        for m in (1, 2, 3):
            b = rng.normal(0, 2e-5, 2)  # a leftover wave-vector offset of this harmonic
            psi = m * (b[0] * u + b[1] * v - kappa * (e[0] * u + e[1] * v) * (p[0] * u + p[1] * v)) + rng.uniform(-3, 3)
            res[(ax, m)] = harmonic_sums(w, uu, vv, psi)
    g = scale_gradient_per_px(res, list(res), kappa, phi, weight_moments(w, uu, vv))
    want = -1.5 * p
    # the first-order expansion in psi: the 3rd harmonic's quadratic phase reaches ~1 rad at
    # the frame's corners here (as through a 1 degree tilt at 50 mm), which costs ~0.5 %
    assert g[0] == pytest.approx(want[0], abs=1e-2 * np.abs(p).max() + 1e-10)
    assert g[1] == pytest.approx(want[1], abs=1e-2 * np.abs(p).max() + 1e-10)


@pytest.mark.parametrize("refined_start", [False, True])
def test_the_lattice_stage_reads_a_synthetic_keystone(rng, refined_start):
    """A synthetic frame: a square lattice (three harmonics per axis) whose scale changes
    across the frame by a keystone p, under a lopsided lit weight: measure_lattice reports
    g = -1.5 p to 2 %, and a straight one nothing (below 6e-9 / px, 4 ppm over the 640 px;
    noise-free, below 1e-11).  The sums are carried to the solution by Taylor series, which
    keeps the last pass's d2F: read there under this weight, a straight lattice showed
    6e-7 / px (380 ppm over the frame), cold and from a refined start (tracking) alike; the
    reading is taken at the pass."""
    from spiralpos.locator.lattice.square import measure_lattice

    h, w, kappa, phi = 512, 640, 2 * math.pi / 15.3, 0.21
    v, u = np.mgrid[0:h, 0:w].astype(float)
    u, v = u + 0.5 - w / 2, v + 0.5 - h / 2
    for p in ((0.0, 0.0), (3e-6, -2e-6)):
        den = 1 + p[0] * u + p[1] * v
        x, y = u / den, v / den
        img = 100.0
        for c, s in ((math.cos(phi), math.sin(phi)), (-math.sin(phi), math.cos(phi))):
            t = kappa * (c * x + s * y)
            img = img + 20 * np.cos(t + 0.3) + 8 * np.cos(2 * t - 0.4) + 5 * np.cos(3 * t + 1.1)
        img = (img + rng.normal(0, 0.2, img.shape)).astype(np.float32)
        # a lit weight that is not symmetric (as the spiral's arms leave it): its third moments
        # are what the Taylor series' stale d2F turns into a false curvature
        vs, us = np.mgrid[0 : h // 4, 0 : w // 4]
        lit = (0.25 + 0.75 * us / (w // 4)) * (1 - 0.9 * np.exp(-(((vs - 40.0) / 12.0) ** 2)))
        lat = measure_lattice(
            img,
            period_range_px=(12.0, 20.0),
            start=(kappa * 1.0001, phi + 1e-4),
            weight_small=(lit.astype(np.float32), 4),
            refined_start=refined_start,
        )
        assert lat.success, lat.message
        g = np.array(lat.scale_gradient_per_px)
        want = -1.5 * np.array(p)
        assert np.all(np.abs(g - want) <= 0.02 * np.abs(want) + 6e-9), (g, want)


def test_grid_helpers():
    uu, vv, hu, hv = block_grid((8, 12), (2, 3), 4, np.ones(12), np.linspace(0, 1, 8))
    assert np.allclose(uu, [-4.0, 0.0, 4.0]) and np.allclose(vv, [-2.0, 2.0])
    assert np.allclose(hu, 1.0) and np.allclose(hv, np.interp([2.0, 6.0], np.arange(8) + 0.5, np.linspace(0, 1, 8)))
    assert grid_step(15.0, 4) == 2 and grid_step(4.0, 8) == 1


def test_nothing_to_read_is_nan():
    nan = scale_gradient_per_px({}, [], 0.4, 0.0, np.eye(5))
    assert all(math.isnan(v) for v in nan)
    one = {(0, 1): (1.0 + 0j, np.zeros(2, complex), -np.eye(2) * (1 + 0j))}
    assert all(math.isnan(v) for v in scale_gradient_per_px(one, [(0, 1)], 0.4, 0.0, None))
    # one harmonic is enough (each gives the keystone on its own): a real one, none
    mom = weight_moments(np.ones((5, 5)), np.arange(5.0), np.arange(5.0))
    assert scale_gradient_per_px(one, [(0, 1)], 0.4, 0.0, mom) == pytest.approx((0.0, 0.0), abs=1e-15)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, (6, 7), elements=st.floats(0, 1e3)), st.floats(-1e3, 1e3), st.floats(-4, 4))
def test_any_weight_and_sums_give_finite_or_nan(weight, re, phi):
    """Degenerate weights (a line, a point, zeros) and arbitrary sums: a number or NaN, never
    an exception."""
    uu, vv = np.arange(7) * 8.0 - 24, np.arange(6) * 8.0 - 20
    mom = weight_moments(weight, uu, vv)
    res = {
        (ax, m): (complex(re, 1.0), np.array([re * 1j, 2.0]), np.array([[re, 1j], [1j, -re]]))
        for ax in (0, 1)
        for m in (1, 3)
    }
    g = scale_gradient_per_px(res, list(res), 0.4, phi, mom)
    assert len(g) == 2 and all(isinstance(v, float) for v in g)


def test_raw_moments(rng):
    w = rng.uniform(0, 1, (20, 30))
    uu, vv = np.arange(30) * 2.0 - 29, np.arange(20) * 2.0 - 19
    u, v = np.meshgrid(uu, vv)
    got = raw_moments(*weight_moments(w, uu, vv, centroid=True))
    want = [(w * q).sum() / w.sum() for q in (u, v, u * u, u * v, v * v)]
    assert np.allclose(got, want, rtol=1e-12)
    assert all(math.isnan(x) for x in raw_moments(*weight_moments(np.zeros((2, 2)), uu[:2], vv[:2], centroid=True)))


def test_unexplained_keystone_variance():
    """Nothing within the reading's noise; beyond it, <d d^T> p of the excess."""
    mom = (0.0, 0.0, 1.2e5, 0.0, 8.0e4)
    shape, scale = (1024, 1280), 0.0052
    assert unexplained_keystone_variance_mm2((0.9 * KEYSTONE_NOISE, -0.9 * KEYSTONE_NOISE), mom, shape, scale) == 0.0
    var = unexplained_keystone_variance_mm2((KEYSTONE_NOISE + 40e-6, 0.0), mom, shape, scale)
    want = (1.2e5 * 40e-6 / (1.5 * 1280) * scale) ** 2
    assert var == pytest.approx(want, rel=1e-12)
    assert 1e-6 < math.sqrt(var) < 3e-5  # ~13 nm for 40 ppm beyond the noise
    # the sign of the reading does not matter; NaN reads as nothing
    assert unexplained_keystone_variance_mm2((-KEYSTONE_NOISE - 40e-6, 0.0), mom, shape, scale) == pytest.approx(var)
    assert unexplained_keystone_variance_mm2((math.nan, 1.0), mom, shape, scale) == 0.0
