"""Model details: colour mosaic, distortion, vignetting, backlight, defocus, frame.json."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from spiralpos.errors import ConfigError
from spiralpos.pose import Pose
from spiralpos.twin import CameraModel, ScreenModel, SensorModel, Twin, load_frame_json

P = 25.4 / 326.0
UNIFORM = ScreenModel(layout="square", fill_x=1.0, fill_y=1.0, black_level=0.0)


@pytest.mark.parametrize("layout", ["bayer-rggb", "bayer-bggr", "bayer-grbg", "bayer-gbrg"])
def test_bayer_channels_land_in_the_right_bgr_plane(white_pattern, rng, layout):
    for ch, bgr in ((0, 2), (1, 1), (2, 0)):  # sensor R, G, B -> OpenCV planes 2, 1, 0
        m = [[0.01] * 3 for _ in range(3)]
        m[ch] = [0.3, 0.3, 0.3]
        sen = SensorModel(colour=layout, colour_matrix=tuple(map(tuple, m)))
        twin = Twin(white_pattern, screen=UNIFORM, camera=CameraModel(width_px=32, height_px=32), sensor=sen)
        r = twin.render(Pose(10.0, 8.0, 0.1), rng)
        assert r.image.shape == (32, 32, 3) and r.raw.shape == (32, 32)
        means = r.image[4:-4, 4:-4].reshape(-1, 3).mean(axis=0)
        assert means[bgr] > 10 * np.delete(means, bgr).max()


def test_green_plane_sees_the_centred_stripe(white_pattern):
    # with an ideal colour sensor, green pixels see only the middle stripe of each pixel
    ident = ((1.0, 1e-9, 1e-9), (1e-9, 1.0, 1e-9), (1e-9, 1e-9, 1.0))
    cam = CameraModel(width_px=150, height_px=40, blur_sigma_px=0.8)
    twin = Twin(white_pattern, camera=cam, sensor=SensorModel(colour="bayer-rggb", colour_matrix=ident))
    x0 = 150 * P  # a pixel boundary at the frame centre: u = 75
    clean = twin.expected(Pose(x0, 100.5 * P, 0.0, P / 15))  # 15 camera px per LCD pixel
    green_row = clean[0, 1::2]  # row 0 of RGGB: R G R G ... -> greens at odd columns
    cols = np.arange(1, 150, 2)
    phase = ((cols + 0.5 - 75) / 15.0) % 1.0  # position inside the LCD pixel, 0 .. 1
    mid = green_row[(phase > 0.42) & (phase < 0.58)].mean()
    side = green_row[(phase < 0.2) | (phase > 0.8)].mean()
    assert mid > 50 and side < 0.05 * mid


def _edge_u(edge_pattern, camera) -> float:
    """Where the edge 57.7 px right of the frame centre crosses the centre row, px (its half
    level, interpolated), as the twin renders it through ``camera``."""
    row = Twin(edge_pattern, screen=UNIFORM, camera=camera).photons(Pose(150 * P - 0.3, 100 * P, 0.0, 0.0052))[20]
    half = 0.5 * (row[:10].mean() + row[-10:].mean())
    k = int(np.argmax(row < half))
    return k - 1 + (row[k - 1] - half) / (row[k - 1] - row[k]) + 0.5


def test_radial_distortion_moves_an_edge_as_the_model_says(edge_pattern):
    cam0 = CameraModel(width_px=200, height_px=40, pixel_integration="gauss-legendre", samples_per_px=3)
    cam1 = CameraModel(
        width_px=200, height_px=40, pixel_integration="gauss-legendre", samples_per_px=3, k1=0.05, k2=-0.02
    )
    u0, u1 = _edge_u(edge_pattern, cam0), _edge_u(edge_pattern, cam1)
    assert u0 == pytest.approx(100 + 0.3 / 0.0052, abs=0.01)
    # the sensor point at offset d sees the ideal point d (1 + k1 rho^2 + k2 rho^4)
    d_ideal = 0.3 / 0.0052
    rr = np.linspace(0, 100, 200001)
    dv = 0.5
    fac = cam1.distortion_factor(rr, dv)
    d = rr[np.argmin(np.abs(rr * fac - d_ideal))]
    assert u1 == pytest.approx(100 + d, abs=0.02)
    assert abs(u1 - u0) > 0.1


def test_tangential_distortion_moves_an_edge_as_brown_conrady_says(edge_pattern):
    """p2 moves what a sensor point sees along u by R p2 (rho^2 + 2 x^2) (x = du / R): an edge
    57.7 px right of the centre and on the centre row moves by 3 p2 du^2 / R."""
    kw = dict(width_px=200, height_px=40, pixel_integration="gauss-legendre", samples_per_px=3)
    cam0, cam1 = CameraModel(**kw), CameraModel(**kw, p2=0.01)
    u0, u1 = _edge_u(edge_pattern, cam0), _edge_u(edge_pattern, cam1)
    d_ideal = 0.3 / 0.0052
    rr = np.linspace(0, 100, 200001)
    iu, _ = cam1.ideal_offsets(rr, 0.5)
    d = rr[np.argmin(np.abs(iu - d_ideal))]
    r_half = cam1.half_diagonal_px
    assert d + 0.01 * (3 * d * d + 0.25) / r_half == pytest.approx(d_ideal, abs=1e-3)  # at dv = 0.5
    assert u1 == pytest.approx(100 + d, abs=0.02)
    assert u1 - u0 < -0.5
    # p1: the v offset of a point on the u axis is R p1 x^2 (rho^2 + 2 y^2 at y = 0)
    _, iv = CameraModel(**kw, p1=0.01).ideal_offsets(np.array([40.0]), np.array([0.0]))
    assert iv[0] == pytest.approx(0.01 * 40.0**2 / r_half, rel=1e-12)
    # in the twin's dict only when set; bad values refused
    assert "p1" not in cam0.to_dict() and cam1.to_dict()["p2"] == 0.01 and CameraModel(**cam1.to_dict()) == cam1
    with pytest.raises(ConfigError, match="p1"):
        CameraModel(p1=0.2)


def test_vignetting_follows_its_law(white_pattern):
    cam = CameraModel(width_px=64, height_px=48, vignetting=0.3)
    twin = Twin(white_pattern, screen=UNIFORM, camera=cam)
    ph = twin.photons(Pose(150 * P, 100 * P, 0.2))
    du = np.arange(64) + 0.5 - 32
    dv = np.arange(48) + 0.5 - 24
    rho2 = (du[None, :] ** 2 + dv[:, None] ** 2) / (0.5 * np.hypot(64, 48)) ** 2
    flat = twin.sensor.exposure_photons_per_px * np.mean(twin.sensor.mono_weights)
    np.testing.assert_allclose(ph, flat * (1 - 0.3 * rho2), rtol=1e-9)


def test_backlight_non_uniformity(white_pattern):
    scr = ScreenModel(backlight_falloff=0.2, backlight_gradient_x=0.1)
    light = scr.linear_light(white_pattern)
    h, w = light.shape
    assert light[h // 2, w // 2] == pytest.approx(1.0, abs=1e-3)
    assert light[0, 0] == pytest.approx(1 - 0.2 - 0.1, abs=0.01)
    assert light[0, -1] == pytest.approx(1 - 0.2 + 0.1, abs=0.01)


def test_defocus_keeps_flat_areas_and_widens_edges(white_pattern, edge_pattern):
    sharp = CameraModel(width_px=80, height_px=40)
    blurry = CameraModel(width_px=80, height_px=40, defocus_radius_px=4.0)
    pose = Pose(150 * P, 100 * P, 0.0)
    a = Twin(white_pattern, screen=UNIFORM, camera=sharp).photons(pose)
    b = Twin(white_pattern, screen=UNIFORM, camera=blurry).photons(pose)
    np.testing.assert_allclose(b, a, rtol=1e-12)
    ea = Twin(edge_pattern, screen=UNIFORM, camera=sharp).photons(pose)[20]
    eb = Twin(edge_pattern, screen=UNIFORM, camera=blurry).photons(pose)[20]
    hi = ea.max()

    def width(row):
        return np.sum((row > 0.1 * hi) & (row < 0.9 * hi))

    assert width(eb) >= width(ea) + 2
    # the edge stays where it is (symmetric PSF): same 50 % crossing
    assert np.argmax(ea < hi / 2) == np.argmax(eb < hi / 2)


def test_frame_json_round_trip(default_pattern, rng, tmp_path):
    twin = Twin(
        default_pattern,
        camera=CameraModel(width_px=64, height_px=48, k1=0.01, vignetting=0.1),
        screen=ScreenModel(backlight_falloff=0.05),
        sensor=SensorModel(colour="bayer-grbg", bit_depth=12),
    )
    r = twin.render(Pose(30.1, 20.2, 0.3, 0.00521), rng)
    js = r.save(tmp_path / "frame.png", extra={"seed": 7})
    pose, d = load_frame_json(js)
    assert pose == r.pose and d["seed"] == 7 and d["image"]["layout"] == "BGR"
    again = Twin.from_dict(json.loads(js.read_text()), default_pattern)
    assert again.camera == twin.camera and again.sensor == twin.sensor and again.screen == twin.screen
    np.testing.assert_array_equal(again.expected(pose), r.clean)
    import cv2

    img = cv2.imread(str(tmp_path / "frame.png"), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and np.array_equal(img, r.image)


def test_bgr_stripe_order_mirrors_the_primaries(white_pattern):
    # with R and B weights swapped, a BGR panel looks like an RGB panel
    cam = CameraModel(width_px=60, height_px=40)
    pose = Pose(150 * P, 100 * P, 0.2)
    a = Twin(white_pattern, camera=cam, sensor=SensorModel(mono_weights=(0.9, 1.0, 0.7))).photons(pose)
    b = Twin(
        white_pattern,
        camera=cam,
        screen=ScreenModel(stripe_order="BGR"),
        sensor=SensorModel(mono_weights=(0.7, 1.0, 0.9)),
    ).photons(pose)
    np.testing.assert_allclose(b, a, rtol=1e-12)
    c = Twin(white_pattern, camera=cam, screen=ScreenModel(stripe_order="BGR")).photons(pose)
    assert np.abs(c - a).max() > 0.01 * a.max()


def test_pixel_scatter_is_a_fixed_panel_property(white_pattern):
    scr = ScreenModel(pixel_scatter=0.02, scatter_seed=5)
    a, b = scr.linear_light(white_pattern), scr.linear_light(white_pattern)
    np.testing.assert_array_equal(a, b)
    assert np.std(a) == pytest.approx(0.02, rel=0.05)
    c = ScreenModel(pixel_scatter=0.02, scatter_seed=6).linear_light(white_pattern)
    assert not np.array_equal(a, c)


def test_ambient_light_lifts_the_bezel_too(default_pattern):
    cam = CameraModel(width_px=40, height_px=30)
    pose = Pose(-5.0, -5.0, 0.0)  # wholly off the screen
    twin = Twin(default_pattern, camera=cam, screen=ScreenModel(ambient=0.05))
    np.testing.assert_allclose(twin.photons(pose), 0.05 * twin.sensor.exposure_photons_per_px)


def test_motion_blur_is_the_mean_over_the_path(default_pattern, rng):
    twin = Twin(default_pattern, camera=CameraModel(width_px=48, height_px=40))
    a = Pose(30.0, 20.0, 0.3, 0.0052)
    b = Pose(30.0 + 3 * 0.0052, 20.0 - 1 * 0.0052, 0.3, 0.0052)  # 3.2 px of image motion
    got = twin.photons(a, motion_to=b)
    # reference: a fine midpoint rule along the path
    ts = (np.arange(200) + 0.5) / 200
    ref = np.mean(
        [twin.photons(Pose(a.x_mm + t * (b.x_mm - a.x_mm), a.y_mm + t * (b.y_mm - a.y_mm), 0.3, 0.0052)) for t in ts],
        axis=0,
    )
    assert np.abs(got - ref).max() < 1e-4 * np.ptp(ref)
    assert np.abs(got - twin.photons(a)).max() > 0.05 * np.ptp(ref)  # the blur is real
    np.testing.assert_array_equal(twin.photons(a, motion_to=a), twin.photons(a))
    r = twin.render(a, rng, motion_to=b)
    assert r.pose.x_mm == pytest.approx((a.x_mm + b.x_mm) / 2) and r.to_dict()["motion"]["to"]["x_mm"] == b.x_mm


def test_rolling_shutter_takes_each_row_at_its_time(default_pattern, rng):
    twin = Twin(default_pattern, camera=CameraModel(width_px=48, height_px=40))
    a = Pose(30.0, 20.0, 0.3, 0.0052)
    b = Pose(30.0 + 2 * 0.0052, 20.0 + 1 * 0.0052, 0.3, 0.0052)  # 2.2 px over the readout
    got = twin.photons(a, motion_to=b, rolling_shutter=True)

    def at(t):
        return twin.photons(Pose(a.x_mm + t * (b.x_mm - a.x_mm), a.y_mm + t * (b.y_mm - a.y_mm), 0.3, 0.0052))

    h = got.shape[0]
    for r in (0, 7, 20, h - 1):
        ref = at((r + 0.5) / h)[r]
        assert np.abs(got[r] - ref).max() < 2e-3 * np.ptp(ref), r
    # not the motion-blurred frame, and no rolling at all without a move
    assert np.abs(got - twin.photons(a, motion_to=b)).max() > 0.05 * np.ptp(got)
    np.testing.assert_array_equal(twin.photons(a, motion_to=a, rolling_shutter=True), twin.photons(a))
    r = twin.render(a, rng, motion_to=b, rolling_shutter=True)
    assert r.pose.x_mm == pytest.approx((a.x_mm + b.x_mm) / 2)
    assert r.to_dict()["motion"]["during"] == "readout (rolling shutter)"


@pytest.mark.parametrize("e", [0.3, 0.75])
def test_rolling_shutter_rows_exposed_over_their_window(default_pattern, rng, e):
    """exposure_fraction e: row r is the mean over [c_r - e / 2, c_r + e / 2] of the path,
    c_r = e / 2 + (1 - e)(r + 1/2) / H (a fine midpoint rule for reference)."""
    twin = Twin(default_pattern, camera=CameraModel(width_px=48, height_px=40))
    a = Pose(30.0, 20.0, 0.3, 0.0052)
    b = Pose(30.0 + 2 * 0.0052, 20.0 + 1 * 0.0052, 0.3, 0.0052)

    def at(t):
        return twin.photons(Pose(a.x_mm + t * (b.x_mm - a.x_mm), a.y_mm + t * (b.y_mm - a.y_mm), 0.3, 0.0052))

    got = twin.photons(a, motion_to=b, rolling_shutter=True, exposure_fraction=e)
    h = got.shape[0]
    for r in (0, 13, h - 1):
        c = 0.5 * e + (1.0 - e) * (r + 0.5) / h
        ts = c - 0.5 * e + e * (np.arange(64) + 0.5) / 64
        ref = np.mean([at(t)[r] for t in ts], axis=0)
        assert np.abs(got[r] - ref).max() < 2e-3 * np.ptp(ref), r
    # neither the short exposure's rows nor the global shutter's smear
    assert np.abs(got - twin.photons(a, motion_to=b, rolling_shutter=True)).max() > 0.02 * np.ptp(got)
    assert np.abs(got - twin.photons(a, motion_to=b)).max() > 0.02 * np.ptp(got)
    r = twin.render(a, rng, motion_to=b, rolling_shutter=True, exposure_fraction=e)
    assert r.pose.x_mm == pytest.approx((a.x_mm + b.x_mm) / 2)
    assert r.to_dict()["motion"]["exposure_fraction"] == e


def test_rolling_shutter_with_a_ramped_speed(default_pattern, rng):
    """speed_ramp r: row r' at s(t) = t + r (t^2 - t) of the path; the truth is the centre row's."""
    twin = Twin(default_pattern, camera=CameraModel(width_px=48, height_px=40))
    a = Pose(30.0, 20.0, 0.3, 0.0052)
    b = Pose(30.0 + 2 * 0.0052, 20.0 + 1 * 0.0052, 0.3, 0.0052)

    def at(t):
        return twin.photons(Pose(a.x_mm + t * (b.x_mm - a.x_mm), a.y_mm + t * (b.y_mm - a.y_mm), 0.3, 0.0052))

    got = twin.photons(a, motion_to=b, rolling_shutter=True, speed_ramp=0.8)
    h = got.shape[0]
    for r in (0, 11, h - 1):
        t = (r + 0.5) / h
        ref = at(t + 0.8 * (t * t - t))[r]
        assert np.abs(got[r] - ref).max() < 2e-3 * np.ptp(ref), r
    assert np.abs(got - twin.photons(a, motion_to=b, rolling_shutter=True)).max() > 0.02 * np.ptp(got)
    rend = twin.render(a, rng, motion_to=b, rolling_shutter=True, speed_ramp=0.8)
    assert rend.pose.x_mm == pytest.approx(a.x_mm + 0.3 * (b.x_mm - a.x_mm))
    assert rend.to_dict()["motion"]["speed_ramp"] == 0.8
    for bad, kw in ((1.0, {}), (-1.0, {}), (math.nan, {}), (0.5, {"rolling_shutter": False})):
        with pytest.raises(ConfigError, match="speed_ramp"):
            twin.photons(a, motion_to=b, **{"rolling_shutter": True, **kw, "speed_ramp": bad})


@pytest.mark.parametrize("e, ramp", [(0.3, 0.8), (0.6, -0.9), (0.5, 1e-4)])
def test_rolling_shutter_ramped_and_exposed(default_pattern, rng, e, ramp):
    """Both: row r is the mean over its window [c_r - e / 2, c_r + e / 2] of the time of the
    view at s(t) = t + r (t^2 - t) of the path (a fine midpoint rule in t for reference);
    the truth is the centre row's mean pose, s = 1/2 - r / 4 + r e^2 / 12."""
    twin = Twin(default_pattern, camera=CameraModel(width_px=48, height_px=40))
    a = Pose(30.0, 20.0, 0.3, 0.0052)
    b = Pose(30.0 + 2 * 0.0052, 20.0 + 1 * 0.0052, 0.3, 0.0052)

    def at(t):
        s = t + ramp * (t * t - t)
        return twin.photons(Pose(a.x_mm + s * (b.x_mm - a.x_mm), a.y_mm + s * (b.y_mm - a.y_mm), 0.3, 0.0052))

    got = twin.photons(a, motion_to=b, rolling_shutter=True, exposure_fraction=e, speed_ramp=ramp)
    h = got.shape[0]
    for r in (0, 13, h - 1):
        c = 0.5 * e + (1.0 - e) * (r + 0.5) / h
        ts = c - 0.5 * e + e * (np.arange(64) + 0.5) / 64
        ref = np.mean([at(t)[r] for t in ts], axis=0)
        assert np.abs(got[r] - ref).max() < 2e-3 * np.ptp(ref), r
    unramped = twin.photons(a, motion_to=b, rolling_shutter=True, exposure_fraction=e)
    if abs(ramp) > 0.1:
        assert np.abs(got - unramped).max() > 0.02 * np.ptp(got)
    else:  # the ramped weights go over to the unramped ones
        assert np.abs(got - unramped).max() < 1e-3 * np.ptp(got)
    rend = twin.render(a, rng, motion_to=b, rolling_shutter=True, exposure_fraction=e, speed_ramp=ramp)
    s_true = 0.5 - ramp / 4 + ramp * e * e / 12
    assert rend.pose.x_mm == pytest.approx(a.x_mm + s_true * (b.x_mm - a.x_mm), abs=1e-12)
    ts = 0.5 + e * (np.arange(2000) + 0.5) / 2000 - 0.5 * e  # the centre row's window, its mean pose
    assert np.mean(ts + ramp * (ts * ts - ts)) == pytest.approx(s_true, abs=1e-7)


