"""The polish's compiled passes against direct floating-point evaluations of the same model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import ndtr

from spiralpos.locator.kernels import model as km
from spiralpos.locator.models.screen_response import LIGHT_BORDER_PX, ScreenResponse, profile_tables

_X_OPENINGS = (
    (1 / 6 - 0.125, 1 / 6 + 0.125, 0.9),
    (0.5 - 0.125, 0.5 + 0.125, 1.0),
    (5 / 6 - 0.125, 5 / 6 + 0.125, 0.7),
)
_Y_OPENINGS = ((0.1, 0.9, 1.0),)


def _profile(t, openings, sig):
    """One cell's blurred aperture profile at t (pitch units from the cell's left edge)."""
    return sum(w * (ndtr((t - lo) / sig) - ndtr((t - hi) / sig)) for lo, hi, w in openings)


@pytest.mark.parametrize("openings", [_X_OPENINGS, _Y_OPENINGS])
@pytest.mark.parametrize("sig", [0.03, 0.102, 0.131, 0.4])
def test_profile_taps_are_every_cell_that_reaches_a_point(openings, sig, rng):
    """At any t the taps' values sum to the profile summed over all cells (to 1e-7 of its peak),
    with no more taps than the support's length rounded up."""
    shift, tab = profile_tables(openings, sig)
    n_taps = tab.shape[1] // 2
    lo = min(o[0] for o in openings)
    hi = max(o[1] for o in openings)
    assert n_taps == math.ceil(hi - lo + 2 * 5.3 * sig)
    t = rng.uniform(-3.0, 3.0, 400)
    ts = t - shift
    cell = np.floor(ts)
    node = (ts - cell) * km.NODES
    n = np.minimum(node.astype(int), km.NODES - 1)
    fr = node - n
    taps = sum(tab[n, 2 * m] + fr * (tab[n + 1, 2 * m] - tab[n, 2 * m]) for m in range(n_taps))
    every = sum(_profile(t - c, openings, sig) for c in np.arange(-8, 9)[:, None])
    peak = max(w for _, _, w in openings)
    interp = 0.08 * peak * (1 / (km.NODES * sig)) ** 2  # the linear interpolation: h^2 / 8 |P''|
    assert np.max(np.abs(taps - every)) < 1e-7 * peak + 2 * interp
    # and each tap is its own cell: tap m at t is cell floor(t - shift) + m
    m = rng.integers(0, n_taps, t.size)
    direct = _profile(t - (cell + m), openings, sig)
    val = tab[n, 2 * m] + fr * (tab[n + 1, 2 * m] - tab[n, 2 * m])
    assert np.max(np.abs(val - direct)) < interp + 1e-12


def _direct_field(light, shape_hw, x0, y0, theta, k, a_open, b_open, sig, lens=(0.0, 0.0, 0.0, 0.0)):
    """F at every pixel centre in plain floating point (pitch units, the design notes' frame),
    through a lens of radial distortion ``lens`` = (k1, k2, centre u, centre v[, the view's
    projection a, s, p_u, p_v[, the tangential p1, p2]])."""
    h, w = shape_hw
    du = np.arange(w) + 0.5 - w / 2
    dv = np.arange(h)[:, None] + 0.5 - h / 2
    uc, vc = du - lens[2], dv - lens[3]
    rho2 = (uc * uc + vc * vc) / (0.25 * (h * h + w * w))
    fac = rho2 * (lens[0] + lens[1] * rho2)
    du, dv = du + uc * fac, dv + vc * fac
    if len(lens) == 10:  # Brown-Conrady's decentring terms, normalised to the half diagonal
        r = 0.5 * math.hypot(h, w)
        x, y = uc / r, vc / r
        p1, p2 = lens[8:]
        du, dv = (
            du + r * (2 * p1 * x * y + p2 * (x * x + y * y + 2 * x * x)),
            dv + r * (p1 * (x * x + y * y + 2 * y * y) + 2 * p2 * x * y),
        )
    if len(lens) >= 8:
        a, s, pu, pv = lens[4:8]
        q = 1.0 / (1.0 + pu * du + pv * dv)
        du, dv = ((1 + a) * du + s * dv) * q, (s * du + (1 - a) * dv) * q
    tx = x0 + k * (math.cos(theta) * du - math.sin(theta) * dv)
    ty = y0 + k * (math.sin(theta) * du + math.cos(theta) * dv)
    out = np.zeros((h, w))
    for j in range(int(np.floor(tx.min())) - 3, int(np.ceil(tx.max())) + 3):
        ax = _profile(tx - j, a_open, sig)
        for i in range(int(np.floor(ty.min())) - 3, int(np.ceil(ty.max())) + 3):
            out += light[i + LIGHT_BORDER_PX, j + LIGHT_BORDER_PX] * ax * _profile(ty - i, b_open, sig)
    return out


