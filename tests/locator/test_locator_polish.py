"""The image-model polish: its model against the twin, its fit, its calibration, its integrity."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from spiralpos.calibration.screen_response import calibrate_screen_response
from spiralpos.errors import ConfigError
from spiralpos.locator import CameraInfo, load_camera, locate
from spiralpos.locator.models.screen_response import ScreenResponse, linear_light, model_field
from spiralpos.locator.polish import polish
from spiralpos.pose import Pose

from locator_views import random_views as _random_views


def _exact(twin) -> ScreenResponse:
    """The twin's own parameters in the polish's terms (the pixel box folded into the blur)."""
    scr, sen, cam = twin.screen, twin.sensor, twin.camera
    w = sen.primary_weights(0)
    stripes = tuple(((lo + hi) / 2, hi - lo, scr.opening_weight(c, w)) for lo, hi, c in scr.x_openings())
    lo_y, hi_y = scr.y_opening()
    k = sen.gain
    return ScreenResponse(
        stripes_pitch=stripes,
        y_opening_pitch=((lo_y + hi_y) / 2, hi_y - lo_y),
        vignetting_rho2=cam.vignetting,
        blur_sigma_px=math.sqrt(cam.blur_sigma_px**2 + 1 / 12),
        black_level=scr.black_level,
        gamma=scr.effective_gamma(twin.pattern),
        noise_gain_dn=k,
        noise_floor_dn2=k * k * sen.read_noise_e**2,
        brightness_dn=k * sen.quantum_efficiency * sen.exposure_photons_per_px,
        offset_dn=sen.dark_offset_dn,
        saturation_dn=float(sen.max_dn),
    )


def test_model_is_the_twins_noise_free_frame(twin, default_pattern):
    """The separable blurred-aperture model reproduces the twin's rendering (which also has the
    pixel box's next cumulant term) to 1e-3 of the white level at every 7th pixel."""
    pose = Pose(41.3, 17.9, 0.77, 0.00507)
    r = _exact(twin)
    clean = twin.expected(pose)
    light = linear_light(default_pattern.framebuffer, r.black_level, r.gamma)
    f = model_field(r, light, default_pattern.screen.pitch_mm, clean.shape, pose, 7)
    model = r.offset_dn + r.brightness_dn * f
    sampled = clean[3::7, 3::7]
    assert model.shape == sampled.shape
    assert np.max(np.abs(model - sampled)) < 1e-3 * r.brightness_dn


@pytest.mark.parametrize(
    "pose", [Pose(30.1, 20.2, 0.3, 0.0052), Pose(62.7, 35.5, -2.4, 0.00561), Pose(15.2, 9.8, 1.57, 0.00473)]
)
def test_polish_of_a_noise_free_frame_is_unbiased(twin, default_pattern, pose):
    """From a start 3 nm and 1 urad off, the fit of the exact model lands on the truth to 0.05 nm."""
    clean = twin.expected(pose).astype(np.float32)
    start = Pose(pose.x_mm + 3e-6, pose.y_mm - 2e-6, pose.theta_rad + 1e-6, pose.scale_mm_per_px * (1 + 1e-6))
    res = polish(clean, default_pattern, replace(_exact(twin), saturation_dn=1e9), start)
    assert res.success, res.message
    assert abs(res.pose.x_mm - pose.x_mm) < 0.05e-6 and abs(res.pose.y_mm - pose.y_mm) < 0.05e-6
    assert abs(res.pose.theta_rad - pose.theta_rad) < 2e-8
    assert abs(res.pose.scale_mm_per_px / pose.scale_mm_per_px - 1) < 2e-8
    assert res.chi2_reduced < 1e-2  # noise-free: the weights' noise never shows up


@pytest.fixture(scope="module")
def vignetted_twin(twin):
    """The paper rig with a lens that loses 10 % of its light in the corners."""
    from spiralpos.twin import Twin

    return Twin(twin.pattern, twin.screen, replace(twin.camera, vignetting=0.1), twin.sensor)


