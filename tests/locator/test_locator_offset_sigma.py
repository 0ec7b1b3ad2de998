"""The lattice offsets' calibration uncertainty, per harmonic, through the fusion."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from spiralpos.locator import CameraInfo, load_camera
from spiralpos.locator.fusion import MIN_CALIBRATED_FLOOR_MM, _axis_position, offset_variance
from spiralpos.locator.models.camera import LatticeOffsets
from spiralpos.pose import Pose

P = 0.0779  # a pitch, mm (about the default screen's)


def test_axis_weights_are_the_inverse_variance_shares():
    """Three consistent harmonics: the weights are 1/var_j over the sum, and sum to 1."""
    x_true = 12.3456789
    hs = (1, 2, 3)
    phases, variances = [], []
    for m, sd_rad in zip(hs, (0.01, 0.02, 0.004)):
        ph = 2 * math.pi * (m * x_true / P - m / 2.0)
        phases.append(math.atan2(math.sin(ph), math.cos(ph)))
        variances.append(sd_rad**2)
    scatter = (1e-9, 1e-9, 1e-9)
    pos, var, birge, w = _axis_position(
        np.array(phases), np.array(variances), (10.0, 10.0, 10.0), x_true + 0.01, P, (0.0, 0.0, 0.0), hs, scatter
    )
    assert pos == pytest.approx(x_true, abs=1e-12)
    # each harmonic's variance: its noise plus the calibrated floor (at least the minimum)
    v = np.array([(P / m / (2 * math.pi)) ** 2 * s + MIN_CALIBRATED_FLOOR_MM**2 for m, s in zip(hs, variances)])
    expect = (1 / v) / (1 / v).sum()
    np.testing.assert_allclose(w, expect, rtol=1e-9)
    assert w.sum() == pytest.approx(1.0) and var == pytest.approx(1 / (1 / v).sum())


def test_axis_weights_zero_for_an_uncalibrated_harmonic():
    hs = (1, 2, 3)
    ph = np.zeros(3)
    _, _, _, w = _axis_position(
        ph, np.full(3, 1e-4), (10.0, 10.0, 10.0), 0.0, P, (0.0, math.nan, 0.0), hs, (1e-9, 1e-9, 1e-9)
    )
    assert w[1] == 0.0 and w[0] > 0 and w[2] > 0 and w.sum() == pytest.approx(1.0)


def test_offset_variance():
    w = np.array([0.6, 0.3, 0.1, 0.0])
    s = (2e-7, 4e-7, 9e-7, math.nan)  # the unused harmonic's NaN does not matter
    assert offset_variance(w, s, 5e-7) == pytest.approx((0.6 * 2e-7 + 0.3 * 4e-7 + 0.1 * 9e-7) ** 2)
    assert offset_variance(w, None, 5e-7) == pytest.approx(25e-14)
    # a used harmonic without its own sigma: the single fallback
    assert offset_variance(w, (2e-7, math.nan, 9e-7), 5e-7) == pytest.approx(25e-14)


def test_camera_json_keeps_harmonic_offset_sigmas(tmp_path):
    cam = CameraInfo(
        scale_mm_per_px=0.0052,
        lattice=LatticeOffsets(
            offset_sigma_mm=(3e-7, 5e-7), harmonic_offset_sigma_mm=((1e-6, 5e-7, 3e-7), (2e-7, 2.5e-7, 5e-7))
        ),
    )
    back = load_camera(cam.save(tmp_path / "camera.json"))
    assert back.lattice.harmonic_offset_sigma_mm == cam.lattice.harmonic_offset_sigma_mm
    assert back.harmonic_offset_sigmas_mm()[1] == (2e-7, 2.5e-7, 5e-7)
    # a camera.json from before the field: the single sigma per axis applies
    d = cam.to_dict()
    del d["camera"]["lattice"]["harmonic_offset_sigma_mm"]
    (tmp_path / "old.json").write_text(json.dumps(d))
    old = load_camera(tmp_path / "old.json")
    assert old.harmonic_offset_sigmas_mm() == (None, None)
    assert old.offset_sigma_mm(P) == (3e-7, 5e-7)


def test_camera_rejects_negative_harmonic_offset_sigma():
    from spiralpos.errors import ConfigError

    with pytest.raises(ConfigError):
        CameraInfo(lattice=LatticeOffsets(harmonic_offset_sigma_mm=((1e-7, -1e-7, 1e-7), (1e-7, 1e-7, 1e-7))))


def test_calibration_gives_every_harmonic_its_sigma(calibrated_camera):
    """The stripe-free y axis rests on its strong 1st and 2nd harmonics, whose offsets the
    calibration knows better than the weak 3rd's (the single sigma used before)."""
    hs = calibrated_camera.harmonic_offset_sigmas_mm()
    assert hs[0] is not None and hs[1] is not None
    assert all(math.isfinite(v) and v >= 0 for r in hs for v in r)
    assert calibrated_camera.lattice.offset_sigma_mm == (hs[0][2], hs[1][2])
    assert max(hs[1][0], hs[1][1]) < hs[1][2]


