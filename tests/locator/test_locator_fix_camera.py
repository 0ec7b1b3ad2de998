"""The Fix result and CameraInfo / camera.json."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from spiralpos.errors import ConfigError, SpiralposError
from spiralpos.locator import CameraInfo, Fix, load_camera
from spiralpos.locator.fix import no_fix
from spiralpos.locator.models.camera import LatticeOffsets


def test_fix_is_frozen_and_reports_sigmas():
    cov = np.diag([4e-12, 9e-12, 1e-12, 1e-18])
    f = Fix("ok", "", 1.0, 2.0, 0.5, 0.0052, cov, source="lattice")
    assert f.ok and f.pose.x_mm == 1.0
    assert f.sigma_x_mm == pytest.approx(2e-6) and f.sigma_y_mm == pytest.approx(3e-6)
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.x_mm = 3.0
    with pytest.raises(ValueError):
        f.covariance[0, 0] = 1.0  # read-only array
    d = f.to_dict()
    assert d["status"] == "ok" and d["sigma_theta_rad"] == pytest.approx(1e-6)


def test_no_fix_has_reason_and_nan_pose():
    f = no_fix("nothing there")
    assert not f.ok and f.reason == "nothing there" and f.pose is None
    assert math.isnan(f.x_mm) and math.isnan(f.sigma_x_mm)


def test_camera_json_round_trip(tmp_path):
    cam = CameraInfo(
        scale_mm_per_px=0.0052,
        colour="mono",
        lattice=LatticeOffsets(
            offset_mm=(-8.7e-3, 1e-6),
            offset_sigma_mm=(5e-7, 6e-7),
            harmonic_offsets_mm=((4.4e-3, 2e-7), (math.nan, 3e-7)),
        ),
    )
    p = cam.save(tmp_path / "camera.json")
    json.loads(p.read_text())  # strict JSON: NaN written as null
    assert "NaN" not in p.read_text()
    back = load_camera(p)
    assert back.scale_mm_per_px == cam.scale_mm_per_px
    assert back.lattice.offset_mm == cam.lattice.offset_mm
    assert (
        math.isnan(back.lattice.harmonic_offsets_mm[1][0])
        and back.lattice.harmonic_offsets_mm[0] == cam.lattice.harmonic_offsets_mm[0]
    )


def test_uncalibrated_offset_sigma_is_honest():
    cam = CameraInfo()
    p = 0.0779
    assert all(s == pytest.approx(p / 8) for s in cam.offset_sigma_mm(p))


@pytest.mark.parametrize(
    "kw",
    [
        {"scale_mm_per_px": -1.0},
        {"colour": "rgb"},
        {"scale_tolerance": 2.0},
        {"lattice": {"offset_mm": (math.nan, 0.0)}},
    ],
)
def test_camera_rejects_bad_fields(kw):
    with pytest.raises(ConfigError):
        CameraInfo(**kw)


def test_bad_camera_json(tmp_path):
    p = tmp_path / "c.json"
    p.write_text("{not json")
    with pytest.raises(SpiralposError):
        load_camera(p)
    p.write_text(json.dumps({"format": "spiralpos.camera", "camera": {"bogus": 1}}))
    with pytest.raises(SpiralposError):
        load_camera(p)
    with pytest.raises(SpiralposError):
        load_camera(tmp_path / "missing.json")
