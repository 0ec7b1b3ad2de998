import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.control import ControlError, Controller, DeadReckoning, TruthLocator
from spiralpos.errors import ConfigError, LimitError

from control_rig import make


def _targets(ctl, rng, n):
    box = ctl.reachable_box_mm(100)
    lo, hi = box.min(0) + 0.3, box.max(0) - 0.3
    return rng.uniform(lo, hi, size=(n, 2))


def test_random_moves_with_faults_end_within_tolerance(faulty_rig, rng):
    rig, ctl = faulty_rig
    lims = rig.stage.limits_steps
    for x, y in _targets(ctl, rng, 60):
        res = ctl.move_to(x, y)
        assert res.success and res.error_um <= res.tolerance_um
        true_err_um = np.hypot(*(rig.true_xy_mm() - (x, y))) * 1e3
        assert true_err_um <= res.tolerance_um
        for rec in res.trace:  # never a command outside the soft limits
            for k in range(2):
                c = (rec.counter_x, rec.counter_y)[k] + (rec.command_x, rec.command_y)[k]
                assert lims[k][0] <= c <= lims[k][1]
    assert res.tolerance_um == pytest.approx(0.25)
    assert rig.stage.steps_missed[0] > 0 and rig.camera.frames_dropped > 0


def test_trace_records_are_frozen_and_complete(clean_rig):
    rig, ctl = clean_rig
    res = ctl.move_to(40.0, 20.0)
    assert res.iterations == len(res.trace) - 1
    assert res.trace[-1].note == "within tolerance"
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.trace[0].command_x = 5
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.status = "x"
    d = res.to_dict(trace=True)
    assert {"status", "x_mm", "y_mm", "error_um", "iterations", "seconds"} <= set(d)


@pytest.mark.parametrize("target", [(5.0, 20.0), (44.0, 60.0), (200.0, 10.0), (40.0, -1.0)])
def test_target_outside_soft_limits_raises_before_moving(clean_rig, target):
    rig, ctl = clean_rig
    before = rig.stage.position_steps()
    cmd = list(rig.stage.steps_commanded)
    frames = rig.camera._index
    with pytest.raises(LimitError, match="nothing moved"):
        ctl.move_to(*target)
    assert rig.stage.position_steps() == before and rig.stage.steps_commanded == cmd
    assert rig.camera._index == frames  # checked from the calibration, before any grab


@given(v=st.sampled_from([math.nan, math.inf, -math.inf, "1", None, True]))
@settings(max_examples=12, deadline=None)
def test_non_finite_target_is_a_config_error(v):
    rig, ctl = make(1, calibrate=False)
    with pytest.raises(ConfigError):
        ctl.move_to(v, 20.0)
    with pytest.raises(ConfigError):
        ctl.move_to(40.0, v)
    assert rig.stage.steps_commanded == [0, 0]


def test_tolerance_finer_than_a_step_is_refused(clean_rig):
    _, ctl = clean_rig
    with pytest.raises(ConfigError, match="step"):
        ctl.move_to(40.0, 20.0, tolerance_um=0.1)
    assert ctl.move_to(40.0, 20.0, tolerance_um=5.0).error_um <= 5.0


def _stopped(rig):
    return not rig.stage.moving


def test_no_fix_pauses_then_fails_naming_no_fix(clean_rig):
    rig, ctl = clean_rig
    ctl.move_to(40.0, 20.0)
    ctl.fixes.locate = TruthLocator(np.random.default_rng(0), no_fix_probability=1.0)
    cmd = list(rig.stage.steps_commanded)
    with pytest.raises(ControlError) as ei:
        ctl.move_to(41.0, 20.0)
    assert ei.value.cause == "no_fix" and "no_fix" in str(ei.value)
    assert "injected no_fix" in str(ei.value)
    assert rig.stage.steps_commanded == cmd  # it never moved blind
    assert _stopped(rig)


def test_no_fix_mid_move_stops_the_stage(clean_rig):
    rig, ctl = clean_rig
    good = ctl.fixes.locate
    calls = {"n": 0}

    def flaky(frame, prior=None):
        calls["n"] += 1
        return (
            good(frame, prior)
            if calls["n"] <= 1
            else TruthLocator(np.random.default_rng(0), no_fix_probability=1.0)(frame)
        )

    ctl.fixes.locate = flaky
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 30.0)
    assert ei.value.cause == "no_fix"
    assert ei.value.result.iterations == 1 and len(ei.value.result.trace) == 1


def test_frozen_camera_is_named(clean_rig):
    rig, ctl = clean_rig
    ctl.move_to(40.0, 20.0)
    rig.camera.freeze_after = rig.camera._index
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 25.0)
    assert ei.value.cause == "frozen_camera"
    assert "no new images" in str(ei.value)


def test_camera_that_stops_delivering_is_named(clean_rig):
    rig, ctl = clean_rig
    rig.camera.stop_after = rig.camera._index + 1
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 25.0)
    assert ei.value.cause == "camera_timeout"


@pytest.mark.parametrize("axis", ["x", "y"])
def test_stalled_axis_is_named(clean_rig, axis):
    rig, ctl = clean_rig
    rig.stage.stall(axis)
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 30.0)
    assert ei.value.cause == "stalled_axis"
    assert f"{axis} axis" in str(ei.value)
    # A long command that moved nothing leaves the fix far outside the gate: the loop
    # stops after that one command (it used to send stall_iterations of them).
    assert ei.value.result.iterations == 1
    assert "counters kept" in str(ei.value)