def test_fuse_propagates_the_harmonics_offset_sigmas(twin, calibrated_camera, default_pattern):
    """On a measured lattice: the per-harmonic sigmas change the covariance by exactly the
    offset_variance terms and nothing else (positions equal); for y, which rests on its
    1st and 2nd harmonics, the term is smaller than the 3rd harmonic's single sigma."""
    from spiralpos.locator.frontend import edge_points, extract_plane, upsample_weight
    from spiralpos.locator.fusion import fuse
    from spiralpos.locator.lattice.square import coarse_lattice, measure_lattice

    cam = calibrated_camera
    pitch = default_pattern.screen.pitch_mm
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    plane = extract_plane(twin.render(pose, np.random.default_rng(20261215)).image, cam.colour)
    pr = cam.period_range_px(pitch)
    st = coarse_lattice(plane, period_range_px=pr)
    per = 2 * math.pi / st[0]
    e = edge_points(
        plane,
        decimation=int(np.clip(round(per / 4), 1, 8)),
        period_px=per,
        line_width_px=default_pattern.design.line_width_px * per,
    )
    lat = measure_lattice(
        plane, period_range_px=pr, start=st, weight=upsample_weight(e.lit_weight, plane.shape, e.decimation)
    )
    assert lat.success
    kw = dict(
        offsets_mm=cam.offsets_mm(), offset_sigma_mm=cam.offset_sigma_mm(pitch), scatter_mm=cam.lattice.scatter_mm
    )
    old = fuse(lat, pose.theta_rad, (pose.x_mm, pose.y_mm), pitch, **kw)
    new = fuse(
        lat,
        pose.theta_rad,
        (pose.x_mm, pose.y_mm),
        pitch,
        harmonic_offset_sigma_mm=cam.harmonic_offset_sigmas_mm(),
        **kw,
    )
    assert (new.x_mm, new.y_mm) == (old.x_mm, old.y_mm)
    hs = cam.harmonic_offset_sigmas_mm()
    for ax in (0, 1):
        d_old = cam.offset_sigma_mm(pitch)[ax] ** 2
        d_new = new.covariance[ax, ax] - (old.covariance[ax, ax] - d_old)
        assert 0 < d_new <= (max(hs[ax]) ** 2) * (1 + 1e-9)
    assert new.covariance[1, 1] < old.covariance[1, 1]
    assert abs(new.y_mm - pose.y_mm) < 4 * math.sqrt(new.covariance[1, 1])
    np.testing.assert_array_equal(new.covariance[2:, 2:], old.covariance[2:, 2:])


def test_locate_keeps_the_single_offset_sigma(twin, calibrated_camera):
    """locate does not use the per-harmonic sigmas yet (see its comment): a camera with or
    without them gives the same fix and covariance."""
    from dataclasses import replace

    from spiralpos.locator import locate

    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    frame = twin.render(pose, np.random.default_rng(7)).image
    a = locate(frame, twin.pattern, calibrated_camera)
    unset = ((math.nan,) * 3, (math.nan,) * 3)
    b = locate(
        frame,
        twin.pattern,
        replace(calibrated_camera, lattice=replace(calibrated_camera.lattice, harmonic_offset_sigma_mm=unset)),
    )
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.covariance, b.covariance)
