"""The loop can not be talked past its limits, and halt means halt (issue 25, motion safety).

Each test replays one of the issue's probes on the simulated rig: a fix that lies (3 mm
off near the y soft limit, x = 1e6 mm, stuck at (44, 60)), a halt from another thread,
and hypothesis-drawn lies of any size.  Before the gate every one of them moved the
carriage (to y = 44.9 mm, or a command of 4.1e9 steps); now none does.
"""

import dataclasses
import math
import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from spiralpos.control import ControlError, Controller
from spiralpos.control.rig import Y_SOFT_LIMIT_MM

from control_rig import make


class Lying:
    """Wraps a locator: calls listed in ``bad`` (1-based) get ``offset`` (mm) added,
    or the fix replaced by ``stuck`` (x, y)."""

    def __init__(self, good, *, offset=(0.0, 0.0), bad=(), stuck=None, every_after=None):
        self.good, self.offset, self.bad, self.stuck = good, offset, set(bad), stuck
        self.every_after = every_after
        self.calls = 0

    def __call__(self, frame, prior=None):
        self.calls += 1
        f = self.good(frame, prior)
        lie = self.calls in self.bad or (self.every_after is not None and self.calls > self.every_after)
        if not lie or f.status != "ok":
            return f
        if self.stuck is not None:
            return dataclasses.replace(f, x_mm=self.stuck[0], y_mm=self.stuck[1])
        return dataclasses.replace(f, x_mm=f.x_mm + self.offset[0], y_mm=f.y_mm + self.offset[1])


def _true_stage_mm(rig):
    return np.array(rig.stage.true_position_mm())


def _limits_mm(rig):
    return [
        (lo / a.true_steps_per_mm, hi / a.true_steps_per_mm)
        for (lo, hi), a in zip(rig.stage.limits_steps, rig.stage.axes)
    ]


def _assert_inside(rig, slack_mm=0.03):
    for v, (lo, hi) in zip(_true_stage_mm(rig), _limits_mm(rig)):
        assert lo - slack_mm <= v <= hi + slack_mm


def _commands_inside(rig, trace):
    lims = rig.stage.limits_steps
    for rec in trace:
        for k, (c, d) in enumerate(((rec.counter_x, rec.command_x), (rec.counter_y, rec.command_y))):
            assert lims[k][0] <= c + d <= lims[k][1]


def test_one_fix_3_mm_off_near_the_y_limit_is_regrabbed_not_trusted(clean_rig):
    rig, ctl = clean_rig
    ctl.move_to(40.0, 40.0)
    y_hi = _limits_mm(rig)[1][1]
    # The next move's second fix (after the first command) says y is 3 mm lower than it is.
    ctl.fixes.locate = Lying(ctl.fixes.locate, offset=(0.0, -3.0), bad={2})
    res = ctl.move_to(40.0, 41.5)
    assert res.success
    assert ctl.fixes_refused == 1
    assert np.hypot(*(rig.true_xy_mm() - (40.0, 41.5))) * 1e3 <= res.tolerance_um
    assert _true_stage_mm(rig)[1] <= y_hi
    _commands_inside(rig, res.trace)


def test_a_fix_that_stays_3_mm_off_is_refused_and_the_counters_kept(clean_rig):
    rig, ctl = clean_rig
    ctl.move_to(40.0, 40.0)
    counters = rig.stage.position_steps()
    cmd = list(rig.stage.steps_commanded)
    ctl.fixes.locate = Lying(ctl.fixes.locate, offset=(0.0, -3.0), every_after=0)
    with pytest.raises(ControlError) as ei:
        ctl.move_to(40.0, 41.9)
    assert ei.value.cause == "inconsistent_fix"
    assert "3.0000 mm from where the counters put the camera" in str(ei.value)
    assert rig.stage.steps_commanded == cmd  # nothing went out
    assert rig.stage.position_steps() == counters  # and the counters did not move
    assert _true_stage_mm(rig)[1] < Y_SOFT_LIMIT_MM


def test_a_fix_at_x_1e6_mm_sends_no_command(clean_rig):
    rig, ctl = clean_rig
    ctl.fixes.locate = Lying(ctl.fixes.locate, offset=(1e6, 0.0), every_after=0)
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 20.0)
    assert ei.value.cause == "inconsistent_fix"
    assert rig.stage.steps_commanded == [0, 0] and rig.stage.steps_blocked == [0, 0]


def test_a_fix_at_x_1e6_mm_mid_move_stops_after_the_command_in_flight(clean_rig):
    rig, ctl = clean_rig
    ctl.fixes.locate = Lying(ctl.fixes.locate, offset=(1e6, 0.0), every_after=1)
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 20.0)
    # x did not follow by the fix's account: named a stall, or the lie refused; either way
    # the one command in flight was the last
    assert ei.value.cause in ("inconsistent_fix", "stalled_axis") and ei.value.result.iterations == 1
    assert max(abs(r.command_x) for r in ei.value.result.trace) < 50 * 4096
    assert rig.stage.steps_blocked == [0, 0]
    _assert_inside(rig)


