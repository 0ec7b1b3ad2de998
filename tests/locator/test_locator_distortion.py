"""The lens's radial distortion: its convention, its calibration from the lattice, and the
lattice fix and the polish through a distorting lens."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.calibration.lens import calibrate_distortion, frame_lattice, significant, tile_phases
from spiralpos.errors import ConfigError, SpiralposError
from spiralpos.locator import CameraInfo, load_camera, locate
from spiralpos.locator.frontend import edge_points, extract_plane
from spiralpos.locator.lattice.lens import correct_lattice
from spiralpos.locator.lattice.square import coarse_lattice, measure_lattice
from spiralpos.locator.models.camera import LensModel
from spiralpos.locator.models.lens import displacement_px
from spiralpos.pose import Pose

from locator_views import random_views as _views


@pytest.fixture(scope="module")
def bent_twin(twin):
    """The default twin through a lens with k1 = 1e-3, k2 = -2e-4 (0.66 px in the corners)."""
    from spiralpos.twin import Twin

    return Twin(twin.pattern, twin.screen, replace(twin.camera, k1=1e-3, k2=-2e-4), twin.sensor)


def _lattice(plane, pattern):
    """The lattice of a frame's plane as locate measures it (the decimated lit weight):
    (LatticeFine, EdgePoints, period range)."""
    pr = CameraInfo(scale_mm_per_px=0.0052).period_range_px(pattern.screen.pitch_mm)
    start = coarse_lattice(plane, period_range_px=pr)
    per = 2 * math.pi / start[0]
    e = edge_points(
        plane,
        decimation=int(np.clip(round(per / 4), 1, 8)),
        period_px=per,
        line_width_px=pattern.design.line_width_px * per,
    )
    return measure_lattice(plane, period_range_px=pr, start=start, weight_small=(e.lit_weight, e.decimation)), e, pr


@pytest.mark.parametrize("centre", [(0.0, 0.0), (25.0, -15.0)])
@pytest.mark.parametrize("du, dv", [(0.0, 0.0), (640.0, 512.0), (-300.5, 17.25), (0.0, -512.0)])
def test_displacement_is_the_twins_convention(twin, du, dv, centre):
    """delta(d) = (d - c)(k1 rho^2 + k2 rho^4) is what the twin renders: its ideal offsets minus d."""
    cam = replace(twin.camera, k1=1e-3, k2=-2e-4, distortion_centre_u_px=centre[0], distortion_centre_v_px=centre[1])
    ddu, ddv = displacement_px(du, dv, cam.shape_hw, 1e-3, -2e-4, centre)
    iu, iv = cam.ideal_offsets(du, dv)
    assert ddu == pytest.approx(iu - du, abs=1e-12) and ddv == pytest.approx(iv - dv, abs=1e-12)
    if (du, dv) == (640.0, 512.0) and centre == (0.0, 0.0):  # the corner: rho = 1
        assert math.hypot(ddu, ddv) == pytest.approx(0.5 * math.hypot(1280, 1024) * 8e-4)


@pytest.mark.parametrize("centre", [(0.0, 0.0), (25.0, -15.0)])
@pytest.mark.parametrize("du, dv", [(640.0, 512.0), (-300.5, 17.25), (0.0, -512.0)])
def test_tangential_displacement_is_the_twins(twin, du, dv, centre):
    """The decentring terms (p1, p2) about the lens's centre: the twin's ideal offsets minus d,
    and what the polish's kernel bends a pixel by."""
    from spiralpos.locator.kernels.model import _bend
    from spiralpos.locator.models.lens import view_displacement_px

    cam = replace(
        twin.camera, k1=1e-3, p1=2e-4, p2=-1e-4, distortion_centre_u_px=centre[0], distortion_centre_v_px=centre[1]
    )
    ddu, ddv = displacement_px(du, dv, cam.shape_hw, 1e-3, 0.0, centre, (2e-4, -1e-4))
    iu, iv = cam.ideal_offsets(du, dv)
    assert ddu == pytest.approx(iu - du, abs=1e-12) and ddv == pytest.approx(iv - dv, abs=1e-12)
    vu, vv = view_displacement_px(du, dv, cam.shape_hw, 1e-3, 0.0, centre, tangential=(2e-4, -1e-4))
    assert (vu, vv) == pytest.approx((ddu, ddv), abs=1e-12)
    bu, bv = _bend(du, dv, 4.0 / (1280**2 + 1024**2), 1e-3, 0.0, centre[0], centre[1], 0.0, 0.0, 0.0, 0.0, 2e-4, -1e-4)
    assert (bu, bv) == pytest.approx((ddu, ddv), abs=1e-12)