@pytest.mark.parametrize("x0, y0, theta", [(40.37, 25.81, 0.3), (2.21, 1.64, -2.7), (-0.83, 17.2, 1.5708)])
def test_fixed_point_row_walk_is_the_floating_point_model(x0, y0, theta, rng):
    """The kernels' integer walk along a row gives the model at every pixel to the tables'
    interpolation error (1e-5 of white; a walk one pixel off would be ~0.1 off), across cell
    boundaries, at negative screen coordinates (the bezel) and at any rotation."""
    light = np.zeros((60 + 2 * LIGHT_BORDER_PX, 70 + 2 * LIGHT_BORDER_PX))
    light[LIGHT_BORDER_PX:-LIGHT_BORDER_PX, LIGHT_BORDER_PX:-LIGHT_BORDER_PX] = rng.uniform(0, 1, (60, 70))
    sig, k = 0.102, 0.0667
    (sa, at), (sb, bt) = profile_tables(_X_OPENINGS, sig), profile_tables(_Y_OPENINGS, sig)
    got = km.field_sampled(36, 44, 1, light, LIGHT_BORDER_PX, at, sa, bt, sb, x0, y0, theta, k)
    want = _direct_field(light, (36, 44), x0, y0, theta, k, _X_OPENINGS, _Y_OPENINGS, sig)
    assert np.max(np.abs(got - want)) < 1e-5


@pytest.mark.parametrize(
    "lens",
    [
        (0.05, -0.02, 0.0, 0.0),
        (-0.03, 0.0, 0.0, 0.0),
        (0.05, -0.02, 6.5, -4.0),
        (0.0, 0.0, 0.0, 0.0, 0.02, -0.01, 1e-3, -6e-4),
        (0.05, -0.02, 6.5, -4.0, 0.01, 0.02, -8e-4, 5e-4),
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02, -0.01),
        (0.05, -0.02, 6.5, -4.0, 0.01, 0.02, -8e-4, 5e-4, -0.01, 0.015),
    ],
)
def test_the_walk_through_a_lens_is_the_floating_point_model(lens, rng):
    """With radial distortion (here 1-2 px in the corners of a 36 x 44 frame) the walk plus its
    per-pixel radial term is the model at every pixel, as without it (1e-5 of white)."""
    light = np.zeros((60 + 2 * LIGHT_BORDER_PX, 70 + 2 * LIGHT_BORDER_PX))
    light[LIGHT_BORDER_PX:-LIGHT_BORDER_PX, LIGHT_BORDER_PX:-LIGHT_BORDER_PX] = rng.uniform(0, 1, (60, 70))
    sig, k = 0.102, 0.0667
    (sa, at), (sb, bt) = profile_tables(_X_OPENINGS, sig), profile_tables(_Y_OPENINGS, sig)
    args = (36, 44, 1, light, LIGHT_BORDER_PX, at, sa, bt, sb, 30.37, 25.81, 0.7, k)
    got = km.field_sampled(*args, 0.0, 0.0, *lens)  # (a decentred lens: its centre 6.5, -4 px off)
    want = _direct_field(light, (36, 44), 30.37, 25.81, 0.7, k, _X_OPENINGS, _Y_OPENINGS, sig, lens)
    assert np.max(np.abs(got - want)) < 1e-5
    straight = _direct_field(light, (36, 44), 30.37, 25.81, 0.7, k, _X_OPENINGS, _Y_OPENINGS, sig)
    assert np.max(np.abs(got - straight)) > 1e-2  # the lens is seen


def test_normal_equations_through_a_lens_are_the_gradient(rng):
    """Jr of a pass through a lens is minus half the gradient of chi2 in (x0, y0, theta, k, g, o)
    (constant weights: no shot noise, no rounding): the pose columns carry the lens."""
    light = np.zeros((80 + 2 * LIGHT_BORDER_PX, 90 + 2 * LIGHT_BORDER_PX))
    light[LIGHT_BORDER_PX:-LIGHT_BORDER_PX, LIGHT_BORDER_PX:-LIGHT_BORDER_PX] = rng.uniform(0, 1, (80, 90))
    (sa, at), (sb, bt) = profile_tables(_X_OPENINGS, 0.102), profile_tables(_Y_OPENINGS, 0.102)
    lens = (0.04, -0.01, 7.0, -5.0, 0.01, -0.02, 6e-4, -9e-4, 0.01, -0.02)  # a lens and a tilted view
    img = rng.uniform(20, 200, (60, 80)).astype(np.float32)
    p0 = np.array([40.2, 30.7, 0.4, 0.0667, 150.0, 20.0])

    def ne(p):
        return km.normal_equations(
            img, 1e9, light, LIGHT_BORDER_PX, at, sa, bt, sb, *p, 0.0, 4.0, 1, False, 0.0, 0.0, *lens
        )

    jj, jr, chi2, n = ne(p0)
    assert n == img.size
    for i, eps in enumerate((1e-4, 1e-4, 1e-5, 1e-7, 1e-3, 1e-3)):
        dp = np.zeros(6)
        dp[i] = eps
        grad = (ne(p0 + dp)[2] - ne(p0 - dp)[2]) / (2 * eps)
        # the tables' derivatives are the nearer node's (1/1024 pitch): a few 1e-3 of the slope
        assert jr[i] == pytest.approx(-0.5 * grad, rel=5e-3), i


