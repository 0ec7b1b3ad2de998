"""fit_camera returns the model and a report of its fit; calibrate_camera the model alone."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spiralpos.calibration import CalibrationReport, CameraCalibration, calibrate_camera, fit_camera
from spiralpos.errors import SpiralposError
from spiralpos.locator import CameraInfo
from spiralpos.pose import Pose


def test_the_report_says_what_was_fitted_and_how_well(camera_calibration):
    cal = camera_calibration
    assert isinstance(cal, CameraCalibration) and isinstance(cal.report, CalibrationReport)
    rep = cal.report
    assert rep.frames == 6 and rep.frames_used == (0, 1, 2, 3, 4, 5)
    assert rep.offset_residuals_mm.shape == (6, 2, 3) and rep.offset_inliers.shape == (6, 2, 3)
    assert rep.offset_inliers.sum() >= 30  # at most a few outliers of 36
    # the twin's lens is ideal: fitted, not beyond chance, zero in camera.json
    assert rep.lens is not None and rep.lens.success
    assert any(s.startswith("lens:") and "not beyond chance" in s for s in rep.fitted)
    assert cal.camera.lens.k1 == 0.0 and not cal.camera.distorted
    assert rep.screen_response is None
    assert any(s.startswith("lattice offsets:") and "6 of 6 frames" in s for s in rep.fitted)
    rms = rep.offset_rms_nm()
    # each harmonic's offsets scatter by nanometres from pose to pose (the lines' edges)
    assert all(0.0 < v < 50.0 for row in rms for v in row), rms
    # the standard error in camera.json is the residuals' scatter over sqrt(n)
    r = rep.offset_residuals_mm[:, 0, 2][rep.offset_inliers[:, 0, 2]]
    assert cal.camera.lattice.harmonic_offset_sigma_mm[0][2] == pytest.approx(np.std(r, ddof=1) / math.sqrt(r.size))
    text = rep.summary()
    assert "6 of 6 frames used" in text and "offset residuals RMS, nm" in text


def test_calibrate_camera_is_fit_camera_s_model(twin, default_pattern, rng):
    frames, poses = [], []
    for x, y, th in ((20.0, 15.0, 0.3), (60.0, 35.0, -1.1), (40.0, 12.0, 2.0)):
        pose = Pose(x, y, th, 0.0052)
        frames.append(twin.render(pose, rng).image)
        poses.append(pose)
    start = CameraInfo(scale_mm_per_px=0.0052)
    a = calibrate_camera(frames, poses, default_pattern, start, distortion=False)
    b = fit_camera(frames, poses, default_pattern, start, distortion=False)
    assert a.to_dict() == b.camera.to_dict()
    assert b.report.lens is None and b.report.fitted[0].startswith("lens: not fitted")


def test_too_few_frames_is_one_clear_error(twin, default_pattern, rng):
    frame = twin.render(Pose(20.0, 15.0, 0.3, 0.0052), rng).image
    with pytest.raises(SpiralposError, match="fewer than two frames"):
        fit_camera(
            [frame],
            [Pose(20.0, 15.0, 0.3, 0.0052)],
            default_pattern,
            CameraInfo(scale_mm_per_px=0.0052),
            distortion=False,
        )