@pytest.fixture(scope="module")
def tangential_twin(twin):
    """The default twin through a lens with tangential terms alone: p1 = 1e-4 (0.25 px in the
    corners), p2 = -4e-5."""
    from spiralpos.twin import Twin

    return Twin(twin.pattern, twin.screen, replace(twin.camera, p1=1e-4, p2=-4e-5), twin.sensor)


def test_a_tangential_lens_is_calibrated_and_seen_through(tangential_twin, default_pattern):
    """The tiles of 8 frames find p1, p2 within 4 sigma (sigma < 3e-6) and no radial term;
    the fixes through the calibrated camera.json are within 4 sigma at a few nm, where the
    lens calibrated without them (a tilt's keystone taking what it can) left fixes tens of
    nm off, and no lens in camera.json had every view refused."""
    frames, poses = _views(tangential_twin, np.random.default_rng(31), 8)
    fit = calibrate_distortion(frames, default_pattern)
    assert fit.success and not fit.significant
    for got, true, sig in zip(fit.tangential, (1e-4, -4e-5), fit.tangential_sigma):
        assert sig < 3e-6 and abs(got - true) < 4 * sig
    nominal = CameraInfo(scale_mm_per_px=0.0052)
    from spiralpos.calibration import calibrate_camera

    cam = calibrate_camera(frames, poses, default_pattern, nominal)
    assert cam.lens.tangential == fit.tangential and cam.distorted
    assert (cam.lens.k1, cam.lens.k2) == (0.0, 0.0)
    test_f, test_p = _views(tangential_twin, np.random.default_rng(32), 4)
    errs = []
    for frame, pose in zip(test_f, test_p):
        fix = locate(frame, default_pattern, cam)
        assert fix.ok, fix.reason
        ex, ey = fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm
        assert abs(ex) < 4 * fix.sigma_x_mm and abs(ey) < 4 * fix.sigma_y_mm
        assert fix.sigma_x_mm < 8e-6 and fix.sigma_y_mm < 8e-6
        errs.append(math.hypot(ex, ey))
    assert max(errs) < 1.5e-5
    flat = calibrate_camera(frames, poses, default_pattern, nominal, distortion=False)
    assert all(not locate(f, default_pattern, flat).ok for f in test_f)
    from spiralpos.calibration import lens as lens_calibration

    keystone_only = lens_calibration.calibrate_distortion(frames, default_pattern, fit_tangential=False)
    assert keystone_only.keystone_significant and keystone_only.tangential == (0.0, 0.0)


def test_a_radial_lens_with_tangential_terms_is_not_taken_for_a_decentred_one(twin, default_pattern):
    """k1 = 1e-3, k2 = -2e-4 with p1 = p2 = 5e-5: to first order a lens decentred by (-50, -52)
    px, which the tiles had found (and the polished fixes were then 12 / 9 nm off, at up to 8
    sigma); the k2 term tells them apart, and the fit now takes the centred lens with the
    terms.  A decentred lens without them keeps its centre (below)."""
    from spiralpos.twin import Twin

    lens = Twin(default_pattern, twin.screen, replace(twin.camera, k1=1e-3, k2=-2e-4, p1=5e-5, p2=5e-5), twin.sensor)
    fit = calibrate_distortion(_views(lens, np.random.default_rng(41), 8)[0], default_pattern)
    assert fit.success and fit.significant and fit.centre_px == (0.0, 0.0)
    assert abs(fit.k1 - 1e-3) < 4 * fit.sigma_k1 and abs(fit.k2 + 2e-4) < 4 * fit.sigma_k2
    for got, sig in zip(fit.tangential, fit.tangential_sigma):
        assert abs(got - 5e-5) < 4 * sig + 1e-6