def test_vignetting_in_the_model_keeps_the_polish_unbiased(vignetted_twin, default_pattern):
    """A noise-free frame through a vignetting lens: the exact model with its vignetting lands
    on the truth to 0.05 nm; without it the fit is off by more than the model's curvature."""
    pose = Pose(44.4, 22.2, 2.1, 0.00533)
    clean = vignetted_twin.expected(pose).astype(np.float32)
    start = Pose(pose.x_mm + 3e-6, pose.y_mm - 2e-6, pose.theta_rad + 1e-6, pose.scale_mm_per_px * (1 + 1e-6))
    exact = replace(_exact(vignetted_twin), saturation_dn=1e9)
    assert exact.vignetting_rho2 == 0.1
    res = polish(clean, default_pattern, exact, start)
    assert res.success, res.message
    assert abs(res.pose.x_mm - pose.x_mm) < 0.05e-6 and abs(res.pose.y_mm - pose.y_mm) < 0.05e-6
    assert res.chi2_reduced < 1e-2
    flat = polish(clean, default_pattern, replace(exact, vignetting_rho2=0.0), start)
    assert not flat.success or flat.chi2_reduced > 100 * res.chi2_reduced


def test_calibration_fits_the_vignetting(vignetted_twin, default_pattern):
    """The calibration finds the lens's 10 % (to 0.005) and its reduced chi2 is that of a
    model that describes the frames."""
    rng = np.random.default_rng(777)
    frames, poses = _random_views(vignetted_twin, rng, 3)
    cal = calibrate_screen_response(frames, poses, default_pattern, step=6)
    assert cal.success, cal.message
    r = cal.response
    assert abs(r.vignetting_rho2 - 0.1) < 5e-3 and abs(r.vignetting_rho4) < 1e-2
    assert 0.9 < cal.chi2_reduced < 1.1
    assert "vignetting_rho2" in cal.sigma and cal.sigma["vignetting_rho2"] < 2e-3
    # and the frames are then polished as through a lens without it
    pose = Pose(33.3, 25.5, -0.4, 0.0051)
    res = polish(
        vignetted_twin.render(pose, rng).image,
        default_pattern,
        r,
        Pose(pose.x_mm + 2e-6, pose.y_mm + 1e-6, pose.theta_rad, pose.scale_mm_per_px),
    )
    assert res.success and res.chi2_reduced < 1.1, res.message
    sx, sy = np.sqrt(np.diag(res.covariance)[:2])
    assert abs(res.pose.x_mm - pose.x_mm) < 5 * sx + 1e-6 and abs(res.pose.y_mm - pose.y_mm) < 5 * sy + 1e-6
    assert sx < 1e-6 and sy < 1e-6


def test_polish_converges_from_microns_off(twin, default_pattern, rng):
    """An uncalibrated lattice fix is ~9 um off: a few passes bring it in."""
    pose = Pose(48.0, 27.0, -1.1, 0.0053)
    frame = twin.render(pose, rng).image
    res = polish(
        frame,
        default_pattern,
        _exact(twin),
        Pose(pose.x_mm + 8.8e-3, pose.y_mm - 1e-3, pose.theta_rad + 2e-6, pose.scale_mm_per_px),
    )
    assert res.success, res.message
    assert res.passes >= 2
    sx, sy = math.sqrt(res.covariance[0, 0]), math.sqrt(res.covariance[1, 1])
    assert abs(res.pose.x_mm - pose.x_mm) < 5 * sx and abs(res.pose.y_mm - pose.y_mm) < 5 * sy
    assert sx < 1.2e-6 and sy < 1.0e-6  # the CRLB here is ~0.6 / 0.4 nm
    assert 0.8 < res.chi2_reduced < 1.2  # the weights are the sensor's noise


def test_calibration_recovers_the_twins_response(twin, calibrated_response):
    cal = calibrated_response
    assert cal.success, cal.message
    r, ex = cal.response, _exact(twin)
    for (c, w, a), (c0, w0, a0) in zip(r.stripes_pitch, ex.stripes_pitch):
        assert abs(w - w0) < 2e-3 and abs(a - a0) < 3e-3
        assert abs(c - c0) < 1e-4  # 8 nm: the whole-frame step pins the common position
    assert (
        abs(r.y_opening_pitch[0] - ex.y_opening_pitch[0]) < 1e-4
        and abs(r.y_opening_pitch[1] - ex.y_opening_pitch[1]) < 2e-3
    )
    assert abs(r.blur_sigma_px - ex.blur_sigma_px) < 0.01
    assert abs(r.gamma - ex.gamma) < 0.02
    # the dark lines: with the ADC's rounding modelled and the weights held fixed within each
    # fit, the black level and the read noise come out right (both were 70 % off without)
    assert abs(r.black_level - ex.black_level) < 3e-4
    assert abs(r.noise_floor_dn2 / ex.noise_floor_dn2 - 1) < 0.3
    assert abs(r.noise_gain_dn / ex.noise_gain_dn - 1) < 0.05
    assert 0.9 < cal.chi2_reduced < 1.1
    assert abs(r.vignetting_rho2) < 3e-3 and abs(r.vignetting_rho4) < 5e-3  # this lens has none


