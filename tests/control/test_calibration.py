"""Stage-to-screen calibration: it finds what the simulated mount hides."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.control import StageCalibration, calibrate_stage
from spiralpos.control.calibration import CalibrationFileError
from spiralpos.control.rig import sim_rig
from spiralpos.devices.simulators import Mount
from spiralpos.errors import ConfigError, LimitError


def _run(**kw):
    rig = sim_rig(4, **kw)
    rig.stage.enable()
    rig.camera.open()
    return rig, calibrate_stage(rig.stage, rig.camera, rig.locate)


def test_finds_angle_scale_and_backlash_without_missed_steps():
    mount = Mount(angle_rad=0.02, camera_theta_rad=-0.1)
    rig, res = _run(backlash_um=3.0, steps_per_mm_error=(0.01, -0.02), mount=mount)
    assert res.success, res.reason
    cal = res.calibration
    assert cal.axis_angles_rad == pytest.approx((0.02, 0.02), abs=2e-5)
    assert cal.steps_per_mm == pytest.approx((4096 * 1.01, 4096 * 0.98), rel=1e-4)
    assert cal.backlash_mm == pytest.approx((0.003, 0.003), abs=3e-4)
    assert not cal.mirrored
    assert rig.stage.position_steps() == (102400, 86016)  # back at the start


def test_mirrored_axis_is_detected():
    _, res = _run(mount=Mount(mirror_y=True, offset_mm=(19.25, 46.0)))
    assert res.success and res.calibration.mirrored
    assert res.calibration.axis_angles_rad[1] == pytest.approx(0.004, abs=2e-5)


def test_with_missed_steps_the_scale_is_the_effective_one():
    _, res = _run(missed_step_probability=0.05, backlash_um=3.0, drop_probability=0.02)
    assert res.success
    assert np.array(res.calibration.steps_per_mm) == pytest.approx(4096 / 0.95, rel=0.01)


def test_round_trip_file(tmp_path):
    _, res = _run(backlash_um=3.0)
    path = res.calibration.save(tmp_path / "c.json")
    back = StageCalibration.load(path)
    assert back == res.calibration
    d = json.loads(path.read_text())
    assert d["format"] == "spiralpos-stage-calibration" and "saved" in d


@pytest.mark.parametrize(
    "text",
    [
        "{",
        "[]",
        '{"format": "x"}',
        '{"format": "spiralpos-stage-calibration", "version": 9}',
        '{"format": "spiralpos-stage-calibration", "version": 1}',
    ],
)
def test_bad_files(tmp_path, text):
    p = tmp_path / "c.json"
    p.write_text(text)
    with pytest.raises(CalibrationFileError):
        StageCalibration.load(p)


def test_conversions_invert():
    cal = StageCalibration.nominal((4000.0, 5000.0), (10.0, 2.0), angle_rad=0.1, mirror_y=True)
    c = cal.screen_to_steps((20.0, 8.0))
    assert cal.steps_to_screen(c) == pytest.approx((20.0, 8.0))
    assert cal.steps_per_mm == pytest.approx((4000.0, 5000.0))


def test_plan_outside_limits_moves_nothing():
    rig = sim_rig(1, start_mm=(49.0, 41.0))
    rig.stage.enable()
    rig.camera.open()
    with pytest.raises(LimitError):
        calibrate_stage(rig.stage, rig.camera, rig.locate)
    assert rig.stage.steps_commanded == [0, 0]


@given(m=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(0.0), st.just(-1.0)))
@settings(max_examples=20, deadline=None)
def test_bad_move_length(m):
    if isinstance(m, float) and math.isfinite(m) and 0 < m <= 25:
        return
    rig = sim_rig(0)
    with pytest.raises(ConfigError):
        calibrate_stage(rig.stage, rig.camera, rig.locate, move_mm=m)


@given(a=st.lists(st.one_of(st.floats(-1e3, 1e3), st.sampled_from([math.nan, math.inf, 0.0])), min_size=4, max_size=4))
@settings(max_examples=30, deadline=None)
def test_bad_matrices_are_refused(a):
    m = np.array(a).reshape(2, 2)
    cols = np.hypot(m[0], m[1])
    if (
        np.isfinite(m).all()
        and abs(np.linalg.det(m)) > 1e-14 * max(1e-300, np.abs(m).max() ** 2)
        and ((cols >= 1e-9) & (cols <= 1.0)).all()
    ):  # 1e-9 .. 1 mm per step
        StageCalibration(m, (0.0, 0.0))
    else:
        with pytest.raises(ConfigError):
            StageCalibration(m, (0.0, 0.0))


def test_save_is_atomic_refuses_to_overwrite_and_keeps_the_previous(tmp_path):
    from spiralpos.control.calibration import CalibrationFileError

    a = StageCalibration.nominal((4096.0, 4096.0), (1.0, 2.0))
    b = StageCalibration.nominal((4000.0, 4000.0), (3.0, 4.0))
    p = a.save(tmp_path / "cal.json")
    with pytest.raises(CalibrationFileError, match="exists: not replaced"):
        b.save(p)
    assert StageCalibration.load(p).origin_mm == (1.0, 2.0)
    b.save(p, force=True)
    assert StageCalibration.load(p).origin_mm == (3.0, 4.0)
    assert StageCalibration.load(tmp_path / "cal.json.prev").origin_mm == (1.0, 2.0)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cal.json", "cal.json.prev"]  # no temp left


def test_a_crash_while_writing_leaves_the_old_file_whole(tmp_path, monkeypatch):
    import os

    a = StageCalibration.nominal((4096.0, 4096.0), (1.0, 2.0))
    p = a.save(tmp_path / "cal.json")
    before = p.read_bytes()

    def crash(*args):
        raise KeyboardInterrupt("killed between write and rename")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        StageCalibration.nominal((1.0, 1.0)).save(p, force=True)
    monkeypatch.undo()
    assert p.read_bytes() == before  # truncate-then-write used to leave 0 bytes here
    assert not [x for x in tmp_path.iterdir() if x.name.endswith(".tmp")]


@pytest.mark.parametrize(
    "content",
    [
        "[" * 100_000,
        b"\x00\xff\x00binary",
        '{"format": "spiralpos-stage-calibration", "version": 1, '
        '"mm_per_step": [[1e300, 0], [0, 1e300]], "origin_mm": [0, 0]}',
        '{"format": "spiralpos-stage-calibration", "version": 1, "mm_per_step": "ab", "origin_mm": [0, 0]}',
    ],
)
def test_bad_calibration_files_are_one_line_errors(tmp_path, content):
    from spiralpos.control.calibration import CalibrationFileError

    p = tmp_path / "cal.json"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(CalibrationFileError) as ei:
        StageCalibration.load(p)
    assert "\n" not in str(ei.value) and len(str(ei.value)) < 400


def test_a_fifo_is_refused_not_read(tmp_path):
    import os

    from spiralpos.control.calibration import CalibrationFileError

    p = tmp_path / "cal.json"
    os.mkfifo(p)
    with pytest.raises(CalibrationFileError, match="not a regular file"):
        StageCalibration.load(p)


def test_the_calibration_carries_its_uncertainty_into_the_file(tmp_path):
    from control_rig import make

    rig, ctl = make(7, missed_step_probability=0.05, backlash_um=3.0)
    cal = ctl.calibration
    # 5 % missed steps: the origins spread by micrometres, the columns by ~0.1 %
    assert 1e-4 < cal.origin_sigma_mm < 0.05 and 1e-5 < cal.scale_sigma < 0.01
    back = StageCalibration.load(cal.save(tmp_path / "cal.json"))
    assert (back.origin_sigma_mm, back.scale_sigma) == (cal.origin_sigma_mm, cal.scale_sigma)
    assert back.with_origin((1.0, 2.0)).scale_sigma == cal.scale_sigma
    with pytest.raises(ConfigError):
        StageCalibration(cal.mm_per_step, cal.origin_mm, (0, 0), math.nan, 0.0)
