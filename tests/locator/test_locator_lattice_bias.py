"""The lattice phase must not be biased by the lit weight, and the pose that was (issue 4).

A view at (70.045, 35.023) mm, theta 0.04 rad, scale 0.005547 mm/px gave an x error of
about 30 nm with a sigma of 4 nm (two wrong fixes in the benchmark).  The cause: the lit
weight is upsampled by linear interpolation from the decimated front end, which puts
spectral images of the weight at the lattice harmonics (at this scale and rotation the
3rd harmonic's alias on the decimated grid lies near DC).  Times the frame's mean level
that leaked into F(3 k) and moved the phase.  The sums now see the frame minus its
weighted mean, so the weight's own spectrum no longer meets the mean level.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from spiralpos.locator import locate
from spiralpos.locator.lattice.square import coarse_lattice, find_peaks_coarse, measure_lattice
from spiralpos.pose import Pose


def _lattice_image(shape, kappa, phi, phases, amps, level):
    h, w = shape
    u = (np.arange(w) + 0.5) - w / 2.0
    v = (np.arange(h) + 0.5) - h / 2.0
    uu, vv = np.meshgrid(u, v)
    ea = np.array([math.cos(phi), math.sin(phi)])
    eb = np.array([-math.sin(phi), math.cos(phi)])
    img = np.full(shape, level, np.float64)
    for e, ph, a in ((ea, phases[0], amps[0]), (eb, phases[1], amps[1])):
        img += a * np.cos(kappa * (e[0] * uu + e[1] * vv) + ph)
    return img.astype(np.float32), uu, vv, ea


@pytest.mark.parametrize("demean, must_be_biased", [(True, False), (False, True)])
def test_weight_with_content_at_the_harmonic_does_not_move_the_phase(demean, must_be_biased):
    """A weight carrying 0.1 % of the lattice frequency (as a linearly upsampled mask does)
    leaks the frame's mean level into F(k) unless the mean is taken out first."""
    kappa, phi = 2 * math.pi / 14.0, 0.04
    img, uu, vv, ea = _lattice_image((384, 512), kappa, phi, (0.7, -1.9), (10.0, 25.0), 150.0)
    r = np.hypot(uu - 60.0, vv + 30.0)
    mask = 1.0 / (1.0 + np.exp((60.0 - r) / 6.0))  # a smooth hole (a line blob), 0..1
    weight = (mask * (1.0 + 1e-3 * np.cos(kappa * (ea[0] * uu + ea[1] * vv) + 2.3))).astype(np.float32)
    lat = measure_lattice(
        img, period_range_px=(12.0, 16.0), start=(kappa * 1.0001, phi + 1e-4), weight=weight, demean=demean
    )
    assert lat.success, lat.message
    err = math.remainder(lat.phase_rad[0, 0] - 0.7, 2 * math.pi)
    if must_be_biased:
        # the mechanism is real: about 1e-3 * 150 / 10 rad without the mean removed
        assert abs(err) > 3e-3
    else:
        assert abs(err) < 2e-4
        assert abs(lat.kappa_rad_per_px / kappa - 1) < 1e-6


