"""A camera.json with ``rolling_shutter``: the lattice refined as the centre row saw it
(locator/rolling_shutter.py), so a move during the readout is a fix, not a refusal or a
confident wrong answer; the square model's fixes of the same frames are checked too."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.errors import ConfigError, SpiralposError
from spiralpos.locator import CameraInfo, locate
from spiralpos.locator.integrity import check_readout_motion
from spiralpos.locator.lattice import readout as rs
from spiralpos.locator.lattice.core import harmonic_sums, refinement_window
from spiralpos.locator.lattice.square import measure_lattice
from spiralpos.locator.limits import DEFAULT_LIMITS as LIMITS
from spiralpos.locator.models.camera import Readout
from spiralpos.pose import Pose

from locator_views import image_motion_px, readout_move, z_score


@pytest.fixture(scope="module")
def rolling_camera(calibrated_camera):
    return replace(calibrated_camera, readout=replace(calibrated_camera.readout, rolling_shutter=True))


# --- the model on a synthetic lattice ------------------------------------------------


def _affine_lattice(shape_hw, kappa, phi, beta, phase0=(0.3, -1.1)):
    """A lattice image whose axis wave vectors are axis_k((kappa, phi, beta)): harmonics 1-3,
    phases phase0 * m at the frame centre."""
    h, w = shape_hw
    u = (np.arange(w) + 0.5) - w / 2.0
    v = (np.arange(h) + 0.5) - h / 2.0
    uu, vv = np.meshgrid(u, v)
    ka, kb = rs.axis_k((kappa, phi) + tuple(beta))
    img = np.full((h, w), 100.0)
    for k, p0 in ((ka, phase0[0]), (kb, phase0[1])):
        for m, amp in ((1, 8.0), (2, 5.0), (3, 6.0)):
            img += amp * np.cos(m * (k[0] * uu + k[1] * vv) + m * p0)
    return img.astype(np.float32)


def _sums_at(img, theta, exact: bool = False):
    """The lattice stage's sums (F, dF, d2F) at theta's harmonics; ``exact``: in float64
    by their definition, sum over pixels of window * I * (1, -i x, -x x') e^{-i k . x}."""
    h, w = img.shape
    ka, kb = rs.axis_k(theta)
    pairs = [(ax, m) for ax in (0, 1) for m in (1, 2, 3)]
    kvec = np.array([m * (ka if ax == 0 else kb) for ax, m in pairs])
    hu, hv = refinement_window(w).astype(np.float64), refinement_window(h).astype(np.float64)
    if not exact:
        return dict(zip(pairs, harmonic_sums(img, kvec, hu, hv))), pairs
    u = (np.arange(w) + 0.5) - w / 2.0
    v = (np.arange(h) + 0.5) - h / 2.0
    uu, vv = np.meshgrid(u, v)
    a = np.outer(hv, hu) * img.astype(np.float64)
    out = {}
    for pm, k in zip(pairs, kvec):
        z = a * np.exp(-1j * (k[0] * uu + k[1] * vv))
        x = (uu, vv)
        out[pm] = (
            z.sum(),
            np.array([(-1j * x[i] * z).sum() for i in range(2)]),
            np.array([[-(x[i] * x[j] * z).sum() for j in range(2)] for i in range(2)]),
        )
    return out, pairs


def _power(img, theta):
    res, pairs = _sums_at(img, theta, exact=True)
    return sum(abs(res[pm][0]) ** 2 for pm in pairs)


def test_objective_is_the_derivative_of_the_power():
    """Gradient and Hessian of P = sum |F(m k)|^2 in (kappa, phi, beta_a, beta_b) against
    central differences of P itself (passes over the image at each point)."""
    img = _affine_lattice((48, 64), 0.43, 0.21, (2e-3, -3e-3))
    theta = np.array([0.4302, 0.2103, 1.5e-3, -2.6e-3])  # near, not at, the peak
    res, pairs = _sums_at(img, theta, exact=True)
    grad, hess = rs.objective(res, pairs, theta)
    steps = np.full(4, 1e-5)
    for i in range(4):
        e = np.zeros(4)
        e[i] = steps[i]
        num = (_power(img, theta + e) - _power(img, theta - e)) / (2 * steps[i])
        assert num == pytest.approx(grad[i], rel=1e-4, abs=1e-6 * np.abs(grad).max())
        for j in range(4):
            f = np.zeros(4)
            f[j] = steps[j]
            num2 = (
                _power(img, theta + e + f)
                - _power(img, theta + e - f)
                - _power(img, theta - e + f)
                + _power(img, theta - e - f)
            ) / (4 * steps[i] * steps[j])
            assert num2 == pytest.approx(hess[i, j], rel=2e-3, abs=2e-4 * np.abs(hess).max())


def test_extrapolate_agrees_with_a_pass():
    img = _affine_lattice((160, 192), 0.43, 0.21, (2e-4, -3e-4))
    t0 = np.array([0.43, 0.21, 0.0, 0.0])
    t1 = np.array([0.43 + 2e-5, 0.21 - 3e-5, 2e-4, -3e-4])
    res0, _ = _sums_at(img, t0)
    res1, _ = _sums_at(img, t1)
    moved = rs.extrapolate(res0, t0, t1)
    for pm in res1:
        assert abs(moved[pm][0] - res1[pm][0]) < 2e-3 * abs(res1[pm][0])


@pytest.mark.parametrize("phi", [0.0, 0.35, -0.7, 1.2])
def test_a_sheared_lattice_reads_its_centre_phase_and_motion(phi):
    """A lattice sheared as a readout during a 0.4 px move shears it, under a weight lit in
    the top half only (the phases are read there, ~70 rows above the centre): the
    rolling-shutter refinement gives the centre row's phases and the motion; the square one's
    phases are off by the slope times the lever (~0.1 rad for the 3rd harmonics)."""
    h, w = 320, 384
    kappa = 2 * math.pi / 15.0
    motion = np.array([0.25, -0.3])  # the image's shift from the first row to the last, px
    # beta = kappa (e_a . D, e_b . D) / H with D = -motion
    ea, eb = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
    beta = (-kappa * ea @ motion / h, -kappa * eb @ motion / h)
    img = _affine_lattice((h, w), kappa, phi, beta)
    img += np.random.default_rng(17).normal(0.0, 1.0, img.shape).astype(np.float32)  # a little pixel noise
    # lit in the top half, with a smooth edge as the lit weight's (a hard one's spectral
    # leak from the other harmonics would bias the v-slopes)
    t = np.clip((np.arange(h) - 0.4 * h) / (0.25 * h), 0.0, 1.0)
    weight = np.repeat((0.5 * (1.0 + np.cos(math.pi * t)))[:, None], w, axis=1).astype(np.float32)
    start = (kappa * 1.00001, phi + 1e-5)
    got = measure_lattice(img, period_range_px=(12, 18), start=start, weight=weight, rolling_shutter=True)
    square = measure_lattice(img, period_range_px=(12, 18), start=start, weight=weight)
    assert got.success and square.success
    assert got.rolling_shutter and not square.rolling_shutter
    # within 4 of its own sigmas (~0.005 px here) and a leak's bias of a few 1e-3 px
    sig = np.sqrt(np.diag(got.readout_motion_cov_px2))
    assert np.all(sig > 0) and np.all(np.abs(np.array(got.readout_motion_px) - motion) < 4 * sig + 3e-3)

    # the phases, each harmonic m at m * phase0 (wrapped), canonical axes aside: compare the
    # axis-free spread of phase errors on the harmonics of either axis
    # (each in units of its sigma: the phase's noise and the slopes' carried to the centre)
    def phase_error(lat, in_sigmas: bool):
        errs = []
        for row, var in zip(lat.phase_rad, lat.phase_var):
            for j, m in enumerate((1, 2, 3)):
                best = min(abs(math.remainder(row[j] - m * p0, 2 * math.pi)) for p0 in (0.3, -1.1, -0.3, 1.1))
                sigma = math.sqrt(var[j] + (m * kappa) ** 2 * lat.readout_centre_var_px2)
                errs.append(best / sigma if in_sigmas else best)
        return max(errs)

    assert got.readout_centre_var_px2 > 0.0
    assert phase_error(got, True) < 4.0, phase_error(got, True)
    assert phase_error(square, False) > 0.03  # the 3rd harmonics' ~0.1 rad


# --- twin frames ---------------------------------------------------------------------


def test_a_slow_move_the_square_model_gets_wrong_is_a_fix(twin, calibrated_camera, rolling_camera):
    """0.02 px of motion during the readout: within the squareness test's tail, the square
    model's fix is 10 nm off at 8 sigma (the case of benchmarks/robustness.py's 6 wrong
    fixes); modelled, it is within its sigma and the motion is read."""
    start, end = readout_move(Pose(58.03, 12.37, 1.64, 0.005055), 0.02, 135.0)
    r = twin.render(start, np.random.default_rng(7171), motion_to=end, rolling_shutter=True)
    square = locate(r.image, twin.pattern, calibrated_camera)
    assert square.ok and z_score(square, r.pose) > 5.0  # what the model is for
    fix = locate(r.image, twin.pattern, rolling_camera)
    assert fix.ok, fix.reason
    assert z_score(fix, r.pose) < 3.0
    np.testing.assert_allclose(fix.diagnostics.readout_motion_px, image_motion_px(start, end, r.image.shape), atol=3e-3)


@pytest.mark.parametrize(
    "pose, length_px, direction_deg",
    [
        (Pose(41.0, 23.0, 0.4, 0.0051), 0.1, 90.0),
        (Pose(60.0, 14.0, -2.0, 0.0054), 0.5, 30.0),
        (Pose(25.0, 30.0, 2.9, 0.0050), 0.8, -60.0),
    ],
)
def test_a_move_during_the_readout_is_a_fix_cold_and_tracked(
    twin, calibrated_camera, rolling_camera, pose, length_px, direction_deg
):
    """The moves the global-shutter camera.json refuses as not square
    (test_locator_rolling_shutter.py) are fixes within 3 sigma, cold and tracked."""
    prior = locate(twin.render(pose, np.random.default_rng(1)).image, twin.pattern, rolling_camera)
    assert prior.ok
    start, end = readout_move(pose, length_px, direction_deg)
    r = twin.render(start, np.random.default_rng(7171), motion_to=end, rolling_shutter=True)
    assert not locate(r.image, twin.pattern, calibrated_camera).ok
    expected = image_motion_px(start, end, r.image.shape)
    for fix in (
        locate(r.image, twin.pattern, rolling_camera),
        locate(r.image, twin.pattern, rolling_camera, prior=prior),
    ):
        assert fix.ok, fix.reason
        assert z_score(fix, r.pose) < 3.0
        assert abs(fix.theta_rad - r.pose.theta_rad) < 5e-6
        np.testing.assert_allclose(fix.diagnostics.readout_motion_px, expected, atol=4e-3)
    assert fix.diagnostics.tracked


def test_a_still_frame_reads_no_motion(twin, calibrated_camera, rolling_camera, rng):
    pose = Pose(52.0, 31.0, -0.9, 0.0053)
    frame = twin.render(pose, rng).image
    fix = locate(frame, twin.pattern, rolling_camera)
    square = locate(frame, twin.pattern, calibrated_camera)
    assert fix.ok and square.ok
    assert math.hypot(*fix.diagnostics.readout_motion_px) < 0.01
    assert z_score(fix, pose) < 4.0
    # the reading is within what still views read (the lines' edges bend the slopes): the
    # fix is the square lattice's, the reading's effect in its sigma
    assert not fix.diagnostics.readout_corrected
    assert (fix.x_mm, fix.y_mm, fix.theta_rad) == (square.x_mm, square.y_mm, square.theta_rad)
    assert fix.sigma_x_mm >= square.sigma_x_mm and fix.sigma_y_mm >= square.sigma_y_mm
    assert all(math.isnan(v) for v in square.diagnostics.readout_motion_px)
    assert not square.diagnostics.readout_corrected


def test_the_gate(twin, rolling_camera):
    """chosen_lattice: the readout corrected beyond READOUT_GATE_PX of reading, the square
    lattice with the reading's effect in its variance within it."""
    from spiralpos.locator.lattice.core import LatticeFine

    start, end = readout_move(Pose(58.03, 12.37, 1.64, 0.005055), 0.02, 135.0)
    r = twin.render(start, np.random.default_rng(7171), motion_to=end, rolling_shutter=True)
    fix = locate(r.image, twin.pattern, rolling_camera)
    assert fix.ok and fix.diagnostics.readout_corrected
    square = replace(
        LatticeFine(
            True, "", 0.4, 0.1, np.eye(2), np.zeros((2, 3)), np.ones((2, 3)), np.ones((2, 3)), (1, 2, 3), 0.1, 50.0, 1.0
        ),
        weight_moments_px=(-90.0, 120.0, 1.0, 0.0, 1.0),
    )
    for d, corrected in (
        (0.3 * rs.READOUT_GATE_PX, False),
        (0.9 * rs.READOUT_GATE_PX, False),
        (1.5 * rs.READOUT_GATE_PX, True),
    ):
        lat = replace(
            square,
            kappa_rad_per_px=0.41,
            rolling_shutter=True,
            readout_corrected=True,
            readout_motion_px=(0.6 * d, 0.8 * d),
            square_fit=square,
        )
        got = rs.chosen_lattice(lat, (1024, 1280))
        assert got.readout_corrected is corrected and got.square_fit is None and got.rolling_shutter
        assert got.readout_motion_px == pytest.approx((0.6 * d, 0.8 * d))
        if corrected:
            assert got.kappa_rad_per_px == 0.41
        else:
            assert got.kappa_rad_per_px == 0.4
            # |(-90, 120)| = 150 px of lever, the reading beyond the still views'
            assert got.readout_centre_var_px2 == pytest.approx(
                (150.0 / 1024) ** 2 * max(0.0, d * d - rs.READOUT_NOISE_PX**2), abs=1e-30
            )
            assert (got.readout_centre_var_px2 > 0.0) is (d > rs.READOUT_NOISE_PX)


def test_a_fast_move_is_a_fix_cold_and_tracked(twin, rolling_camera):
    """3 px during the readout (the 3rd harmonics' phases wind by ~4 rad over the frame): the
    slopes from the fundamentals first, the spiral's points un-sheared; within 3 sigma, cold
    and tracked (this had been an ambiguous spiral fit, or refused beyond 2 px)."""
    pose = Pose(45.0, 20.0, 0.8, 0.0052)
    prior = locate(twin.render(pose, np.random.default_rng(2)).image, twin.pattern, rolling_camera)
    assert prior.ok
    start, end = readout_move(pose, 3.0, 20.0)
    r = twin.render(start, np.random.default_rng(3), motion_to=end, rolling_shutter=True)
    expected = image_motion_px(start, end, r.image.shape)
    for fix in (
        locate(r.image, twin.pattern, rolling_camera),
        locate(r.image, twin.pattern, rolling_camera, prior=prior),
    ):
        assert fix.ok, fix.reason
        assert z_score(fix, r.pose) < 3.0
        np.testing.assert_allclose(fix.diagnostics.readout_motion_px, expected, atol=5e-3)
        assert fix.diagnostics.readout_corrected
    assert fix.diagnostics.tracked


def test_rows_exposed_during_the_readout(twin, rolling_camera):
    """Each row exposed over half the move (the twin's exposure_fraction): 0.5 px during the
    readout and 0.5 px of smear within each row.  The smear scales every row's harmonics
    alike: the fix is the centre row's mid-exposure pose, the motion read the readout's share."""
    start, end = readout_move(Pose(33.0, 28.0, -1.1, 0.0053), 1.0, 75.0)
    r = twin.render(start, np.random.default_rng(11), motion_to=end, rolling_shutter=True, exposure_fraction=0.5)
    fix = locate(r.image, twin.pattern, rolling_camera)
    assert fix.ok, fix.reason
    assert z_score(fix, r.pose) < 3.0
    np.testing.assert_allclose(
        fix.diagnostics.readout_motion_px, 0.5 * image_motion_px(start, end, r.image.shape), atol=4e-3
    )


def test_a_speed_change_during_the_readout_is_read_and_corrected(twin, rolling_camera, monkeypatch):
    """The speed ramped from 0.1 to 1.9 times its mean over a 0.2 px readout move: the
    four-parameter lattice's phases are those of the plane through the rows' displacement,
    0.011 px from the centre row's (a 57 nm error at 14 sigma with the correction off); the
    phase curvature reads the change and the fix is within 3 sigma."""
    from spiralpos.locator.lattice import readout as rsm

    start, end = readout_move(Pose(44.0, 21.0, 2.3, 0.0052), 0.2, -40.0)
    r = twin.render(start, np.random.default_rng(5), motion_to=end, rolling_shutter=True, speed_ramp=0.9)
    fix = locate(r.image, twin.pattern, rolling_camera)
    assert fix.ok, fix.reason
    assert fix.diagnostics.readout_accel_corrected and z_score(fix, r.pose) < 3.0
    true_change = 2 * 0.9 * image_motion_px(start, end, r.image.shape)
    np.testing.assert_allclose(fix.diagnostics.readout_speed_change_px, true_change, atol=0.06)
    monkeypatch.setattr(rsm, "ACCEL_GATE_PX", math.inf)
    monkeypatch.setattr(rsm, "ACCEL_NOISE_PX", math.inf)
    off = locate(r.image, twin.pattern, rolling_camera)
    assert not off.ok or z_score(off, r.pose) > 5.0  # what the correction is for


def test_a_quadratic_readout_is_read_from_the_phase_curvature():
    """A lattice whose rows are displaced by A v'^2 / 2 (and a keystone-free square): the joint
    reading gives A and no keystone; a uniform weight's lever is H^2 / 12."""
    from spiralpos.locator.lattice.curvature import keystone_and_acceleration, regression_lever_px2, weight_moments

    h, w = 384, 448
    kappa, phi = 2 * math.pi / 15.0, 0.2
    acc = np.array([3e-6, -2e-6])  # px / px^2: A H^2 = (0.44, -0.29) px
    u = (np.arange(w) + 0.5) - w / 2.0
    v = (np.arange(h) + 0.5) - h / 2.0
    uu, vv = np.meshgrid(u, v)
    du, dv = 0.5 * acc[0] * vv**2, 0.5 * acc[1] * vv**2
    img = np.full((h, w), 100.0)
    ka, kb = rs.axis_k((kappa, phi, 0.0, 0.0))
    for k in (ka, kb):
        for m, amp in ((1, 8.0), (2, 5.0), (3, 6.0)):
            img += amp * np.cos(m * (k[0] * (uu - du) + k[1] * (vv - dv)))
    img = img.astype(np.float32) - 100.0
    hu, hv = refinement_window(w).astype(np.float64), refinement_window(h).astype(np.float64)
    pairs = [(ax, m) for ax in (0, 1) for m in (1, 2, 3)]
    kvec = np.array([m * (ka if ax == 0 else kb) for ax, m in pairs])
    res = dict(zip(pairs, harmonic_sums(img, kvec, hu, hv)))
    mom, centroid = weight_moments(np.outer(hv, hu), u, v, centroid=True)
    keystone, got = keystone_and_acceleration(res, pairs, kappa, phi, mom)
    np.testing.assert_allclose(got, acc, atol=0.03 * abs(acc).max())
    assert max(abs(g) for g in keystone) * w < 5e-6
    flat, c = weight_moments(np.ones((h, w)), u, v, centroid=True)
    assert regression_lever_px2(flat, c) == pytest.approx((h * h - 1) / 12.0, rel=1e-9)


def test_the_slopes_from_the_fundamentals_first_where_a_fast_move_needs_it():
    """A lattice sheared by 3 px over the readout: from the square solution the slopes'
    harmonics (2, 3) give no converged peak, the fundamentals first do; the motion is read."""
    h, w = 512, 640
    kappa, phi = 2 * math.pi / 15.0, 0.3
    motion = np.array([2.4, 1.8])
    ea, eb = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
    beta = (-kappa * ea @ motion / h, -kappa * eb @ motion / h)
    img = _affine_lattice((h, w), kappa, phi, beta)
    img += np.random.default_rng(9).normal(0.0, 1.0, img.shape).astype(np.float32)
    start = (kappa * 1.00001, phi + 1e-5)
    square = measure_lattice(img, period_range_px=(12, 18), start=start)
    assert square.success
    res, pairs = _sums_at(img, (*square.square_kappa_phi, 0.0, 0.0))
    theta0 = np.array([*square.square_kappa_phi, 0.0, 0.0])
    direct = rs._steps(img, res, rs.slope_pairs(pairs), theta0, 4, "slopes", {})
    assert direct is None or not direct[2]
    got = measure_lattice(img, period_range_px=(12, 18), start=start, rolling_shutter=True)
    assert got.success and got.readout_corrected
    np.testing.assert_allclose(got.readout_motion_px, motion, atol=5e-3)


def test_check_readout_motion():
    lim = LIMITS.max_readout_motion_px
    assert check_readout_motion((0.0, 0.0)) == "" and check_readout_motion((0.6 * lim, 0.6 * lim)) == ""
    assert check_readout_motion((math.nan, math.nan)) == ""
    why = check_readout_motion((0.8 * lim, 0.8 * lim))
    assert "rolling-shutter readout" in why and f"{math.hypot(0.8 * lim, 0.8 * lim):.2f} px" in why


def test_the_polish_is_skipped_when_the_image_moved(twin, rolling_camera, calibrated_response):
    """The image model is of a still view: a fix whose image moved during the readout stays
    the lattice fix (which models it), with the reason."""
    cam = replace(rolling_camera, screen_response=calibrated_response.response)
    start, end = readout_move(Pose(41.0, 23.0, 0.4, 0.0051), 0.1, 90.0)
    r = twin.render(start, np.random.default_rng(7171), motion_to=end, rolling_shutter=True)
    fix = locate(r.image, twin.pattern, cam)
    assert fix.ok and fix.source == "lattice"
    assert "rolling-shutter readout" in fix.diagnostics.polish
    assert z_score(fix, r.pose) < 3.0


# --- camera.json ---------------------------------------------------------------------


def test_camera_json_round_trip(tmp_path, rolling_camera):
    from spiralpos.locator import load_camera

    back = load_camera(rolling_camera.save(tmp_path / "camera.json"))
    assert back.readout.rolling_shutter is True and back == rolling_camera
    assert CameraInfo().readout.rolling_shutter is False


@pytest.mark.parametrize("k1, centre", [(1e-3, (0.0, 0.0)), (2e-3, (25.0, -15.0))])
def test_a_move_through_a_lens_in_camera_json(twin, calibrated_camera, k1, centre):
    """Through a lens in camera.json the lens's share of the slopes is taken out (its
    correction replays the rolling-shutter refinement): the motion is read, the fix within
    its sigma, where the square model's is 9 nm off at 8 sigma."""
    from spiralpos.twin import Twin

    bent = Twin(
        twin.pattern,
        twin.screen,
        replace(twin.camera, k1=k1, distortion_centre_u_px=centre[0], distortion_centre_v_px=centre[1]),
        twin.sensor,
    )
    square = replace(calibrated_camera, lens=replace(calibrated_camera.lens, k1=k1, centre_px=centre))
    rolling = replace(square, readout=replace(square.readout, rolling_shutter=True))
    start, end = readout_move(Pose(58.03, 12.37, 1.64, 0.005055), 0.02, 135.0)
    r = bent.render(start, np.random.default_rng(7), motion_to=end, rolling_shutter=True)
    before = locate(r.image, twin.pattern, square)
    assert before.ok and z_score(before, r.pose) > 5.0
    fix = locate(r.image, twin.pattern, rolling)
    assert fix.ok, fix.reason
    assert z_score(fix, r.pose) < 3.0
    np.testing.assert_allclose(fix.diagnostics.readout_motion_px, image_motion_px(start, end, r.image.shape), atol=3e-3)
    # a still view through the lens reads no motion (the lens's own non-squareness, 20-36
    # ppm, is not taken for one)
    still = locate(bent.render(Pose(33.0, 27.0, 2.2, 0.0052), np.random.default_rng(6)).image, twin.pattern, rolling)
    assert still.ok and math.hypot(*still.diagnostics.readout_motion_px) < 0.005


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(
        st.integers(), st.floats(allow_nan=True), st.text(max_size=5), st.none(), st.lists(st.booleans(), max_size=2)
    )
)
def test_bad_rolling_shutter_values(value):
    with pytest.raises(ConfigError, match="rolling_shutter"):
        CameraInfo(readout=Readout(rolling_shutter=value))