def test_ramped_node_weights_sum_to_one_and_invert_the_ramp():
    from spiralpos.twin.render import _ramped_node_weights, ramp_time

    s = np.linspace(0, 1, 11)
    for ramp in (-0.9, -0.3, 0.0, 0.4, 0.95):
        t = ramp_time(s, ramp)
        np.testing.assert_allclose(t + ramp * (t * t - t), s, atol=1e-14)
    c = 0.1 + 0.8 * (np.arange(30) + 0.5) / 30
    for ramp in (-0.7, 0.6):
        w = np.array(_ramped_node_weights(c, 0.2, 17, ramp))
        np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-12)
        assert np.all(w >= -1e-15)


@pytest.mark.parametrize("e, rolling", [(-0.1, True), (1.0, True), (math.nan, True), ("0.5", True), (0.5, False)])
def test_bad_exposure_fraction(default_pattern, e, rolling):
    twin = Twin(default_pattern, camera=CameraModel(width_px=48, height_px=40))
    a = Pose(30.0, 20.0, 0.3, 0.0052)
    b = Pose(30.01, 20.0, 0.3, 0.0052)
    with pytest.raises(ConfigError, match="exposure_fraction"):
        twin.photons(a, motion_to=b, rolling_shutter=rolling, exposure_fraction=e)


