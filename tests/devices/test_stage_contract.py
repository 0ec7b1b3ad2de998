"""One conformance suite for every Stage backend (simulated, NI-DAQmx on a fake task,
GRBL on a fake controller behind a pty, and GRBL on the real GRBL 1.1h firmware: see
grbl_firmware.py; that one skips, saying why, without gcc or the firmware's sources)."""

import numpy as np
import pytest

from spiralpos.devices.simulators import SimAxis, SimStage
from spiralpos.devices.stages.daqmx import DaqStage
from spiralpos.devices.stages.grbl import GrblStage
from spiralpos.errors import ConfigError, DeviceError, DeviceTimeoutError, LimitError

from fakes import FakeDaqTask, FakeGrbl

LIMITS = ((-2000, 2000), (-2000, 2000))


def _sim():
    st = SimStage(
        (SimAxis(steps_per_mm=250.0), SimAxis(steps_per_mm=250.0)),
        rng=np.random.default_rng(0),
        start_mm=(0.0, 0.0),
        limits_steps=LIMITS,
        step_rate_hz=1000.0,
        realtime=True,
        settle_s=0.0,
    )
    return st, None, lambda: st.steps_commanded[0] + st.steps_commanded[1]


def _daq():
    tasks = []

    def factory(device, lines):
        tasks.append(FakeDaqTask(device, lines))
        return tasks[-1]

    st = DaqStage(
        "Dev1", mode="half", step_rate_hz=1000.0, limits_steps=LIMITS, steps_per_mm=(250.0, 250.0), task_factory=factory
    )
    return st, None, lambda: len(tasks[0].writes)


def _grbl():
    fake = FakeGrbl(steps_per_mm=(250.0, 250.0), max_rate=(60.0, 60.0), move_s=0.3)
    st = GrblStage(fake.port, startup_s=0.5, limits_steps=LIMITS)
    return st, fake, lambda: len(fake.lines)


_FIRMWARE = {}


def _grbl_firmware():
    """The real firmware, one board for the module (it boots in about 2 s); each test's
    stage starts its counters at 0 wherever the machine is."""
    from grbl_firmware import start

    if "g" not in _FIRMWARE:
        import tempfile

        g = start(tempfile.mkdtemp(prefix="spiralpos-contract-"))
        _FIRMWARE["g"] = g
        st = GrblStage(g.port, startup_s=2.5)
        for ln in ("$120=500", "$121=500"):  # fast acceleration: short tests
            st._command(ln)
        st.close()
    g = _FIRMWARE["g"]
    st = GrblStage(g.port, startup_s=2.5, limits_steps=LIMITS)
    st.set_position_steps(0, 0)  # the limits are the counters': around wherever it is now
    n0 = len(g.log)
    return st, None, lambda: sum(b.count(b"\n") for _, d, b in g.log[n0:] if d == "H>G")


BACKENDS = {"sim": _sim, "daq": _daq, "grbl": _grbl, "grbl-firmware": _grbl_firmware}


@pytest.fixture(scope="module", autouse=True)
def _close_firmware():
    yield
    g = _FIRMWARE.pop("g", None)
    if g is not None:
        g.close()


@pytest.fixture(params=[pytest.param(k, marks=pytest.mark.firmware) if k == "grbl-firmware" else k for k in BACKENDS])
def stage(request):
    if request.param == "grbl-firmware":
        from grbl_firmware import firmware_or_skip

        firmware_or_skip()
    st, fake, activity = BACKENDS[request.param]()
    st.activity = activity
    yield st
    st.close()
    if fake is not None:
        fake.close()


def test_starts_disabled_at_zero_and_refuses_to_move(stage):
    assert stage.position_steps() == (0, 0)
    assert not stage.enabled
    with pytest.raises(DeviceError, match="disabled"):
        stage.move_by_steps(10, 0)


def test_move_returns_a_status_that_can_be_waited_on(stage):
    stage.enable()
    st = stage.move_by_steps(40, -25)
    st.wait(5.0)
    assert st.done and st.success
    assert stage.position_steps() == (40, -25)
    st = stage.move_to_steps(-10, 5)
    st.wait(5.0)
    assert stage.position_steps() == (-10, 5)


def test_limits_are_checked_before_anything_moves(stage):
    stage.enable()
    before = stage.activity()
    for target in [(2001, 0), (0, -2001), (5000, 5000)]:
        with pytest.raises(LimitError, match="nothing moved"):
            stage.move_to_steps(*target)
    with pytest.raises(ValueError):  # LimitError is a ValueError
        stage.move_by_steps(0, 2500)
    assert stage.activity() == before
    assert stage.position_steps() == (0, 0)
    assert stage.limits_steps == LIMITS


@pytest.mark.parametrize("bad", [1.5, float("nan"), float("inf"), "3", None, True])
def test_non_integer_steps_are_config_errors(stage, bad):
    stage.enable()
    with pytest.raises(ConfigError):
        stage.move_by_steps(bad, 0)
    with pytest.raises(ConfigError):
        stage.move_to_steps(0, bad)


def test_wait_times_out_then_stop_ends_the_move(stage):
    stage.enable()
    st = stage.move_to_steps(1500, 0)
    with pytest.raises(DeviceTimeoutError):
        st.wait(0.01)
    stage.stop()
    with pytest.raises(DeviceError, match="stopped"):
        st.wait(2.0)
    x, y = stage.position_steps()
    assert 0 <= x < 1500 and y == 0
    assert not stage.moving
    # It can move again after a stop.
    stage.move_to_steps(x + 10, 0).wait(5.0)
    assert stage.position_steps() == (x + 10, 0)


def test_one_move_at_a_time(stage):
    stage.enable()
    _move = stage.move_to_steps(1500, 0)  # still running while the second is refused
    with pytest.raises(DeviceError, match="already running"):
        stage.move_to_steps(0, 10)
    stage.stop()


def test_set_position_re_references_without_moving(stage):
    stage.enable()
    stage.move_by_steps(20, 20).wait(5.0)
    before = stage.activity()
    stage.set_position_steps(100, -100)
    assert stage.position_steps() == (100, -100)
    stage.move_by_steps(-5, 5).wait(5.0)
    assert stage.position_steps() == (95, -95)
    assert stage.activity() > before


def test_disable_and_close_are_safe_twice(stage):
    stage.enable()
    stage.disable()
    stage.disable()
    assert not stage.enabled
    stage.close()
    stage.close()