def test_locate_polishes_to_the_nanometre(twin, default_pattern, calibrated_camera, calibrated_response, rng):
    cam = replace(calibrated_camera, screen_response=calibrated_response.response)
    pose = Pose(33.3, 22.2, 2.2, 0.00511)
    frame = twin.render(pose, rng).image
    fix = locate(frame, default_pattern, cam)
    assert fix.ok, fix.reason
    assert fix.source == "model", fix.diagnostics.polish
    assert "polish" in dict(fix.diagnostics.timings_ms)
    assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm
    assert fix.sigma_x_mm < 1.5e-6 and fix.sigma_y_mm < 1.0e-6
    # tracking from that fix polishes too
    tr = locate(frame, default_pattern, cam, prior=fix)
    assert tr.ok and tr.source == "model", tr.diagnostics.polish
    assert abs(tr.x_mm - fix.x_mm) < 0.1e-6
    # a colour frame is not polished (the model is of a mono sensor) and says so
    bgr = np.stack([frame, frame, frame], axis=2)
    fc = locate(bgr, default_pattern, cam)
    assert fc.ok and fc.source == "lattice" and "colour" in fc.diagnostics.polish


def test_a_wrong_response_is_refused_not_believed(twin, default_pattern, calibrated_camera, rng):
    """Stripe weights swapped (another sensor's response): the polish fails (its chi2, or it
    does not converge) and the lattice fix is kept, or it moves the position away from the
    lattice fix (no fix then: one of the two is wrong); never a polished fix."""
    ex = _exact(twin)
    (c0, w0, a0), mid, (c2, w2, a2) = ex.stripes_pitch
    wrong = replace(ex, stripes_pitch=((c0, w0, a2), mid, (c2, w2, a0)))
    cam = replace(calibrated_camera, screen_response=wrong)
    pose = Pose(52.2, 14.4, 0.4, 0.0052)
    fix = locate(twin.render(pose, rng).image, default_pattern, cam)
    assert fix.diagnostics.polish.startswith("not polished"), fix.diagnostics.polish
    if fix.ok:
        assert fix.source == "lattice"  # the polish failed (chi2, or no convergence)
        assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm
    else:
        assert "disagree" in fix.reason and "camera.json" in fix.reason


def test_a_distorting_lens_gives_no_confident_wrong_fix(twin, default_pattern, calibrated_camera, calibrated_response):
    """Radial distortion k1 = 1e-3 (0.8 px in the corners) is in neither model: the lattice fix
    alone is then wrong by up to 100 nm at 100 sigma.  With the polish, every fix is either
    within 5 sigma or no fix."""
    from spiralpos.twin import Twin

    bent = Twin(default_pattern, twin.screen, replace(twin.camera, k1=1e-3), twin.sensor)
    cam = replace(calibrated_camera, screen_response=calibrated_response.response)
    refused = 0
    for frame, pose in zip(*_random_views(bent, np.random.default_rng(5), 4)):
        fix = locate(frame, default_pattern, cam)
        if fix.ok:
            assert abs(fix.x_mm - pose.x_mm) < 5 * fix.sigma_x_mm and abs(fix.y_mm - pose.y_mm) < 5 * fix.sigma_y_mm
        else:
            refused += 1
            assert fix.reason
    assert refused >= 1  # the disagreement is seen, not averaged away


def test_polish_declines_frames_without_the_pattern(default_pattern, rng):
    r = ScreenResponse()
    start = Pose(40.0, 20.0, 0.0, 0.0052)
    for frame in (np.zeros((256, 320), np.uint8), np.full((256, 320), 255, np.uint8)):
        res = polish(frame, default_pattern, r, start)
        assert not res.success and res.message
    noise = rng.integers(0, 256, (256, 320), dtype=np.uint8)
    res = polish(noise, default_pattern, r, start)
    assert not res.success, res.message  # pure noise is no screen: chi2 far above 3 or no convergence


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    h=st.integers(1, 80),
    w=st.integers(1, 80),
    fill=st.integers(0, 255),
    x=st.floats(-10, 100),
    y=st.floats(-10, 60),
    th=st.floats(-4, 4),
    s=st.floats(1e-4, 0.05),
)
def test_polish_never_raises_on_odd_input(default_pattern, h, w, fill, x, y, th, s):
    res = polish(np.full((h, w), fill, np.uint8), default_pattern, ScreenResponse(), Pose(x, y, th, s))
    assert isinstance(res.success, bool) and isinstance(res.message, str)
    if not res.success:
        assert res.message