def _homography_fit(cam):
    """The twin's tilted-view mapping fitted by X = A d / (1 + p . d) on a grid over the
    frame: (A, p, largest residual px)."""
    from scipy.optimize import least_squares

    u, v = np.meshgrid(np.linspace(-640, 640, 17), np.linspace(-512, 512, 13))
    x, y = cam.object_offsets(u, v)

    def res(q):
        den = 1 + q[4] * u + q[5] * v
        return np.concatenate([((q[0] * u + q[1] * v) / den - x).ravel(), ((q[2] * u + q[3] * v) / den - y).ravel()])

    f = least_squares(res, [1, 0, 0, 1, 0, 0], x_scale=[1, 1, 1, 1, 1e-6, 1e-6], xtol=1e-15, ftol=1e-15)
    return f.x[:4].reshape(2, 2), f.x[4:], float(np.abs(f.fun).max())


def test_an_untilted_camera_sees_straight_down():
    cam = CameraModel()
    u, v = np.array([-600.0, 3.5]), np.array([500.0, -2.0])
    x, y = cam.object_offsets(u, v)
    assert not cam.tilted and np.array_equal(x, u) and np.array_equal(y, v)
    assert np.array_equal(cam.centre_jacobian(), np.eye(2))


@pytest.mark.parametrize("tilt_deg", [0.5, -2.0])
def test_a_telecentric_tilt_stretches_across_its_axis(tilt_deg):
    """Turned about v by t, the view is 1 / cos t longer along u and the same along v: an
    affine map, no keystone."""
    t = np.radians(tilt_deg)
    cam = CameraModel(tilt_u_rad=t)
    assert cam.tilted
    np.testing.assert_allclose(cam.centre_jacobian(), [[1 / np.cos(t), 0], [0, 1]], atol=1e-9)
    a, p, worst = _homography_fit(cam)
    assert worst < 1e-9 and np.all(np.abs(p) < 1e-15)