def test_from_dict_rejects_a_bad_value():
    d = CameraInfo().to_dict()
    d["camera"]["readout"]["rolling_shutter"] = "yes"
    with pytest.raises(SpiralposError):
        CameraInfo.from_dict(d)


def test_calibration_of_a_rolling_shutter_camera(twin, default_pattern, calibrated_camera):
    """Still calibration frames read through a rolling-shutter camera.json: the lattice the
    fixes will rest on (the square one, their readings within the still views'), so the
    offsets are the global shutter's, and camera.json keeps rolling_shutter."""
    from spiralpos.calibration import calibrate_camera

    rng = np.random.default_rng(424242)  # the frames of the calibrated_camera fixture
    frames, poses = [], []
    for _ in range(6):
        pose = Pose(rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), 0.0052)
        frames.append(twin.render(pose, rng).image)
        poses.append(pose)
    cam = calibrate_camera(
        frames, poses, default_pattern, CameraInfo(scale_mm_per_px=0.0052, readout=Readout(rolling_shutter=True))
    )
    assert cam.readout.rolling_shutter
    np.testing.assert_allclose(cam.lattice.offset_mm, calibrated_camera.lattice.offset_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        cam.lattice.harmonic_offsets_mm, calibrated_camera.lattice.harmonic_offsets_mm, rtol=0, atol=1e-9
    )