def test_vignetting_scales_the_field(rng):
    """With vignetting the sampled field is the plain one times 1 - v2 rho^2 - v4 rho^4."""
    light = np.zeros((60 + 2 * LIGHT_BORDER_PX, 70 + 2 * LIGHT_BORDER_PX))
    light[LIGHT_BORDER_PX:-LIGHT_BORDER_PX, LIGHT_BORDER_PX:-LIGHT_BORDER_PX] = rng.uniform(0, 1, (60, 70))
    (sa, at), (sb, bt) = profile_tables(_X_OPENINGS, 0.102), profile_tables(_Y_OPENINGS, 0.102)
    args = (30, 40, 3, light, LIGHT_BORDER_PX, at, sa, bt, sb, 30.3, 20.7, 0.8, 0.0667)
    plain = km.field_sampled(*args)
    vig = km.field_sampled(*args, 0.2, -0.05)
    du = np.arange(1, 40, 3) + 0.5 - 20
    dv = np.arange(1, 30, 3)[:, None] + 0.5 - 15
    rho2 = (du * du + dv * dv) / (0.25 * (30**2 + 40**2))
    np.testing.assert_allclose(vig, plain * (1 - 0.2 * rho2 + 0.05 * rho2 * rho2), rtol=1e-14, atol=1e-15)
    assert km.field_sampled(*args, 0.0, 0.0).tobytes() == plain.tobytes()


def _padded(tab):
    """A table with one more tap whose values are all zero: the kernels' general path."""
    out = np.zeros((tab.shape[0], tab.shape[1] + 2))
    out[:, : tab.shape[1]] = tab
    return out


def test_the_general_path_equals_the_two_tap_path(rng):
    """Tables of three taps (one of them zero) give the two-tap path's sums to 1e-12."""
    light = np.zeros((80 + 2 * LIGHT_BORDER_PX, 90 + 2 * LIGHT_BORDER_PX))
    light[LIGHT_BORDER_PX:-LIGHT_BORDER_PX, LIGHT_BORDER_PX:-LIGHT_BORDER_PX] = rng.uniform(0, 1, (80, 90))
    (sa, at), (sb, bt) = profile_tables(_X_OPENINGS, 0.102), profile_tables(_Y_OPENINGS, 0.102)
    assert at.shape[1] == bt.shape[1] == 4
    img = rng.integers(0, 250, (120, 160)).astype(np.uint8)
    args = (50.2, 40.7, 0.4, 0.0667, 240.0, 3.0, 0.0255, 0.04, 2, True)
    two = km.normal_equations(img, 255.0, light, LIGHT_BORDER_PX, at, sa, bt, sb, *args)
    gen = km.normal_equations(img, 255.0, light, LIGHT_BORDER_PX, _padded(at), sa, _padded(bt), sb, *args)
    assert two[3] == gen[3] > 0
    np.testing.assert_allclose(gen[0], two[0], rtol=1e-12, atol=1e-12 * np.abs(two[0]).max())
    np.testing.assert_allclose(gen[1], two[1], rtol=1e-12, atol=1e-12 * np.abs(two[1]).max())
    assert gen[2] == pytest.approx(two[2], rel=1e-12)
    f2 = km.field_sampled(120, 160, 3, light, LIGHT_BORDER_PX, at, sa, bt, sb, 50.2, 40.7, 0.4, 0.0667)
    fg = km.field_sampled(
        120, 160, 3, light, LIGHT_BORDER_PX, _padded(at), sa, _padded(bt), sb, 50.2, 40.7, 0.4, 0.0667
    )
    np.testing.assert_allclose(fg, f2, rtol=0, atol=1e-13)


def test_rounding_bias_is_the_mean_of_the_rounded_value():
    """The tabulated two-term series against E[round(mu + n)] - mu summed exactly: within
    2e-4 DN for read noise of 0.2 DN and more (the third term's size), and exactly zero
    (with zero slope) from a variance of 1/2 DN^2 on."""
    ks = np.arange(-10, 14)
    for sigma2 in (0.04, 0.09, 0.2, 0.35, 0.49):
        for mu in np.linspace(0.0, 3.0, 37):
            s = math.sqrt(sigma2)  # P(round = k) is the normal's mass over (k - 1/2, k + 1/2)
            exact = float(np.sum(ks * (ndtr((ks + 0.5 - mu) / s) - ndtr((ks - 0.5 - mu) / s)))) - mu
            bias, slope = km.rounding_bias(mu, sigma2)
            assert abs(bias - exact) < 2e-4, (mu, sigma2, bias, exact)
            eps = 1e-4  # the slope is the bias's derivative in mu
            num = (km.rounding_bias(mu + eps, sigma2)[0] - km.rounding_bias(mu - eps, sigma2)[0]) / (2 * eps)
            assert abs(slope - num) < 1e-3
    assert km.rounding_bias(0.3, 0.5) == (0.0, 0.0)


def test_the_response_names_the_two_tap_default():
    """The default rig's profiles are two taps each: the kernels' fast path."""
    (_, at), (_, bt) = ScreenResponse(blur_sigma_px=1.53).profiles(0.0052, 0.0779141104)
    assert at.shape[1] == bt.shape[1] == 4