def test_calibration_from_the_lattice_finds_the_lens(bent_twin, twin, default_pattern):
    """From 6 frames at unknown poses the lattice's tiles give k1 and k2 within 4 sigma, with
    sigmas below 2e-5; a lens without distortion is found to have none (not significant)."""
    fit = calibrate_distortion(_views(bent_twin, np.random.default_rng(11), 6)[0], default_pattern)
    assert fit.success, fit.message
    assert fit.sigma_k1 < 2e-5 and fit.sigma_k2 < 2e-5
    assert abs(fit.k1 - 1e-3) < 4 * fit.sigma_k1 and abs(fit.k2 + 2e-4) < 4 * fit.sigma_k2
    assert fit.significant and fit.corner_px == pytest.approx(0.66, abs=0.02)
    assert fit.residual_rms_px < 0.01
    assert fit.tangential == (0.0, 0.0)  # a radial lens has none (not significant)
    flat = calibrate_distortion(_views(twin, np.random.default_rng(12), 4)[0], default_pattern)
    assert flat.success and not flat.significant
    assert abs(flat.k1) < 4 * flat.sigma_k1


def test_calibration_says_when_it_can_not(default_pattern, twin, rng):
    """Too few frames with a lattice, or frames of two sizes: success False with the reason."""
    blank = np.full((480, 640), 120, np.uint8)
    fit = calibrate_distortion([blank, blank, blank], default_pattern)
    assert not fit.success and "2 needed" in fit.message
    one = twin.render(Pose(40.0, 25.0, 0.3, 0.0052), rng).image
    fit = calibrate_distortion([one, one[:, :1000]], default_pattern)
    assert not fit.success and "different sizes" in fit.message


def _synthetic_lattice(lat, shape_hw, k1, k2):
    """A pure lattice (the measured harmonics, flat amplitude) seen through the lens."""
    h, w = shape_hw
    u, v = np.meshgrid(np.arange(w) + 0.5 - w / 2, np.arange(h) + 0.5 - h / 2)
    du, dv = displacement_px(u, v, shape_hw, k1, k2)
    img = np.full(shape_hw, 100.0)
    for ax in (0, 1):
        ka = lat.k_rad_per_px[ax]
        for j, m in enumerate(lat.harmonics):
            img += lat.amplitude_dn[ax, j] * np.cos(m * (ka[0] * (u + du) + ka[1] * (v + dv)) + lat.phase_rad[ax, j])
    return img.astype(np.float32)


@pytest.mark.parametrize("seed", [3, 4])
def test_correction_replays_the_lattice_stage(twin, default_pattern, seed):
    """On a pure lattice with the frame's own lit weight, the measurement through a k1 = 1e-3
    lens moves kappa by ~350 ppm and the phases by up to 4 mrad (25 nm of the 3rd harmonic);
    corrected, what is left is below 0.5 ppm and 0.05 mrad (0.6 nm)."""
    rng = np.random.default_rng(seed)
    pose = Pose(rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), 0.0052)
    plane = extract_plane(twin.render(pose, rng).image, "auto")
    lat, e, pr = _lattice(plane, default_pattern)
    straight, bent = (
        measure_lattice(
            _synthetic_lattice(lat, plane.shape, k1, 0.0),
            period_range_px=pr,
            start=(lat.kappa_rad_per_px, lat.phi_rad),
            weight_small=(e.lit_weight, e.decimation),
        )
        for k1 in (0.0, 1e-3)
    )
    assert straight.success and bent.success
    assert abs(bent.kappa_rad_per_px / straight.kappa_rad_per_px - 1) > 2e-4  # the lens is seen
    fixed = correct_lattice(bent, e.lit_weight, e.decimation, plane.shape, 1e-3, 0.0)
    assert abs(fixed.kappa_rad_per_px / straight.kappa_rad_per_px - 1) < 5e-7
    assert abs(fixed.phi_rad - straight.phi_rad) < 5e-7
    d = np.angle(np.exp(1j * (fixed.phase_rad - straight.phase_rad)))
    assert np.max(np.abs(d)) < 5e-5
    # no lens, or a failed measurement: returned as it is
    assert correct_lattice(bent, e.lit_weight, e.decimation, plane.shape, 0.0, 0.0) is bent