def test_a_fix_stuck_at_44_60_never_drives_into_an_end_stop(clean_rig):
    rig, ctl = clean_rig
    ctl.fixes.locate = Lying(ctl.fixes.locate, stuck=(44.0, 60.0), every_after=0)
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 20.0)
    assert ei.value.cause == "inconsistent_fix"
    assert rig.stage.steps_commanded == [0, 0]
    # Stuck after a good first fix: one command, then the stall is named (it was two
    # 50 mm commands into the end stop).
    rig2, ctl2 = make(11, calibrate=False)
    ctl2.fixes.locate = Lying(ctl2.fixes.locate, stuck=(44.0, 24.0), every_after=1)
    with pytest.raises(ControlError) as ei:
        ctl2.move_to(30.0, 30.0)
    assert ei.value.cause in ("stalled_axis", "inconsistent_fix")
    assert ei.value.result.iterations == 1
    assert rig2.stage.steps_blocked == [0, 0]
    _assert_inside(rig2)


def test_commands_are_bounded_in_length(clean_rig):
    rig, _ = clean_rig
    ctl = Controller(
        rig.stage, rig.camera, rig.locate, rig.true_calibration(), clock=rig.clock, max_command_steps=4096
    )  # 1 mm per command at most
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 21.0)
    assert ei.value.cause == "command_bound"
    assert rig.stage.steps_commanded == [0, 0]


def test_halt_from_another_thread_sends_no_further_command(clean_rig):
    rig, ctl = clean_rig
    good = ctl.fixes.locate
    sent_at_halt = {}

    def halting(frame, prior=None):
        if halting.calls == 1:  # during the fix after the first command
            t = threading.Thread(target=ctl.halt)
            t.start()
            t.join()
            sent_at_halt["n"] = list(rig.stage.steps_commanded)
        halting.calls += 1
        return good(frame, prior)

    halting.calls = 0
    ctl.fixes.locate = halting
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 30.0)
    assert ei.value.cause == "halted"
    assert rig.stage.steps_commanded == sent_at_halt["n"]  # not one command after it
    assert ei.value.result.iterations == 1


def test_a_cancelled_move_never_starts(clean_rig):
    rig, ctl = clean_rig
    cancel = threading.Event()
    cancel.set()
    frames = rig.camera._index
    with pytest.raises(ControlError) as ei:
        ctl.move_to(30.0, 30.0, cancel=cancel)
    assert ei.value.cause == "halted" and ei.value.result.iterations == 0
    assert rig.stage.steps_commanded == [0, 0] and rig.camera._index == frames


def test_reference_from_fixes_needs_fixes_that_agree(clean_rig):
    rig, ctl = clean_rig
    ctl.fixes.locate = Lying(ctl.fixes.locate, offset=(2.0, 0.0), bad={2})
    before = rig.stage.position_steps()
    with pytest.raises(ControlError) as ei:
        ctl.reference_from_fixes(3)
    assert ei.value.cause == "inconsistent_fix" and rig.stage.position_steps() == before


@given(
    lies=st.lists(
        st.tuples(st.integers(1, 12), st.floats(0.1, 1e6), st.floats(0, 2 * math.pi)), min_size=1, max_size=4
    ),
    target=st.tuples(st.floats(0.1, 0.9), st.floats(0.1, 0.9)),
)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_no_lie_of_any_size_moves_the_carriage_outside_its_limits(lies, target):
    rig, ctl = make(13, calibrate=False, missed_step_probability=0.02, backlash_um=3.0)
    box = ctl.reachable_box_mm(0)
    lo, hi = box.min(0), box.max(0)
    tx, ty = lo + np.array(target) * (hi - lo)
    offsets = {i: (r * math.cos(a), r * math.sin(a)) for i, r, a in lies}
    good = ctl.fixes.locate
    calls = {"n": 0}

    def lying(frame, prior=None):
        calls["n"] += 1
        f = good(frame, prior)
        d = offsets.get(calls["n"])
        if d is None or f.status != "ok":
            return f
        return dataclasses.replace(f, x_mm=f.x_mm + d[0], y_mm=f.y_mm + d[1])

    ctl.fixes.locate = lying
    try:
        res = ctl.move_to(tx, ty)
    except ControlError as exc:
        assert exc.cause in ("inconsistent_fix", "stalled_axis")
        res = exc.result
    else:
        # every lie is larger than the gate: an 'ok' is a true 'ok'
        assert np.hypot(*(rig.true_xy_mm() - (tx, ty))) * 1e3 <= res.tolerance_um
    _commands_inside(rig, res.trace)
    _assert_inside(rig)
    assert rig.stage.steps_blocked == [0, 0]


def test_the_gate_is_sized_from_the_calibrations_uncertainty(clean_rig):
    rig, _ = clean_rig
    cal = rig.true_calibration()
    loose = dataclasses.replace(cal, origin_sigma_mm=0.01, scale_sigma=0.01)
    a = Controller(rig.stage, rig.camera, rig.locate, cal, clock=rig.clock)
    b = Controller(rig.stage, rig.camera, rig.locate, loose, clock=rig.clock)
    travel = (4096 * 10, 0)  # 10 mm since the last consistent fix
    assert b.gate_mm(travel_steps=(0, 0)) - a.gate_mm(travel_steps=(0, 0)) == pytest.approx(5 * 0.01)
    assert b.gate_mm(travel_steps=travel) - b.gate_mm(travel_steps=(0, 0)) == pytest.approx(
        (0.1 + 5 * 0.01) * 10, rel=1e-3
    )
    assert a.gate_mm() < 0.3 < 3.0  # a fix 3 mm off never passes