@pytest.mark.parametrize(
    "bad",
    [
        dict(blur_sigma_px=0.0),
        dict(gamma=math.nan),
        dict(stripes_pitch=((0.5, 0.0, 1.0),)),
        dict(stripes_pitch="abc"),
        dict(y_opening_pitch=(0.5,)),
        dict(noise_floor_dn2=-0.1),
        dict(saturation_dn=-1.0),
        dict(black_level=0.9),
        dict(vignetting_rho2=1.5),
        dict(vignetting_rho4=math.inf),
    ],
)
def test_screen_response_rejects_bad_values(bad):
    with pytest.raises(ConfigError):
        ScreenResponse(**bad)


def test_camera_json_keeps_the_response(tmp_path, calibrated_response):
    cam = CameraInfo(scale_mm_per_px=0.0052, screen_response=calibrated_response.response)
    back = load_camera(cam.save(tmp_path / "camera.json"))
    assert back.screen_response == cam.screen_response
    assert load_camera(CameraInfo().save(tmp_path / "plain.json")).screen_response is None


@pytest.mark.parametrize(
    "args",
    [
        dict(plane=np.zeros((4, 4, 3), np.uint8)),
        dict(plane=np.zeros((8, 8), bool)),
        dict(response="abc"),
        dict(start=(1.0, 2.0, 0.0, 0.0052)),
        dict(start=None),
        dict(max_passes=0),
    ],
)
def test_polish_rejects_wrong_arguments_with_one_clear_error(default_pattern, args):
    kw = dict(plane=np.zeros((64, 64), np.uint8), response=ScreenResponse(), start=Pose(40.0, 20.0, 0.0, 0.0052))
    kw.update(args)
    plane, response, start = kw.pop("plane"), kw.pop("response"), kw.pop("start")
    with pytest.raises(ConfigError):
        polish(plane, default_pattern, response, start, **kw)


def test_clipped_pixels_are_left_out_by_the_model(twin, default_pattern, rng):
    """An exposure that clips the brightest stripes at 255: the polish leaves out every pixel
    whose model is within 4 sigma of the clip (not only the clipped values, which would bias
    the kept ones low) and stays on the truth."""
    from spiralpos.twin import SensorModel, Twin

    hot = Twin(default_pattern, twin.screen, twin.camera, SensorModel(exposure_photons_per_px=22000.0))
    pose = Pose(37.7, 24.4, -0.9, 0.00515)
    frame = hot.render(pose, rng).image
    assert (frame == 255).mean() > 0.01
    r = replace(_exact(hot), saturation_dn=255.0)
    res = polish(frame, default_pattern, r, Pose(pose.x_mm + 2e-6, pose.y_mm, pose.theta_rad, pose.scale_mm_per_px))
    assert res.success, res.message
    assert res.pixels < frame.size * (1 - (frame == 255).mean())  # more left out than the clipped ones
    assert 0.8 < res.chi2_reduced < 1.2
    sx, sy = math.sqrt(res.covariance[0, 0]), math.sqrt(res.covariance[1, 1])
    assert abs(res.pose.x_mm - pose.x_mm) < 5 * sx and abs(res.pose.y_mm - pose.y_mm) < 5 * sy


def test_calibration_takes_the_adc_full_scale_as_the_clip_level(default_pattern):
    """uint16 frames of a 12-bit camera clip at 4095; the calibration's default says so (the
    frames here are not the screen, so the fit itself fails, with its reason)."""
    frames = [np.full((64, 64), 4000, np.uint16), np.full((64, 64), 4095, np.uint16)]
    poses = [Pose(40.0, 20.0, 0.0, 0.0052)] * 2
    cal = calibrate_screen_response(frames, poses, default_pattern, step=8)
    assert cal.response.saturation_dn == 4095.0
    assert not cal.success and cal.message