def test_lattice_fixes_through_the_lens_are_honest(bent_twin, default_pattern, calibrated_camera, rng):
    """Lattice-only fixes through the lens: with its distortion in camera.json every fix is
    within 4 sigma and the scale within 2e-6 (without it the same frames were 40-110 nm off
    at 1.3 nm sigma and the scale 350 ppm off; now they are refused, see below)."""
    from spiralpos.locator.limits import DEFAULT_LIMITS

    limits = replace(
        DEFAULT_LIMITS,
        max_lattice_bend=math.inf,  # the straightness test off: what it prevents
        max_non_square_ppm=math.inf,  # ... and the squareness test, which a lens fails too
        max_keystone_ppm=math.inf,
    )  # ... and the keystone test (the halves' scales)
    cam = replace(calibrated_camera, lens=replace(calibrated_camera.lens, k1=1e-3, k2=-2e-4))
    off = []
    for frame, pose in zip(*_views(bent_twin, rng, 5)):
        fix = locate(frame, default_pattern, cam, limits=limits)
        assert fix.ok and fix.source == "lattice", fix.reason
        assert abs(fix.x_mm - pose.x_mm) < 4 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 4 * fix.sigma_y_mm
        assert abs(fix.scale_mm_per_px / pose.scale_mm_per_px - 1) < 2e-6
        plain = locate(frame, default_pattern, calibrated_camera, limits=limits)
        off.append(abs(plain.scale_mm_per_px / pose.scale_mm_per_px - 1))
    assert min(off) > 1e-4  # the uncorrected scale shows the lens


def test_the_lens_calibrations_error_goes_into_the_scale(bent_twin, default_pattern, calibrated_camera, rng):
    """The scale variance of a fix through a calibrated lens takes the calibration's (k1, k2)
    covariance through d ln(scale) / d(k1, k2) (about (0.37, 0.17) here: the replay's own
    ratio to within 5 %); the position's does not change."""
    from spiralpos.locator.lattice.lens import correct_lattice

    frame = bent_twin.render(Pose(33.0, 28.0, 2.1, 0.0052), rng).image
    sure = replace(calibrated_camera, lens=replace(calibrated_camera.lens, k1=1e-3, k2=-2e-4))
    cov = ((1e-10, -0.5e-10), (-0.5e-10, 1e-10))
    unsure = replace(sure, lens=replace(sure.lens, covariance=cov))
    a, b = locate(frame, default_pattern, sure), locate(frame, default_pattern, unsure)
    assert a.ok and b.ok and (a.x_mm, a.y_mm) == (b.x_mm, b.y_mm) and a.sigma_x_mm == b.sigma_x_mm
    added = (b.sigma_scale_mm_per_px**2 - a.sigma_scale_mm_per_px**2) / a.scale_mm_per_px**2
    g = np.array([0.37, 0.17])
    assert added == pytest.approx(g @ np.array(cov) @ g, rel=0.15)
    # the first-order gradient against the replay's own response to k1 and k2
    plane = extract_plane(frame, "auto")
    lat, e, pr = _lattice(plane, default_pattern)
    for i, lens in enumerate(((1e-3, 0.0), (0.0, 1e-3))):
        c = correct_lattice(lat, e.lit_weight, e.decimation, plane.shape, *lens)
        replay = 1.0 - c.kappa_rad_per_px / lat.kappa_rad_per_px
        assert c.lens_scale_gradient[i] * 1e-3 == pytest.approx(replay, rel=0.05)