def test_a_tilted_lens_at_a_distance_is_a_homography_with_a_keystone():
    """A lens 50 mm away tilted by 1 degree: exactly a plane-to-plane homography whose
    keystone is the tilt over the distance in object-space px (at the nominal scale, which
    every view's scale shares: another scale is another height)."""
    t = np.radians(1.0)
    cam = CameraModel(tilt_u_rad=t, tilt_v_rad=0.3 * t, working_distance_mm=50.0)
    a, p, worst = _homography_fit(cam)
    assert worst < 1e-8
    d_px = 50.0 / cam.nominal_scale_mm_per_px
    assert abs(p[0]) == pytest.approx(t / d_px, rel=2e-3) and abs(p[1]) == pytest.approx(0.3 * t / d_px, rel=2e-3)
    # the frame's centre still sees the point the axis meets
    x, y = cam.object_offsets(np.array(0.0), np.array(0.0))
    assert abs(float(x)) < 1e-9 and abs(float(y)) < 1e-9


def test_tilt_settings_are_checked_and_written_only_when_set():
    assert "tilt_u_rad" not in CameraModel().to_dict() and "working_distance_mm" not in CameraModel().to_dict()
    d = CameraModel(tilt_v_rad=0.01, working_distance_mm=80.0).to_dict()
    assert d["tilt_v_rad"] == 0.01 and d["working_distance_mm"] == 80.0 and CameraModel(**d).tilted
    for bad in (
        dict(tilt_u_rad=0.3),
        dict(tilt_v_rad=float("nan")),
        dict(working_distance_mm=0.5),
        dict(working_distance_mm=float("nan")),
        dict(working_distance_mm=True),
    ):
        with pytest.raises(ConfigError):
            CameraModel(**bad)