def test_flat_frames_give_no_lattice_without_nan_arithmetic():
    """All-black, all-grey: None, and no RuntimeWarning from 0/0 on the way."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for value in (0.0, 128.0):
            img = np.full((256, 320), value, np.float32)
            assert find_peaks_coarse(img, period_range_px=(12.0, 18.0)) is None
            assert coarse_lattice(img, period_range_px=(12.0, 18.0)) is None
            assert not measure_lattice(img, period_range_px=(12.0, 18.0)).success


THETAS = [0.040, 0.0, 0.025, -0.04, math.pi / 2 + 0.04]


@pytest.mark.parametrize("theta", THETAS)
def test_formerly_biased_pose_and_neighbouring_rotations(twin, calibrated_camera, rng, theta):
    """Cold and tracking fixes at the pose of the benchmark's two wrong fixes and at
    rotations near axis alignment: the error within 5 sigma, with a sigma that stays a
    few nanometres (no honesty by inflation)."""
    pose = Pose(70.045, 35.023, theta, 0.005547)
    fix = locate(twin.render(pose, rng).image, twin.pattern, calibrated_camera)
    assert fix.ok, fix.reason
    moved = Pose(pose.x_mm + 0.01, pose.y_mm - 0.004, pose.theta_rad + 1e-4, pose.scale_mm_per_px)
    track = locate(twin.render(moved, rng).image, twin.pattern, calibrated_camera, prior=fix)
    assert track.ok, track.reason
    for f, p in ((fix, pose), (track, moved)):
        ex, ey = (f.x_mm - p.x_mm) * 1e6, (f.y_mm - p.y_mm) * 1e6
        sx, sy = f.sigma_x_mm * 1e6, f.sigma_y_mm * 1e6
        assert sx < 6.0 and sy < 6.0, (sx, sy)
        assert abs(ex) <= 5 * sx and abs(ey) <= 5 * sy, (ex, ey, sx, sy)
        assert abs(f.scale_mm_per_px / p.scale_mm_per_px - 1) < 5e-6


def _stripe_like_lattice(rng, slope_rel):
    """Both axes with harmonics 1-3; axis a's fundamental off by ``slope_rel`` in |k|
    (what line edges do to the stripe axis's weak fundamental)."""
    h, w = 512, 640
    kappa, phi = 2 * math.pi / 14.5, 0.03
    u = (np.arange(w) + 0.5) - w / 2.0
    v = (np.arange(h) + 0.5) - h / 2.0
    uu, vv = np.meshgrid(u, v)
    ea = np.array([math.cos(phi), math.sin(phi)])
    eb = np.array([-math.sin(phi), math.cos(phi)])
    ta, tb = ea[0] * uu + ea[1] * vv, eb[0] * uu + eb[1] * vv
    img = np.full((h, w), 120.0)
    for m, amp, rel in ((1, 20.0, 1 + slope_rel), (2, 7.0, 1.0), (3, 10.0, 1.0)):
        img += amp * np.cos(m * kappa * rel * ta + 0.3 * m)
    for m, amp in ((1, 50.0), (2, 20.0), (3, 4.0)):
        img += amp * np.cos(m * kappa * tb - 0.2 * m)
    img += rng.normal(0.0, 0.5, img.shape)
    return img.astype(np.float32), kappa


def test_a_harmonic_with_its_own_wave_vector_is_left_out_of_the_scale(rng, monkeypatch):
    from spiralpos.locator.lattice import core as L

    img, kappa = _stripe_like_lattice(rng, 4e-5)
    start = (kappa * (1 + 2e-5), 0.03 + 1e-5)
    lat = measure_lattice(img, period_range_px=(12.0, 17.0), start=start)
    assert lat.success
    sig = math.sqrt(lat.cov_kappa_phi[0, 0]) / kappa
    assert abs(lat.kappa_rad_per_px / kappa - 1) < 4 * sig
    # without the consistency step the joint scale follows the rogue harmonic part way
    monkeypatch.setattr(L, "MAX_HARMONIC_CHI2", math.inf)
    lat0 = measure_lattice(img, period_range_px=(12.0, 17.0), start=start)
    assert abs(lat0.kappa_rad_per_px / kappa - 1) > 6 * sig


def test_consistent_harmonics_are_all_kept(rng, monkeypatch):
    from spiralpos.locator.lattice import square

    img, kappa = _stripe_like_lattice(rng, 0.0)
    calls = []
    real = square.drop_inconsistent_harmonics
    # (measure_lattice calls it by the name square.py imported)
    monkeypatch.setattr(square, "drop_inconsistent_harmonics", lambda *a: calls.append(real(*a)) or calls[-1])
    lat = measure_lattice(img, period_range_px=(12.0, 17.0), start=(kappa * (1 + 2e-5), 0.03))
    monkeypatch.setattr(square, "drop_inconsistent_harmonics", real)
    assert lat.success and calls and calls[-1][5] == []
    assert abs(lat.kappa_rad_per_px / kappa - 1) < 4 * math.sqrt(lat.cov_kappa_phi[0, 0]) / kappa
