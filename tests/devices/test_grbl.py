"""The GRBL backend against a fake controller on a pty: the exact bytes."""

import time

import pytest

from spiralpos.devices.stages.grbl import GrblStage, parse_status
from spiralpos.errors import DeviceError, DeviceTimeoutError

from fakes import FakeGrbl


@pytest.fixture
def grbl():
    fake = FakeGrbl(steps_per_mm=(400.0, 200.0), max_rate=(300.0, 600.0), move_s=0.05)
    yield fake
    fake.close()


def test_connect_and_move_bytes(grbl):
    st = GrblStage(grbl.port, startup_s=0.5, limits_steps=((-4000, 4000), (-4000, 4000)))
    assert st.steps_per_mm == (400.0, 200.0)
    assert st.feed_mm_per_min == 300.0
    st.enable()
    st.move_to_steps(800, -100).wait(2)
    assert st.position_steps() == (800, -100)
    lines = bytes(grbl.received).replace(b"?", b"")
    assert lines == b"\r\n\r\n$$\nG21 G90 G94\nG1 X2.0000 Y-0.5000 F300\n"
    st.set_position_steps(0, 0)  # our offset only: the next line keeps GRBL's coordinates
    st.move_by_steps(4, 0).wait(2)
    assert grbl.lines[-1] == "G1 X2.0100 Y-0.5000 F300"
    st.close()


def test_stop_sends_feed_hold_then_reset(grbl):
    grbl.move_s = 1.0
    st = GrblStage(grbl.port, startup_s=0.5, limits_steps=((-4000, 4000), (-4000, 4000)))
    st.enable()
    s = st.move_to_steps(4000, 0)
    time.sleep(0.1)
    st.stop()
    with pytest.raises(DeviceError, match="stopped"):
        s.wait(1)
    tail = bytes(grbl.received).replace(b"?", b"")
    assert tail.endswith(b"G1 X10.0000 Y0.0000 F300\n!\x18")
    x, _ = st.position_steps()
    assert 0 < x < 4000
    st.close()


def test_a_port_that_does_not_answer_times_out_with_one_line():
    fake = FakeGrbl(mute=True)
    try:
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError) as ei:
            GrblStage(fake.port, startup_s=0.1, timeout_s=0.3)
        assert time.monotonic() - t0 < 3.0
        assert "no answer" in str(ei.value) and "\n" not in str(ei.value)
    finally:
        fake.close()


def test_a_missing_port_is_a_device_error():
    with pytest.raises(DeviceError, match="can not open serial port"):
        GrblStage("/dev/spiralpos-no-such-port")


def test_refused_line_is_a_device_error(grbl):
    st = GrblStage(grbl.port, startup_s=0.5)
    with pytest.raises(DeviceError, match="error:20"):
        st._command("M3 S1000")
    st.close()


def test_loop_url_without_grbl_times_out():
    # loop:// echoes what is written: no 'ok' ever comes back.
    with pytest.raises(DeviceTimeoutError):
        GrblStage("loop://", startup_s=0.05, timeout_s=0.2)


@pytest.mark.parametrize("line, want", [
    ("<Idle|MPos:1.000,-2.500,0.000|FS:0,0>", ("Idle", 1.0, -2.5)),
    ("<Run|MPos:0.100,0.200,0.000|FS:500,0|WCO:0.000,0.000,0.000>", ("Run", 0.1, 0.2)),
    ("<Idle,MPos:5.000,6.000,0.000,WPos:5.000,6.000,0.000>", ("Idle", 5.0, 6.0)),
    ("ok", None)])
def test_parse_status(line, want):
    assert parse_status(line) == want