def test_a_decentred_lens_centre_goes_into_the_scale():
    """A lens centre c off the frame's: the scale's variance has (2 k1 |c|^2 / R^2)^2 more (the
    tiles can not tell it from tangential terms, which leave the centre's scale alone)."""
    from types import SimpleNamespace

    from spiralpos.locator.uncertainty import lens_scale_variance

    lat = SimpleNamespace(lens_scale_gradient=(0.37, 0.17))
    cam = CameraInfo(lens=LensModel(k1=1e-3, centre_px=(80.0, -10.0)))
    r2 = 0.25 * (1024**2 + 1280**2)
    assert lens_scale_variance(lat, cam, (1024, 1280)) == pytest.approx((2e-3 * 6500.0 / r2) ** 2, rel=1e-12)
    assert lens_scale_variance(lat, cam) == 0.0  # (no frame: the calibration's covariance alone, zero here)
    assert lens_scale_variance(lat, replace(cam, lens=replace(cam.lens, centre_px=(0.0, 0.0))), (1024, 1280)) == 0.0
    # tangential terms with the radial term: the centre they stand for, c = -(p2, p1) R / k1
    r = math.sqrt(r2)
    tan = replace(cam, lens=replace(cam.lens, centre_px=(0.0, 0.0), tangential=(10.0 * 1e-3 / r, -80.0 * 1e-3 / r)))
    assert lens_scale_variance(lat, tan, (1024, 1280)) == pytest.approx((2e-3 * 6500.0 / r2) ** 2, rel=1e-9)
    assert lens_scale_variance(lat, replace(tan, lens=replace(tan.lens, k1=0.0)), (1024, 1280)) == 0.0


def test_tracking_through_the_lens(bent_twin, default_pattern, calibrated_camera, rng):
    """The tracking path (a prior) corrects the lattice as the cold one does."""
    cam = replace(calibrated_camera, lens=replace(calibrated_camera.lens, k1=1e-3, k2=-2e-4))
    pose = Pose(44.0, 21.0, -0.7, 0.0052)
    cold = locate(bent_twin.render(pose, rng).image, default_pattern, cam)
    moved = Pose(44.0 + 3e-3, 21.0 - 2e-3, -0.7, 0.0052)
    fix = locate(bent_twin.render(moved, rng).image, default_pattern, cam, prior=cold)
    assert fix.ok
    assert abs(fix.x_mm - moved.x_mm) < 4 * fix.sigma_x_mm and abs(fix.y_mm - moved.y_mm) < 4 * fix.sigma_y_mm


def test_tiles_see_the_lens(bent_twin, twin, default_pattern, rng):
    """Per tile the lattice departs from the frame's plane wave by the lens's displacement
    (after each frame's own affine part): the tiles of a straight lens scatter by < 0.01 px."""
    for tw, lens in ((twin, False), (bent_twin, True)):
        plane = extract_plane(tw.render(Pose(40.0, 25.0, 0.3, 0.0052), rng).image, "auto")
        lat, _, wgt = frame_lattice(plane, default_pattern, CameraInfo(scale_mm_per_px=0.0052))
        t = tile_phases(plane, wgt, lat)
        assert t["u"].size >= 30
        # take out each axis's affine part; what is left is the lens (or noise)
        rho2 = (t["u"] ** 2 + t["v"] ** 2) / (0.25 * (1280**2 + 1024**2))
        ddu, ddv = t["u"] * rho2 * (1e-3 - 2e-4 * rho2), t["v"] * rho2 * (1e-3 - 2e-4 * rho2)
        a = np.stack([np.ones_like(t["u"]), t["u"], t["v"]], axis=1)
        for ax in (0, 1):
            e_ax = lat.k_rad_per_px[ax] / lat.kappa_rad_per_px
            lens_ax = e_ax[0] * ddu + e_ax[1] * ddv
            y = t["disp"][:, ax] - (lens_ax if lens else 0.0)
            r = y - a @ np.linalg.lstsq(a, y, rcond=None)[0]
            assert np.sqrt(np.mean(r**2)) < 0.01


