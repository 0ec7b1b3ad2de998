"""The compiled lattice passes (kernels_lattice) and the scalar Newton helpers agree with
their NumPy references on seeded frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.locator.frontend import edge_points, extract_plane, upsample_weight
from spiralpos.locator.kernels import lattice as kl
from spiralpos.locator.lattice import core as L
from spiralpos.locator.lattice.square import measure_lattice
from spiralpos.pose import Pose


def _lattice_frame(rng, shape=(384, 512), kappa=2 * math.pi / 14.0, phi=0.05, level=120.0):
    """A square lattice with harmonics 1-3 on both axes, plus white noise (DN, float32)."""
    h, w = shape
    u = (np.arange(w) + 0.5) - w / 2.0
    v = (np.arange(h) + 0.5) - h / 2.0
    uu, vv = np.meshgrid(u, v)
    img = np.full(shape, level)
    for ax, e in enumerate(((math.cos(phi), math.sin(phi)), (-math.sin(phi), math.cos(phi)))):
        for m, a in ((1, 20.0 - 8 * ax), (2, 6.0), (3, 9.0)):
            img += a * np.cos(m * kappa * (e[0] * uu + e[1] * vv) + 0.3 * m + ax)
    img += rng.normal(0.0, 2.0, shape)
    return img.astype(np.float32), kappa, phi


@pytest.mark.parametrize("d", [1, 2, 3, 4, 5, 8])
@pytest.mark.parametrize("shape", [(1024, 1280), (203, 317)])
def test_upsampled_weight_matches_opencv(rng, d, shape):
    """The on-the-fly bilinear weight is OpenCV's INTER_LINEAR resize (whole blocks, edge
    replication): to float32 rounding where the taps are dyadic (d = 1, 2, 4, 8), and to
    ~1e-5 (OpenCV's own tap rounding) otherwise: far below what the weight's job needs."""
    h, w = shape
    small = rng.random((h // d, w // d)).astype(np.float32)
    ref = upsample_weight(small, shape, d)
    cy, ay = kl.linear_taps(h, small.shape[0], small.shape[0] * d)
    cx, ax = kl.linear_taps(w, small.shape[1], small.shape[1] * d)
    out = kl.upsample_small(small, cy, ay, cx, ax, np.empty(shape, np.float32))
    tol = 2.5e-7 if d in (1, 2, 4, 8) else 3e-5
    assert np.abs(out - ref).max() <= tol
    if d == 1:
        assert np.array_equal(out, ref)


@pytest.mark.parametrize("d", [3, 4])
def test_demean_weight_pass_matches_numpy(rng, d):
    img, _, _ = _lattice_frame(rng)
    h, w = img.shape
    small = np.clip(rng.random((h // d, w // d)) * 1.5 - 0.2, 0, 1).astype(np.float32)
    weight = upsample_weight(small, (h, w), d)
    hu, hv = L.refinement_window(w).astype(np.float64), L.refinement_window(h).astype(np.float64)
    # the NumPy reference of measure_lattice before the compiled pass
    ws = weight[::4, ::4]
    c_ref = float((img[::4, ::4] * ws).sum() / float(ws.sum()))
    out_ref = (img - np.float32(c_ref)) * weight
    sw2_ref = float(hv.astype(np.float32) ** 2 @ ((weight * weight) @ (hu.astype(np.float32) ** 2)))
    sw1_ref = float(hv.astype(np.float32) @ (weight @ hu.astype(np.float32)))

    cy, ay = kl.linear_taps(h, small.shape[0], small.shape[0] * d)
    cx, ax = kl.linear_taps(w, small.shape[1], small.shape[1] * d)
    hrows = kl.rows_h(small, cx, ax)
    c = kl.weighted_mean_small(img, hrows, cy, ay, 4)
    out = np.empty_like(img)
    sw1, sw2, s_im = kl.demean_weight_small(img, hrows, cy, ay, c, hu, hv, out)
    assert abs(s_im / float(img.astype(np.float64).sum()) - 1) < 1e-6
    assert abs(c / c_ref - 1) < 1e-6
    assert np.abs(out - out_ref).max() < 1e-4 * np.abs(out_ref).max()
    assert abs(sw1 / sw1_ref - 1) < 1e-5 and abs(sw2 / sw2_ref - 1) < 1e-5
    # the full-weight variant on the same weight
    out2 = np.empty_like(img)
    c2 = kl.weighted_mean_sampled(img, weight, 4)
    sw = kl.demean_weight(img, weight, c2, hu, hv, out2)
    assert abs(c2 / c_ref - 1) < 1e-6
    assert np.abs(out2 - out_ref).max() < 1e-4 * np.abs(out_ref).max()
    assert abs(sw[0] / sw1_ref - 1) < 1e-5 and abs(sw[1] / sw2_ref - 1) < 1e-5


def test_compiled_sums_match_numpy(rng):
    img, kappa, phi = _lattice_frame(rng)
    h, w = img.shape
    ka, kb, _, _ = L.joint_k(kappa, phi)
    kv = np.array([m * (ka if ax == 0 else kb) for ax in (0, 1) for m in (1, 2, 3)])
    hu, hv = L.refinement_window(w).astype(np.float64), L.refinement_window(h).astype(np.float64)
    # the compiled sums take e^{-i k u} by angle addition in blocks: the angle k u (up to
    # ~10^3 rad) is rounded differently, ~1e-13 rad, and the derivatives' sums (u-weighted,
    # much cancellation) carry that as up to ~1e-11 of their size
    for (f0, g0, h0), (f1, g1, h1) in zip(L._sums_numpy(img, kv, hu, hv), L.harmonic_sums(img, kv, hu, hv)):
        assert abs(f1 - f0) <= 1e-12 * abs(f0)
        assert np.abs(g1 - g0).max() <= 1e-10 * np.abs(g0).max()
        assert np.abs(h1 - h0).max() <= 1e-10 * np.abs(h0).max()


def test_phasor_blocks_are_the_direct_phasors():
    from spiralpos.locator.kernels.lattice import _phasors

    for n in (1, 63, 64, 65, 1280, 2049):
        for k in (-2.9, -0.5, 1e-4, 0.51, 3.1):
            u = (np.arange(n) + 0.5) - n / 2.0
            cr, ci = np.empty(n), np.empty(n)
            _phasors(k, n, cr, ci)
            np.testing.assert_allclose(cr + 1j * ci, np.exp(-1j * k * u), rtol=0, atol=5e-13)


def test_scalar_newton_helpers_match_numpy(rng):
    img, kappa, phi = _lattice_frame(rng)
    h, w = img.shape
    # near (not at) the peak, as in the Newton loop
    k0, p0 = kappa * (1 + 3e-5), phi - 2e-5
    pairs = [(ax, m) for ax in (0, 1) for m in (1, 2, 3)]
    ka, kb, _, _ = L.joint_k(k0, p0)
    kv = np.array([m * (ka if ax == 0 else kb) for ax, m in pairs])
    res = dict(
        zip(pairs, L.harmonic_sums(img, kv, L.refinement_window(w).astype(float), L.refinement_window(h).astype(float)))
    )
    g_ref, h_ref = L._objective_numpy(res, pairs, k0, p0)
    g, hh = L.joint_objective(res, pairs, k0, p0)
    assert np.abs(g - g_ref).max() <= 1e-12 * np.abs(g_ref).max()
    assert np.abs(hh - h_ref).max() <= 1e-12 * np.abs(h_ref).max()
    e_ref = L._extrapolate_numpy(res, k0, p0, kappa, phi)
    e = L.extrapolate_phases(res, k0, p0, kappa, phi)
    for pm in pairs:
        assert abs(e[pm][0] - e_ref[pm][0]) <= 1e-13 * abs(e_ref[pm][0])
        assert np.abs(e[pm][1] - e_ref[pm][1]).max() <= 1e-13 * np.abs(e_ref[pm][1]).max()
    chi_ref = L.harmonic_chi2_numpy(e_ref, pairs, 1e3)
    chi = L.harmonic_chi2(e, pairs, 1e3)
    assert sum(math.isfinite(v) for v in chi_ref.values()) >= 4  # a real test: most are concave
    for pm in pairs:
        if math.isfinite(chi_ref[pm]):
            assert chi[pm] == pytest.approx(chi_ref[pm], rel=1e-9, abs=1e-12)
        else:
            assert math.isnan(chi[pm])


def test_measure_lattice_with_the_decimated_weight_matches_the_full_weight(twin, rng):
    """The decimated weight upsampled inside the pass gives the lattice of the upsampled
    weight array (the API for any other weight) to far below its noise."""
    pose = Pose(41.3, 27.9, 1.1, 0.0051)
    plane = extract_plane(twin.render(pose, rng).image)
    pitch = twin.pattern.screen.pitch_mm
    period = pitch / pose.scale_mm_per_px
    d = int(round(period / 4.0))
    lw = twin.pattern.design.line_width_px * period
    e = edge_points(plane, decimation=d, period_px=period, line_width_px=lw)
    kappa = 2 * math.pi / period
    phi = (-pose.theta_rad + math.pi / 4) % (math.pi / 2) - math.pi / 4
    pr = (period * 0.85, period * 1.15)
    full = measure_lattice(
        plane, period_range_px=pr, start=(kappa, phi), weight=upsample_weight(e.lit_weight, plane.shape, e.decimation)
    )
    dec = measure_lattice(
        plane,
        period_range_px=pr,
        start=(kappa, phi),
        weight_small=(e.lit_weight, e.decimation),
        out=np.empty(plane.shape, np.float32),
    )
    assert full.success and dec.success
    assert abs(dec.kappa_rad_per_px / full.kappa_rad_per_px - 1) < 1e-10
    assert abs(dec.phi_rad - full.phi_rad) < 1e-10
    ok = np.isfinite(full.phase_rad)
    assert np.array_equal(ok, np.isfinite(dec.phase_rad))
    # 1e-6 rad of phase is 0.012 nm at the fundamental's 78 um period
    assert np.abs(np.remainder(dec.phase_rad[ok] - full.phase_rad[ok] + math.pi, 2 * math.pi) - math.pi).max() < 1e-6
    assert np.allclose(dec.phase_var, full.phase_var, rtol=1e-5)


def _pixel_noise_fft_reference(image, n=128):
    """pixel_noise_dn as it was: the whole FFT plane, its corner |f_u|, |f_v| > 0.4."""
    h, w = image.shape
    best, r0, c0 = -1.0, (h - n) // 2, (w - n) // 2
    for rr in np.linspace(0, h - n, 3).astype(int):
        for cc in np.linspace(0, w - n, 3).astype(int):
            m = float(image[rr : rr + n : 4, cc : cc + n : 4].mean())
            if m > best * 1.02:
                best, r0, c0 = m, int(rr), int(cc)
    tile = image[r0 : r0 + n, c0 : c0 + n].astype(np.float64)
    hw = L.hann_window(n).astype(np.float64)
    ax = np.abs(np.fft.fft2((tile - tile.mean()) * hw[:, None] * hw[None, :]))
    f = np.abs(np.fft.fftfreq(n))
    p_med = float(np.median(ax[(f[:, None] > 0.4) & (f[None, :] > 0.4)] ** 2))
    return max(math.sqrt(p_med / math.log(2.0) / float((hw**2).sum()) ** 2), 0.29)


@pytest.mark.parametrize("sigma", [0.5, 2.0, 6.0])
def test_pixel_noise_partial_dft_matches_the_fft(rng, sigma):
    img, _, _ = _lattice_frame(rng)
    img = img + rng.normal(0.0, sigma, img.shape).astype(np.float32)
    img[:, :150] *= 0.3  # a dark part: the brightest-window choice matters
    ref = _pixel_noise_fft_reference(img)
    assert L.pixel_noise_dn(img) == pytest.approx(ref, rel=1e-12)
    assert ref > 0.29  # not the quantisation floor: a real comparison