def test_a_tilted_render_is_the_straight_one_stretched(default_pattern):
    """Through a telecentric tilt about v a view is the straight view of a camera whose
    pixels are 1 / cos t longer along u: here checked where it matters, on the lattice's
    image, by the lattice stage's own non-squareness (1 - cos of 1 degree: 152 ppm)."""
    from spiralpos.locator.lattice.square import coarse_lattice, measure_lattice

    t = np.radians(1.0)
    twin = Twin(default_pattern, camera=CameraModel(tilt_u_rad=t))
    pose = Pose(40.0, 20.0, 0.3, 0.0052)
    img = twin.expected(pose).astype(np.float32)
    pr = (12.0, 18.0)
    lat = measure_lattice(img, period_range_px=pr, start=coarse_lattice(img, period_range_px=pr))
    flat = Twin(default_pattern)
    img0 = flat.expected(pose).astype(np.float32)
    lat0 = measure_lattice(img0, period_range_px=pr, start=coarse_lattice(img0, period_range_px=pr))
    # the stretch along u is 1/cos t - 1 = 152 ppm; seen by lattice axes at 0.3 rad from u
    # it splits into anisotropy (cos 0.6) and shear (sin 0.6) of its half
    got = np.hypot(*np.subtract(lat.non_square_ppm, lat0.non_square_ppm))
    assert got == pytest.approx(1e6 * (1 / np.cos(t) - 1), rel=0.1)