def test_polish_through_the_lens(bent_twin, default_pattern, calibrated_camera, calibrated_response, rng):
    """With the lens in camera.json the polish models it: fixes within 4 sigma, sigmas at the
    undistorted rig's (< 0.8 nm), scale within 1e-6, chi2 near 1."""
    cam = replace(
        calibrated_camera,
        screen_response=calibrated_response.response,
        lens=replace(calibrated_camera.lens, k1=1e-3, k2=-2e-4),
    )
    for frame, pose in zip(*_views(bent_twin, rng, 3)):
        fix = locate(frame, default_pattern, cam)
        assert fix.ok and fix.source == "model", fix.diagnostics.polish
        assert abs(fix.x_mm - pose.x_mm) < 4 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 4 * fix.sigma_y_mm
        assert fix.sigma_x_mm < 8e-7 and fix.sigma_y_mm < 8e-7
        assert abs(fix.scale_mm_per_px / pose.scale_mm_per_px - 1) < 1e-6
        assert fix.diagnostics.polish_chi2_reduced < 1.1


def test_polish_through_a_tangential_lens(
    tangential_twin, default_pattern, calibrated_camera, calibrated_response, rng
):
    """The image model through the decentring terms too: polished fixes within 4 sigma, chi2
    near 1 (without the terms in the model: chi2 well above); the terms' standard errors go
    into the polished covariance through the fix's own sensitivity to them."""
    from spiralpos.locator.frontend import select_plane
    from spiralpos.locator.polish import polish

    cam = replace(
        calibrated_camera,
        screen_response=calibrated_response.response,
        lens=replace(calibrated_camera.lens, tangential=(1e-4, -4e-5)),
    )
    unsure = replace(cam, lens=replace(cam.lens, tangential_sigma=(5e-7, 5e-7)))
    for frame, pose in zip(*_views(tangential_twin, rng, 2)):
        fix = locate(frame, default_pattern, cam)
        assert fix.ok and fix.source == "model", fix.diagnostics.polish
        assert abs(fix.x_mm - pose.x_mm) < 4 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 4 * fix.sigma_y_mm
        assert fix.sigma_x_mm < 2e-6 and fix.sigma_y_mm < 2e-6
        assert fix.diagnostics.polish_chi2_reduced < 1.1
        plane = select_plane(frame)  # the 8-bit plane, as locate polishes it (the ADC's rounding modelled)
        blind = polish(plane, default_pattern, cam.screen_response, fix.pose)
        assert blind.chi2_reduced > fix.diagnostics.polish_chi2_reduced + 0.1  # without the terms in the model
        # the same fix, the terms known to 5e-7: the same position, a larger sigma (an even
        # field's error moves the view's mean by ~650 px x dp: ~1.7 nm per 5e-7; 0.5-4 nm here)
        wider = locate(frame, default_pattern, unsure)
        assert (wider.x_mm, wider.y_mm) == (fix.x_mm, fix.y_mm)
        added = math.hypot(wider.sigma_x_mm, wider.sigma_y_mm) ** 2 - math.hypot(fix.sigma_x_mm, fix.sigma_y_mm) ** 2
        assert (5e-7) ** 2 < added < (4e-6) ** 2


def test_camera_json_keeps_the_lens(tmp_path):
    cov = ((4e-12, -3e-12), (-3e-12, 5e-12))
    cam = CameraInfo(
        scale_mm_per_px=0.0052, lens=LensModel(k1=1.25e-3, k2=-3e-4, covariance=cov, centre_px=(21.5, -3.25))
    )
    back = load_camera(cam.save(tmp_path / "camera.json"))
    assert (back.lens.k1, back.lens.k2) == (1.25e-3, -3e-4) and back.distorted
    assert back.lens.covariance == cov and back.lens.centre_px == (21.5, -3.25)
    assert back.lens_terms == (1.25e-3, -3e-4, 21.5, -3.25, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # the tangential terms, and a lens of those alone
    tan = load_camera(
        replace(cam, lens=replace(cam.lens, tangential=(1e-4, -2.5e-5), tangential_sigma=(1e-6, 2e-6))).save(
            tmp_path / "tan.json"
        )
    )
    assert tan.lens.tangential == (1e-4, -2.5e-5) and tan.lens.tangential_sigma == (1e-6, 2e-6)
    assert tan.lens_terms[8:] == (1e-4, -2.5e-5)
    assert CameraInfo(lens=LensModel(tangential=(1e-4, 0.0))).distorted
    with pytest.raises(ConfigError, match=r"lens.tangential"):
        CameraInfo(lens=LensModel(tangential=(0.1, 0.0)))
    # a camera.json from before the lens was modelled: no distortion
    d = cam.to_dict()
    d["camera"]["lens"] = {}
    old = CameraInfo.from_dict(d)
    assert (old.lens.k1, old.lens.k2) == (0.0, 0.0) and not old.distorted


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True).filter(lambda v: not (abs(v) <= 0.5)),
        st.text(max_size=3),
        st.booleans(),
        st.none(),
    )
)
def test_bad_coefficients_are_one_clear_error(bad):
    with pytest.raises(ConfigError) as exc:
        CameraInfo(lens=LensModel(k1=bad))
    assert "lens.k1" in str(exc.value)
    with pytest.raises(ConfigError):
        CameraInfo(lens=LensModel(k2=bad))


