"""The NI-DAQmx backend against a recording fake task: the exact line states."""

import pytest

from spiralpos.devices.stages.daqmx import DEFAULT_LINES, FULL_STEP, HALF_STEP, DaqStage, open_daq_task
from spiralpos.errors import ConfigError, DeviceError

from fakes import FakeDaqTask


def _stage(mode):
    box = {}

    def factory(device, lines):
        box["task"] = FakeDaqTask(device, lines)
        return box["task"]

    st = DaqStage("Dev7", mode=mode, step_rate_hz=2000.0, limits_steps=((-100, 100), (-100, 100)), task_factory=factory)
    return st, box["task"]


def _bits(s):
    return tuple(c == "1" for c in s)


def test_lines_of_the_usb6001_pin_map():
    st, task = _stage("full")
    assert task.device == "Dev7" and task.lines == DEFAULT_LINES
    assert task.writes == [(False,) * 10]  # released at connect


def test_full_step_sequence_exact():
    st, task = _stage("full")
    st.enable()
    st.move_by_steps(3, 0).wait(2)
    st.move_by_steps(-2, 0).wait(2)
    x = [w[0:4] for w in task.writes[1:]]
    assert x == [_bits(s) for s in ("1010", "0110", "0101", "1001", "0101", "0110")]
    assert all(w[4:8] == _bits("1010") and w[8:] == (True, True) for w in task.writes[1:])
    assert st.position_steps() == (1, 0)


def test_half_step_sequence_exact_and_both_axes_interleaved():
    st, task = _stage("half")
    st.enable()
    st.move_by_steps(4, -2).wait(2)
    got = [(w[0:4], w[4:8]) for w in task.writes[2:]]
    # x walks forward one half step per tick; y (half as far, backwards) on every second tick
    xs = [_bits(s) for s in ("1010", "0010", "0110", "0100")]
    ys = [_bits(s) for s in ("1000", "1001", "1001", "0001")]
    assert got == list(zip(xs, ys))
    assert st.position_steps() == (4, -2)


def test_sequences_are_valid_two_phase_tables():
    for seq in (FULL_STEP, HALF_STEP):
        for a in seq:  # never both ends of a coil high (a short through the bridge)
            assert not (a[0] and a[1]) and not (a[2] and a[3])
        for a, b in zip(seq, seq[1:] + seq[:1]):  # one input changes... or two in full step
            assert 1 <= sum(x != y for x, y in zip(a, b)) <= 2


def test_coils_released_on_stop_disable_and_close():
    st, task = _stage("half")
    st.enable()
    st.move_by_steps(2, 2).wait(2)
    st.stop()
    assert task.writes[-1] == (False,) * 10
    st.enable()
    st.disable()
    assert task.writes[-1] == (False,) * 10
    st.close()
    assert task.closed and task.writes[-1] == (False,) * 10


def test_a_failing_write_fails_the_move():
    st, task = _stage("half")
    st.enable()
    task.fail = True
    s = st.move_by_steps(5, 0)
    with pytest.raises(DeviceError, match="write failed"):
        s.wait(2)


def test_missing_driver_is_one_clear_device_error():
    # nidaqmx imports without NI's driver, but System.local() raises DaqNotFoundError.
    with pytest.raises(DeviceError) as ei:
        open_daq_task("Dev1", DEFAULT_LINES)
    msg = str(ei.value)
    assert "\n" not in msg and ("driver" in msg or "not found" in msg)


@pytest.mark.parametrize(
    "kw", [{"mode": "quarter"}, {"step_rate_hz": 0}, {"step_rate_hz": 1e6}, {"lines": DEFAULT_LINES[:9]}]
)
def test_bad_parameters(kw):
    with pytest.raises(ConfigError):
        DaqStage("Dev1", task_factory=FakeDaqTask, **kw)


def test_unknown_device_name_lists_the_present_ones(monkeypatch):
    import types

    import nidaqmx.system

    fake_system = types.SimpleNamespace(
        devices=[types.SimpleNamespace(name="Dev1"), types.SimpleNamespace(name="Dev2")]
    )
    monkeypatch.setattr(nidaqmx.system.System, "local", staticmethod(lambda: fake_system))
    with pytest.raises(DeviceError, match=r"'Dev9' not found; present: Dev1, Dev2"):
        open_daq_task("Dev9", DEFAULT_LINES)