def test_not_converged_is_reported_with_the_trace(clean_rig):
    rig, _ = clean_rig
    # A calibration 3x too fine per step: every command moves a third of what it should.
    from spiralpos.control import StageCalibration

    cal = rig.true_calibration()
    a = np.asarray(cal.mm_per_step)
    c = np.asarray(rig.stage.position_steps(), float)
    # ... and true where the stage stands, so the first fix passes the gate.
    bad = StageCalibration(a * 3, np.asarray(cal.origin_mm) - 2 * a @ c, (0, 0))
    ctl = Controller(
        rig.stage,
        rig.camera,
        rig.locate,
        bad,
        clock=rig.clock,
        max_iterations=3,
        rereference=False,
        missed_step_budget=0.9,
    )  # else: inconsistent_fix
    with pytest.raises(ControlError) as ei:
        ctl.move_to(35.0, 22.0)
    assert ei.value.cause == "not_converged" and len(ei.value.result.trace) == 4


def test_absolute_loop_survives_a_power_cycle_dead_reckoning_does_not():
    rig, ctl = make(5, missed_step_probability=0.05, backlash_um=3.0)
    dr = DeadReckoning(rig.stage, ctl.calibration, clock=rig.clock)
    ctl.move_to(50.0, 30.0)
    rig.stage.power_cycle()
    rig.stage.enable()
    assert rig.stage.position_steps() == (0, 0)
    # The first fix is 50 mm from where the zeroed counters put the camera: refused, and
    # nothing moves until the counters are re-established on purpose.
    cmd = list(rig.stage.steps_commanded)
    with pytest.raises(ControlError) as ei:
        ctl.move_to(45.0, 20.0)
    assert ei.value.cause == "inconsistent_fix" and rig.stage.steps_commanded == cmd
    assert rig.stage.position_steps() == (0, 0)
    change = ctl.reference_from_fixes()
    assert change[0] > 100_000  # counters put back from fixes that agree
    res = ctl.move_to(45.0, 20.0)
    assert res.success
    assert np.hypot(*(rig.true_xy_mm() - (45.0, 20.0))) * 1e3 <= 0.25
    rig.stage.power_cycle()
    rig.stage.enable()
    dr.move_to(40.0, 25.0)
    drift_um = np.hypot(*(rig.true_xy_mm() - (40.0, 25.0))) * 1e3
    assert drift_um > 10_000  # lost its reference: off by the position at power-off


def test_dead_reckoning_drifts_with_missed_steps():
    rig, ctl = make(6, missed_step_probability=0.05, backlash_um=3.0)
    dr = DeadReckoning(rig.stage, ctl.calibration, clock=rig.clock)
    errs = []
    for x, y in [(30, 10), (60, 30), (25, 40), (55, 8)]:
        dr.move_to(x, y)
        errs.append(np.hypot(*(rig.true_xy_mm() - (x, y))) * 1e3)
    assert max(errs) > 10  # tens of um, where the loop holds 0.25 um


def test_prior_only_when_the_prediction_is_good_to_a_fraction_of_a_pitch(clean_rig):
    rig, ctl = clean_rig
    seen = []
    good = ctl.fixes.locate

    def recording(frame, prior=None):
        seen.append(prior)
        return good(frame, prior)

    ctl.fixes.locate = recording
    ctl.move_to(40.0, 20.0)  # a long move: no prior after it
    assert seen[0] is None and seen[1] is None
    seen.clear()
    ctl.move_to(40.002, 20.001)  # 2 um: the predicted pose is handed to the locator
    assert seen[0] is None
    p = seen[1]
    assert p is not None and abs(p.x_mm - 40.002) < 1e-3 and abs(p.y_mm - 20.001) < 1e-3


def test_a_locator_that_crashes_stops_the_stage(clean_rig):
    rig, ctl = clean_rig
    good = ctl.fixes.locate
    calls = {"n": 0}
    stops = {"n": 0}
    real_stop = rig.stage.stop

    def counting_stop():
        stops["n"] += 1
        real_stop()

    rig.stage.stop = counting_stop

    def crashing(frame, prior=None):
        calls["n"] += 1
        if calls["n"] > 1:
            raise IndexError("bug in the locator")
        return good(frame, prior)

    ctl.fixes.locate = crashing
    with pytest.raises(IndexError):
        ctl.move_to(30.0, 30.0)
    assert stops["n"] == 1


@given(fx=st.floats(-0.3, 1.3), fy=st.floats(-0.3, 1.3))
@settings(max_examples=25, deadline=None)
def test_any_target_converges_inside_and_is_refused_outside(fx, fy):
    rig, ctl = make(9, calibrate=False, missed_step_probability=0.05, backlash_um=3.0)
    box = ctl.reachable_box_mm(0)
    lo, hi = box.min(0), box.max(0)
    x, y = lo + np.array([fx, fy]) * (hi - lo)
    inside = all(
        lo_k <= c <= hi_k for c, (lo_k, hi_k) in zip(ctl.calibration.screen_to_steps((x, y)), rig.stage.limits_steps)
    )
    try:
        ctl.target_steps(x, y)
    except LimitError:
        before = list(rig.stage.steps_commanded)
        with pytest.raises(LimitError):
            ctl.move_to(x, y)
        assert rig.stage.steps_commanded == before
        return
    assert inside
    res = ctl.move_to(x, y)
    assert res.success and np.hypot(*(rig.true_xy_mm() - (x, y))) * 1e3 <= res.tolerance_um