@pytest.mark.parametrize(
    "bad",
    [
        ((1.0, 0.0), (0.0,)),
        ((-1e-10, 0.0), (0.0, 1e-10)),
        ((1e-10, 1e-11), (0.0, 1e-10)),
        ((math.nan, 0.0), (0.0, 0.0)),
        "big",
        3.0,
    ],
)
def test_bad_lens_covariance_is_one_clear_error(bad):
    with pytest.raises(ConfigError) as exc:
        CameraInfo(lens=LensModel(covariance=bad))
    assert "lens.covariance" in str(exc.value)


def test_significance_of_a_fit():
    cov = np.array([[1e-10, -0.9e-10], [-0.9e-10, 1e-10]])
    assert not significant((2e-5, -1.8e-5), cov)  # along the correlation: chance
    assert significant((1e-4, 0.0), cov)
    assert significant((4e-5, 0.0), np.array([[1e-10, 0.0], [0.0, 0.0]]))  # k1 alone, 4 sigma
    assert not significant((1e-5, 0.0), np.full((2, 2), np.nan))


def test_calibrate_camera_refines_the_lens_on_known_poses(bent_twin, default_pattern):
    """With the screen response, the pixels at known poses refine the lens the lattice's tiles
    found (their scale is known, where the tiles leave each frame its own): from every 6th
    pixel of 3 frames k1 within 5e-6 and k2 within 8e-6, and the polish's scale within 1e-6."""
    from spiralpos.calibration import calibrate_camera

    rng = np.random.default_rng(77)
    frames, poses = [], []
    for _ in range(3):
        pose = Pose(rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), 0.0052)
        frames.append(bent_twin.render(pose, rng).image)
        poses.append(pose)
    cam = calibrate_camera(
        frames, poses, default_pattern, CameraInfo(scale_mm_per_px=0.0052), screen_response=True, response_step=6
    )
    assert abs(cam.lens.k1 - 1e-3) < 5e-6 and abs(cam.lens.k2 + 2e-4) < 8e-6
    frames, poses = _views(bent_twin, rng, 1)
    frame, pose = frames[0], poses[0]
    fix = locate(frame, default_pattern, cam)
    assert fix.ok and fix.source == "model"
    assert abs(fix.scale_mm_per_px / pose.scale_mm_per_px - 1) < 1e-6
    with pytest.raises(SpiralposError):
        calibrate_camera(frames[:1], poses[:1], default_pattern)


@pytest.fixture(scope="module")
def decentred_twin(twin):
    """The k1 = 1e-3, k2 = -2e-4 lens with its centre 25 px right of and 15 px above the frame's."""
    from spiralpos.twin import Twin

    cam = replace(twin.camera, k1=1e-3, k2=-2e-4, distortion_centre_u_px=25.0, distortion_centre_v_px=-15.0)
    return Twin(twin.pattern, twin.screen, cam, twin.sensor)