# --- fast moves: the spiral's points and the straightness test under the readout's shear ---


def test_unshear_px():
    """Row v was read (v - H / 2) / H of the readout after the centre row: a point there is
    moved back by that fraction of the motion; the centre row's points stay."""
    uv = np.array([[10.0, 512.0], [300.0, 0.0], [7.0, 1024.0], [-3.0, 256.0]])
    got = rs.unshear_px(uv, (0.8, -0.4), 1024)
    np.testing.assert_array_equal(got[0], uv[0])
    np.testing.assert_allclose(got[1], uv[1] + 0.5 * np.array([0.8, -0.4]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(got[2], uv[2] - 0.5 * np.array([0.8, -0.4]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(got[3], uv[3] + 0.25 * np.array([0.8, -0.4]), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(rs.unshear_px(uv, (0.0, 0.0), 1024), uv)


@pytest.mark.parametrize("phi", [0.0, 0.35, -0.7, 1.2])
def test_region_kappa_is_the_frames_on_a_sheared_lattice(phi):
    """A lattice sheared by a 1.5 px readout move, lit in its top part: its central quarter,
    read with the frame's slopes held, has the frame's kappa (a straight view: the straightness
    test reads < 1 ppm), where square fits of the quarter and of the frame differ by ~75 ppm
    (the test's old reading); 200 ppm finer in the quarter (a lens's kind of bend) reads as
    200 ppm."""
    from spiralpos.locator.lattice.core import refine_joint
    from spiralpos.locator.lattice.lens import lattice_bend

    h, w = 512, 640
    kappa = 2 * math.pi / 15.0
    motion = np.array([1.2, -0.9])
    ea, eb = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
    beta = (-kappa * ea @ motion / h, -kappa * eb @ motion / h)
    # a little noise (0.01 DN: kappa's own noise on the quarter ~0.1 ppm; at 1 DN, ~10)
    img = _affine_lattice((h, w), kappa, phi, beta)
    img += np.random.default_rng(5).normal(0.0, 0.01, img.shape).astype(np.float32)
    t = np.clip((np.arange(h) - 0.4 * h) / (0.25 * h), 0.0, 1.0)
    weight = np.repeat((0.5 * (1.0 + np.cos(math.pi * t)))[:, None], w, axis=1).astype(np.float32)
    lat = measure_lattice(
        img, period_range_px=(12, 18), start=(kappa * 1.00001, phi + 1e-5), weight=weight, rolling_shutter=True
    )
    assert lat.success and lat.readout_corrected
    np.testing.assert_allclose(lat.readout_motion_px, motion, atol=1e-3)
    weighted = ((img - 100.0) * weight).astype(np.float32)  # W (I - c), as the lattice stage's
    quarter = (slice(h // 4, h // 4 + h // 2), slice(w // 4, w // 4 + w // 2))
    assert abs(lattice_bend(weighted, lat)) < 1e-6
    k_sq, *_ = refine_joint(weighted[quarter], *lat.square_kappa_phi, iterations=4)
    assert k_sq / lat.square_kappa_phi[0] - 1.0 > 5e-5
    # the same lattice 200 ppm finer in the quarter: a bend the test must see
    finer = _affine_lattice((h, w), kappa * 1.0002, phi, (beta[0] * 1.0002, beta[1] * 1.0002))
    finer = ((finer - 100.0) * weight).astype(np.float32)[quarter]
    assert rs.region_kappa(finer, lat, h) / lat.kappa_rad_per_px - 1.0 == pytest.approx(2e-4, abs=2e-6)
