"""The twin against closed forms: a blurred straight edge, photon transfer, the CRLB."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr

from spiralpos.pose import Pose
from spiralpos.twin import CameraModel, ScreenModel, SensorModel, Twin, crlb

P = 25.4 / 326.0
UNIFORM = ScreenModel(layout="square", fill_x=1.0, fill_y=1.0, black_level=0.0)


def _psi(z):
    """Integral of the normal CDF: d psi / dz = Phi(z)."""
    return z * ndtr(z) + np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)


def edge_photons(x_mm, cam: CameraModel, sen: SensorModel, scale: float, edge_mm: float):
    """Closed form: pixel-integrated Gaussian-blurred edge (lit for X < edge), theta = 0."""
    sig = cam.blur_sigma_px
    u = np.arange(cam.width_px, dtype=float)
    u_e = cam.width_px / 2 + (edge_mm - x_mm) / scale
    a = (u_e - u) / sig
    row = sig * (_psi(a) - _psi(a - 1.0 / sig))
    wbar = float(np.mean(sen.mono_weights))
    return np.broadcast_to(sen.exposure_photons_per_px * wbar * row, cam.shape_hw), a, wbar


@pytest.mark.parametrize("sigma_px", [0.7, 1.5, 3.0])
def test_blurred_edge_matches_the_closed_form(edge_pattern, sigma_px):
    cam = CameraModel(
        width_px=64, height_px=24, blur_sigma_px=sigma_px, pixel_integration="gauss-legendre", samples_per_px=4
    )
    sen = SensorModel()
    twin = Twin(edge_pattern, screen=UNIFORM, camera=cam, sensor=sen)
    x = 150 * P + 0.0123
    got = twin.photons(Pose(x, 100 * P, 0.0, 0.0052))
    want, _, _ = edge_photons(x, cam, sen, 0.0052, 150 * P)
    contrast = want.max() - want.min()
    assert contrast > 1000
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-6 * contrast)


@pytest.mark.parametrize("sigma_px,bound", [(0.7, 2e-3), (1.5, 3e-5), (3.0, 1e-6)])
def test_blurred_edge_with_the_default_pixel_integration(edge_pattern, sigma_px, bound):
    cam = CameraModel(width_px=64, height_px=24, blur_sigma_px=sigma_px)
    sen = SensorModel()
    twin = Twin(edge_pattern, screen=UNIFORM, camera=cam, sensor=sen)
    x = 150 * P + 0.0123
    got = twin.photons(Pose(x, 100 * P, 0.0, 0.0052))
    want, _, _ = edge_photons(x, cam, sen, 0.0052, 150 * P)
    assert np.abs(got - want).max() < bound * np.ptp(want)


def test_photon_transfer_white_screen(white_pattern, rng):
    for bits, exposure in ((8, 17500.0), (10, 9000.0), (12, 3000.0)):
        sen = SensorModel(
            bit_depth=bits, exposure_photons_per_px=exposure, read_noise_e=8.0, dark_offset_dn=4.0, dark_current_e=20.0
        )
        twin = Twin(white_pattern, screen=UNIFORM, camera=CameraModel(width_px=256, height_px=200), sensor=sen)
        r = twin.render(Pose(150 * P, 100 * P, 0.3, 0.0052), rng)
        e = sen.quantum_efficiency * exposure * np.mean(sen.mono_weights) + 20.0
        mean = sen.gain * e + 4.0
        var = sen.gain**2 * (e + 64.0) + 1 / 12
        assert r.raw.dtype == (np.uint8 if bits == 8 else np.uint16)
        np.testing.assert_allclose(r.clean, mean, rtol=1e-9)
        n = r.raw.size
        assert abs(r.raw.mean() - mean) < 4 * np.sqrt(var / n)
        assert abs(r.raw.astype(float).var() / var - 1) < 4 * np.sqrt(2 / n) + 0.01


def test_saturation_clips_at_full_scale(white_pattern, rng):
    sen = SensorModel(bit_depth=10, exposure_photons_per_px=1e6)
    twin = Twin(white_pattern, screen=UNIFORM, camera=CameraModel(width_px=32, height_px=32), sensor=sen)
    r = twin.render(Pose(150 * P, 100 * P, 0.0, 0.0052), rng)
    assert np.all(r.clean == 1023) and np.all(r.raw == 1023)


def test_crlb_of_an_edge_matches_closed_form_and_an_efficient_estimator(edge_pattern, rng):
    cam = CameraModel(
        width_px=48, height_px=16, blur_sigma_px=1.5, pixel_integration="gauss-legendre", samples_per_px=4
    )
    sen = SensorModel(bit_depth=12, exposure_photons_per_px=8000.0, read_noise_e=5.0)
    twin = Twin(edge_pattern, screen=UNIFORM, camera=cam, sensor=sen)
    edge = 150 * P
    x_true = edge + 0.0021
    pose = Pose(x_true, 100 * P, 0.0, 0.0052)
    b = crlb(twin, pose, parameters=("x_mm",))
    assert b.status == "ok"

    # closed form: d mu / d x = -(K eta E wbar / s) (Phi(a) - Phi(a - 1/sigma))
    ph, a, wbar = edge_photons(x_true, cam, sen, 0.0052, edge)
    k_eta_e = sen.gain * sen.quantum_efficiency * sen.exposure_photons_per_px
    g = -(k_eta_e * wbar / 0.0052) * (ndtr(a) - ndtr(a - 1 / 1.5))
    var = sen.variance_dn2(ph)
    sigma_closed = 1 / np.sqrt(np.sum(np.broadcast_to(g, ph.shape) ** 2 / var))
    assert b.sigma["x_mm"] == pytest.approx(sigma_closed, rel=1e-4)

    # an unbiased, efficient estimator built on the closed form only (not on the twin):
    # weighted Gauss-Newton for x, photometry known
    def model(x):
        p, aa, _ = edge_photons(x, cam, sen, 0.0052, edge)
        return sen.expected_dn(p), aa

    w = 1 / var
    est = []
    for _ in range(400):
        img = twin.render(pose, rng).raw.astype(float)
        x = x_true + 0.001  # a start 1 um away
        for _ in range(4):
            mu, aa = model(x)
            gg = np.broadcast_to(-(k_eta_e * wbar / 0.0052) * (ndtr(aa) - ndtr(aa - 1 / 1.5)), mu.shape)
            x += np.sum(w * gg * (img - mu)) / np.sum(w * gg * gg)
        est.append(x)
    est = np.array(est)
    assert abs(est.mean() - x_true) < 4 * sigma_closed / np.sqrt(len(est))  # unbiased
    assert est.std(ddof=1) / b.sigma["x_mm"] == pytest.approx(1.0, abs=0.12)  # efficient


def test_crlb_of_an_off_screen_view_is_singular(default_pattern):
    twin = Twin(default_pattern, camera=CameraModel(width_px=32, height_px=32))
    b = crlb(twin, Pose(-5.0, -5.0, 0.0, 0.0052))
    assert b.status == "singular" and not b.success
    assert all(np.isinf(v) for v in b.sigma.values())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fisher_inverse_judges_singularity_free_of_units(seed):
    from spiralpos.twin.crlb import invert_fisher

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(6, 6))
    f = a @ a.T + 0.5 * np.eye(6)  # well conditioned in its own units ...
    units = 10.0 ** rng.uniform(-9, 9, 6)  # ... in units from nm to km
    fu = f * np.outer(units, units)
    assert np.linalg.cond(fu) > 1e14  # the raw condition number of a good pose
    cov = invert_fisher(fu)
    assert cov is not None
    np.testing.assert_allclose(cov * np.outer(units, units), np.linalg.inv(f), rtol=1e-9)
    # a parameter the view does not determine: two columns that move the pixels alike
    g = rng.normal(size=(3, 500))
    g = np.vstack([g, g[0] * 3e-4 + 1e-15 * rng.normal(size=500)])
    assert invert_fisher((g @ g.T) * np.outer(units[:4], units[:4])) is None
    assert invert_fisher(np.diag([1.0, 0.0])) is None and invert_fisher(np.full((2, 2), np.nan)) is None


def test_photon_transfer_per_bayer_channel_with_white_balance(white_pattern, rng):
    wb = (2.0, 1.0, 0.5)
    m = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    sen = SensorModel(
        colour="bayer-rggb",
        bit_depth=12,
        white_balance=wb,
        colour_matrix=m,
        exposure_photons_per_px=6000.0,
        read_noise_e=4.0,
        dark_offset_dn=10.0,
    )
    twin = Twin(white_pattern, screen=UNIFORM, camera=CameraModel(width_px=256, height_px=200), sensor=sen)
    r = twin.render(Pose(150 * P, 100 * P, 0.1, 0.0052), rng)
    # a uniformly open white square emits the mean of the primaries: each channel sees 1/3
    e = sen.quantum_efficiency * 6000.0 / 3.0
    for (pr, pc), ch in (((0, 0), 0), ((0, 1), 1), ((1, 0), 1), ((1, 1), 2)):
        k = sen.gain * wb[ch]
        raw = r.raw[pr::2, pc::2].astype(float)
        mean, var = k * e + 10.0, k * k * (e + 16.0) + 1 / 12
        np.testing.assert_allclose(r.clean[pr::2, pc::2], mean, rtol=1e-9)
        n = raw.size
        assert abs(raw.mean() - mean) < 4 * np.sqrt(var / n)
        assert abs(raw.var() / var - 1) < 4 * np.sqrt(2 / n) + 0.01


def test_crlb_matches_the_scatter_of_a_model_fit_on_a_real_lattice_view(default_pattern, rng):
    # 8-bit mono frames of the default pattern (lattice and an arm): the bound holds for a
    # Gauss-Newton fit of (x, y) with the twin as its model; this checks the noise model,
    # quantisation included, and the Fisher sum on a realistic view
    twin = Twin(default_pattern, camera=CameraModel(width_px=40, height_px=32))
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    b = crlb(twin, pose, parameters=("x_mm", "y_mm"))
    h = 0.01 * 0.0052
    mu0 = twin.expected(pose)
    gx = (
        twin.expected(Pose(pose.x_mm + h, pose.y_mm, 0.3, 0.0052))
        - twin.expected(Pose(pose.x_mm - h, pose.y_mm, 0.3, 0.0052))
    ) / (2 * h)
    gy = (
        twin.expected(Pose(pose.x_mm, pose.y_mm + h, 0.3, 0.0052))
        - twin.expected(Pose(pose.x_mm, pose.y_mm - h, 0.3, 0.0052))
    ) / (2 * h)
    w = 1 / twin.sensor.variance_dn2(twin.photons(pose))
    G = np.stack([gx.ravel(), gy.ravel()], 1)
    A = G.T @ (G * w.ravel()[:, None])
    est = []
    for _ in range(300):
        img = twin.render(pose, rng).raw.astype(float)
        # one weighted Gauss-Newton step from the truth is the efficient linearised estimator
        est.append(np.linalg.solve(A, G.T @ (w.ravel() * (img - mu0).ravel())))
    est = np.array(est)
    assert np.all(np.abs(est.mean(axis=0)) < 4 * np.array([b.sigma["x_mm"], b.sigma["y_mm"]]) / np.sqrt(300))
    assert est[:, 0].std(ddof=1) / b.sigma["x_mm"] == pytest.approx(1.0, abs=0.15)
    assert est[:, 1].std(ddof=1) / b.sigma["y_mm"] == pytest.approx(1.0, abs=0.15)


def test_photometric_nuisance_parameters_only_widen_the_bound(default_pattern):
    twin = Twin(default_pattern, camera=CameraModel(width_px=64, height_px=48))
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    a = crlb(twin, pose)
    b = crlb(twin, pose, parameters=("x_mm", "y_mm", "theta_rad", "brightness", "offset_dn"))
    assert b.status == "ok" and b.fisher.shape == (5, 5)
    for p in ("x_mm", "y_mm", "theta_rad"):
        assert a.sigma[p] <= b.sigma[p] * (1 + 1e-9)
        assert b.sigma[p] < 1.05 * a.sigma[p]  # the lattice view decouples pose from photometry
    # the offset's bound is that of a mean over the pixels
    var = twin.sensor.variance_dn2(twin.photons(pose))
    assert b.sigma["offset_dn"] >= 1 / np.sqrt(np.sum(1 / var)) * (1 - 1e-9)
