"""Physics of the simulated stage: missed steps, backlash, end stops, power cycle."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.devices.simulators import Mount, SimAxis, SimStage
from spiralpos.errors import ConfigError


def _stage(rng, **kw):
    ax = SimAxis(steps_per_mm=1000.0, **kw)
    s = SimStage((ax, ax), rng=rng, start_mm=(10.0, 10.0))
    s.enable()
    return s


def test_backlash_lost_on_reversal_only(rng):
    s = _stage(rng, backlash_mm=0.004)
    s.move_by_steps(100, 0).wait(1)
    x0 = s.true_position_mm()[0]
    s.move_by_steps(100, 0).wait(1)
    assert s.true_position_mm()[0] - x0 == pytest.approx(0.100, abs=1e-12)
    s.move_by_steps(-100, 0).wait(1)
    # the first 4 um of the reversal take up the play
    assert x0 + 0.100 - s.true_position_mm()[0] == pytest.approx(0.096, abs=1e-12)


def test_missed_steps_follow_the_probability(rng):
    s = _stage(rng, missed_step_probability=0.05)
    s.move_by_steps(20000, 0).wait(1)
    moved_steps = (s.true_position_mm()[0] - 10.0) * 1000.0
    assert s.position_steps()[0] == 30000  # the counter counts commands
    assert 20000 * 0.94 < moved_steps < 20000 * 0.96
    assert s.steps_missed[0] == pytest.approx(20000 - moved_steps, abs=1e-6)


def test_end_stop_blocks_the_carriage(rng):
    s = SimStage(
        (SimAxis(steps_per_mm=1000.0), SimAxis(steps_per_mm=1000.0)),
        rng=rng,
        start_mm=(49.0, 0.0),
        limits_steps=((0, 60000), (0, 50000)),
    )
    s.enable()
    s.move_by_steps(5000, 0).wait(1)
    assert s.true_position_mm()[0] == 50.0 and s.steps_blocked[0] == 4000


def test_power_cycle_loses_the_counters_not_the_carriage(rng):
    s = _stage(rng)
    s.move_by_steps(1234, 0).wait(1)
    where = s.true_position_mm()
    s.power_cycle()
    assert s.position_steps() == (0, 0) and not s.enabled
    assert s.true_position_mm() == where


def test_stepping_faster_than_the_motor_stalls(rng):
    ax = SimAxis(steps_per_mm=1000.0, max_step_rate_hz=500.0)
    s = SimStage((ax, ax), rng=rng, start_mm=(10.0, 10.0), step_rate_hz=800.0)
    s.enable()
    s.move_by_steps(100, 0).wait(1)
    assert s.true_position_mm()[0] == 10.0 and s.steps_missed[0] == 100


def test_moves_advance_the_simulated_clock(rng):
    s = _stage(rng)
    t0 = s.clock.now()
    s.move_by_steps(2000, 500).wait(1)
    assert s.clock.now() - t0 == pytest.approx(2000 / 1000.0 + s.settle_s)


def test_mount_round_trip():
    m = Mount(offset_mm=(10.0, 3.0), angle_rad=0.01, mirror_y=True)
    p = m.screen_mm((5.0, 7.0))
    assert np.allclose(m.carriage_mm(p), (5.0, 7.0))
    assert np.linalg.det(m.matrix) == pytest.approx(-1.0)


@given(p=st.one_of(st.floats(allow_nan=True), st.sampled_from([-0.1, 1.0, 2.0])))
@settings(max_examples=30, deadline=None)
def test_bad_probability_is_refused(p):
    if 0 <= p < 1:
        SimAxis(missed_step_probability=p)
    else:
        with pytest.raises(ConfigError):
            SimAxis(missed_step_probability=p)


def test_start_outside_the_stroke_is_refused(rng):
    with pytest.raises(ConfigError, match="stroke"):
        SimStage(rng=rng, start_mm=(51.0, 0.0))