def test_a_decentred_lens_is_found_and_seen_through(decentred_twin, default_pattern, calibrated_camera):
    """The tiles find the centre of a decentred lens (within 4 sigma, sigma < 1.5 px); with it in
    camera.json the lattice fixes are within 4 sigma, with the centre left out they are tens
    of nm off (k1, k2 the same) or, since the keystone test, refused."""
    fit = calibrate_distortion(_views(decentred_twin, np.random.default_rng(21), 6)[0], default_pattern)
    assert fit.success and fit.significant
    for got, true, sig in zip(fit.centre_px, (25.0, -15.0), fit.sigma_centre_px):
        assert sig < 1.5 and abs(got - true) < 4 * sig + 0.5
    assert fit.tangential == (0.0, 0.0)  # the centre explains the decentred field
    # a centred lens's centre is not kept (it would be noise: 0.3-0.5 px, ~1 nm of error)
    centred = calibrate_distortion(
        _views(
            decentred_twin.__class__(
                default_pattern,
                decentred_twin.screen,
                replace(decentred_twin.camera, distortion_centre_u_px=0.0, distortion_centre_v_px=0.0),
                decentred_twin.sensor,
            ),
            np.random.default_rng(23),
            4,
        )[0],
        default_pattern,
    )
    assert centred.significant and centred.centre_px == (0.0, 0.0)
    cam = replace(calibrated_camera, lens=replace(calibrated_camera.lens, k1=1e-3, k2=-2e-4, centre_px=(25.0, -15.0)))
    centred = replace(cam, lens=replace(cam.lens, centre_px=(0.0, 0.0)))
    worst = 0.0
    for frame, pose in zip(*_views(decentred_twin, np.random.default_rng(22), 3)):
        fix = locate(frame, default_pattern, cam)
        assert fix.ok, fix.reason
        assert abs(fix.x_mm - pose.x_mm) < 4 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 4 * fix.sigma_y_mm
        off = locate(frame, default_pattern, centred)
        # the centre matters: left out, a fix is refused (the keystone test sees the
        # decentred field's scale change across the frame) or far off
        z = (
            max(abs(off.x_mm - pose.x_mm) / off.sigma_x_mm, abs(off.y_mm - pose.y_mm) / off.sigma_y_mm)
            if off.ok
            else math.inf
        )
        worst = max(worst, z)
        assert z > 5, off


def test_an_unmodelled_lens_is_refused_not_believed(bent_twin, default_pattern, calibrated_camera, rng):
    """Without the lens in camera.json, a view through k1 = 1e-3, k2 = -2e-4 is bent (its
    lattice ~230 ppm coarser in the centre than over the frame; straight views: a few ppm):
    no_fix with the reason, where the fixes were 10-110 nm off at 1.3 nm sigma."""
    for frame, _ in zip(*_views(bent_twin, rng, 3)):
        fix = locate(frame, default_pattern, calibrated_camera)
        assert not fix.ok and "lens distortion not in camera.json" in fix.reason and "--calibrate" in fix.reason
        assert fix.diagnostics.lattice_bend_ppm < -150


def test_straight_views_are_straight(twin, bent_twin, default_pattern, calibrated_camera, rng):
    """Straight views bend by a few ppm at most; with the lens in camera.json the test is not
    made (the lattice is corrected instead)."""
    for frame, _ in zip(*_views(twin, rng, 3)):
        fix = locate(frame, default_pattern, calibrated_camera)
        assert fix.ok and abs(fix.diagnostics.lattice_bend_ppm) < 5
    cam = replace(calibrated_camera, lens=replace(calibrated_camera.lens, k1=1e-3, k2=-2e-4))
    fix = locate(_views(bent_twin, rng, 1)[0][0], default_pattern, cam)
    assert fix.ok and math.isnan(fix.diagnostics.lattice_bend_ppm)


def test_the_centres_uncertainty_goes_into_the_position():
    """camera.json's centre sigma adds (1.8 nm x |k1| / 1e-3 x sigma_c)^2 to each axis."""
    from spiralpos.locator.uncertainty import centre_variance_mm2

    cam = CameraInfo(lens=LensModel(k1=2e-3, centre_px=(25.0, -15.0), centre_sigma_px=0.5))
    assert centre_variance_mm2(cam) == pytest.approx((1.8e-6 * 2 * 0.5) ** 2)
    assert centre_variance_mm2(replace(cam, lens=replace(cam.lens, k1=0.0))) == 0.0
    with pytest.raises(ConfigError):
        CameraInfo(lens=LensModel(centre_sigma_px=-1.0))
