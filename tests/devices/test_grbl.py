"""The GRBL backend against the protocol fake on a pty: the exact bytes, and each of the
firmware behaviours of issue 25 (the same cases run against the real firmware in
test_grbl_firmware.py)."""

import math

import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.devices.stages.grbl import GrblReport, GrblStage, parse_status
from spiralpos.errors import ConfigError, DeviceError, DeviceTimeoutError, LimitError

from fakes import FakeGrbl

LIM = ((-4000, 4000), (-4000, 4000))


@pytest.fixture
def grbl():
    fake = FakeGrbl(steps_per_mm=(400.0, 200.0), max_rate=(300.0, 600.0), move_s=0.05)
    yield fake
    fake.close()


def _fake(**kw):
    kw.setdefault("move_s", 0.05)
    return FakeGrbl(**kw)


def _host_bytes(fake):
    return bytes(fake.received).replace(b"?", b"")


def test_connect_and_move_bytes(grbl):
    st = GrblStage(grbl.port, startup_s=0.5, limits_steps=LIM)
    assert st.steps_per_mm == (400.0, 200.0)
    assert st.feed_mm_per_min == 300.0 and st.version == "1.1h.20190830:"
    st.enable()
    st.move_to_steps(800, -100).wait(2)
    assert st.position_steps() == (800, -100)
    assert _host_bytes(grbl) == (b"\r\n\r\n$I\n$$\n$#\n$G\nG21 G90 G94\nG53 G1 X2.0000 Y-0.5000 F300\n")
    st.set_position_steps(0, 0)  # our offset only: the next line keeps GRBL's coordinates
    st.move_by_steps(4, 0).wait(2)
    assert grbl.lines[-1] == "G53 G1 X2.0100 Y-0.5000 F300"
    st.close()


def test_stop_waits_for_hold_0_before_the_reset_and_raises_no_alarm():
    fake = _fake(move_s=5.0, decel_polls=3)
    try:
        st = GrblStage(fake.port, startup_s=0.5, limits_steps=LIM)
        st.enable()
        s = st.move_to_steps(4000, 0)
        st.stop()
        with pytest.raises(DeviceError, match="stopped"):
            s.wait(1)
        raw = bytes(fake.received)
        tail = raw[raw.index(b"!") :]
        # the reset only after the reports went Hold:1, Hold:1, Hold:1, Hold:0
        assert tail.startswith(b"!????\x18")
        assert fake.state == "Idle" and fake.resets == 1 and st.alarm is None
        assert _host_bytes(fake).endswith(b"G53 G1 X16.0000 Y0.0000 F500\n!\x18G21 G90 G94\n")
        x, _ = st.position_steps()
        fake.move_s = 0.05
        st.move_to_steps(x + 10, 0).wait(2)  # not locked: it moves again
        assert st.position_steps() == (x + 10, 0)
        st.close()
    finally:
        fake.close()


def test_stop_when_idle_sends_nothing(grbl):
    st = GrblStage(grbl.port, startup_s=0.5, limits_steps=LIM)
    st.enable()
    st.move_to_steps(40, 0).wait(2)
    n = len(_host_bytes(grbl))
    st.stop()
    assert len(_host_bytes(grbl)) == n and grbl.resets == 0  # no '!' left in Hold:0


def test_a_hold_that_never_completes_is_reported_and_the_stage_stays_locked():
    fake = _fake(move_s=5.0, decel_polls=10_000)
    try:
        st = GrblStage(fake.port, startup_s=0.5, timeout_s=0.5, limits_steps=LIM)
        st.enable()
        s = st.move_to_steps(4000, 0)
        with pytest.raises(DeviceError, match=r"ALARM:3 \(reset while in motion.*unlock\(\)"):
            st.stop()
        assert s.done and not s.success
        with pytest.raises(DeviceError, match=r"error:9.*unlock"):
            st.move_to_steps(-1000, 0)
        st.unlock()  # $X only on request
        assert fake.lines[-3:] == ["$X", "G21 G90 G94", fake.lines[-1]] or "$X" in fake.lines
        x, _ = st.position_steps()
        fake.move_s = 0.05
        st.move_to_steps(x - 10, 0).wait(2)
        st.close()
    finally:
        fake.close()


def test_a_homing_locked_board_fails_with_the_hint_or_homes_on_request():
    fake = _fake(settings={22: 1})
    try:
        with pytest.raises(DeviceError) as ei:
            GrblStage(fake.port, startup_s=0.3)
        msg = str(ei.value)
        assert "$22=1" in msg and "home=True" in msg and "unlock=True" in msg
        assert "\n" not in msg
    finally:
        fake.close()
    fake = _fake(settings={22: 1}, reset_on_open=True)
    try:
        with pytest.raises(DeviceError) as ei:
            GrblStage(fake.port, startup_s=1.0)
        assert "[MSG:'$H'|'$X' to unlock]" in str(ei.value)  # the hint is kept, not flushed
    finally:
        fake.close()
    fake = _fake(settings={22: 1})
    try:
        st = GrblStage(fake.port, startup_s=0.3, home=True, limits_steps=LIM)
        assert "$H" in fake.lines and "$X" not in fake.lines
        assert st.position_steps() == (-250, -250)  # pulled off at -1 mm (250 steps/mm)
        st.close()
    finally:
        fake.close()
    fake = _fake(settings={22: 1}, home_ok=False)
    try:
        with pytest.raises(DeviceError, match=r"homing \(\$H\) failed.*ALARM:9"):
            GrblStage(fake.port, startup_s=0.3, home=True)
    finally:
        fake.close()
    fake = _fake(settings={22: 1})
    try:
        st = GrblStage(fake.port, startup_s=0.3, unlock=True, limits_steps=LIM)
        assert "$X" in fake.lines and "$H" not in fake.lines
        st.close()
    finally:
        fake.close()


def test_grbl_soft_limits_mean_negative_machine_space():
    fake = _fake(settings={20: 1, 130: 60.0, 131: 45.0}, steps_per_mm=(250.0, 250.0))
    try:
        st = GrblStage(fake.port, startup_s=0.3)
        assert st.limits_steps == ((-14997, -3), (-11247, -3))
        st.enable()
        n = len(fake.lines)
        with pytest.raises(LimitError, match="nothing moved"):
            st.move_to_steps(250, -250)  # +1 mm: GRBL would raise ALARM:2
        assert len(fake.lines) == n
        st.move_to_steps(-2500, -2500).wait(2)
        assert fake.pos == pytest.approx([-10.0, -10.0]) and fake.state == "Idle"
        st.close()
        with pytest.raises(ConfigError, match="soft-limit space"):
            GrblStage(fake.port, startup_s=0.3, limits_steps=((0, 12500), (0, 12500)))
    finally:
        fake.close()


def test_moves_are_in_machine_coordinates_whatever_g54_says():
    fake = _fake(g54=(5.0, 0.0), steps_per_mm=(250.0, 250.0))
    try:
        st = GrblStage(fake.port, startup_s=0.3, limits_steps=LIM)
        st.enable()
        st.move_to_steps(400, 0).wait(2)
        assert fake.pos == pytest.approx([1.6, 0.0])  # was MPos 6.6 mm, reported success
        assert st.position_steps() == (400, 0)
        st.close()
    finally:
        fake.close()


@pytest.mark.parametrize(
    "settings_, g54", [({10: 0}, (5.0, -2.0)), ({13: 1}, (0.0, 0.0)), ({10: 0, 13: 1}, (5.0, -2.0))]
)
def test_wpos_and_inch_reports_are_read_as_machine_mm(settings_, g54):
    fake = _fake(settings=settings_, g54=g54, steps_per_mm=(250.0, 250.0))
    try:
        st = GrblStage(fake.port, startup_s=0.3, limits_steps=LIM)
        assert st.reports_mpos == (settings_.get(10, 1) == 1)
        assert st.report_inches == (settings_.get(13, 0) == 1)
        st.enable()
        st.move_to_steps(254, -100).wait(2)  # 1.016 mm: 0.04 in
        assert fake.pos == pytest.approx([1.016, -0.4])
        assert st.position_steps() == (254, -100)
        st.close()
    finally:
        fake.close()


def test_feed_keeps_its_decimals_and_f0_is_refused_before_connecting():
    fake = _fake()
    try:
        st = GrblStage(fake.port, startup_s=0.3, limits_steps=LIM, feed_mm_per_min=0.25, timeout_s=2.0)
        st.enable()
        st.move_to_steps(1, 0).wait(3)
        assert fake.lines[-1] == "G53 G1 X0.0040 Y0.0000 F0.25"  # was F0: error:22
        st.close()
        with pytest.raises(ConfigError, match="F0"):
            GrblStage(fake.port, startup_s=0.3, limits_steps=LIM, feed_mm_per_min=0.0001)
    finally:
        fake.close()


@pytest.mark.parametrize("kind", ["drop", "garble"])
def test_one_lost_or_garbled_report_is_polled_again(kind):
    # polls 0..2 are at connect; 4 and 5 are during the move
    fake = _fake(**{f"{kind}_polls": {4}})
    try:
        st = GrblStage(fake.port, startup_s=0.3, limits_steps=LIM, poll_timeout_s=0.2)
        st.enable()
        st.move_to_steps(100, 0).wait(5)
        assert st.position_steps() == (100, 0) and st.polls_resent == 1
        st.close()
    finally:
        fake.close()


def test_late_oks_of_a_booting_board_are_not_taken_for_answers():
    fake = _fake(wake_ok_delay_s=0.4, steps_per_mm=(400.0, 200.0))
    try:
        st = GrblStage(fake.port, startup_s=0.3, limits_steps=LIM)
        assert st.steps_per_mm == (400.0, 200.0)  # was: "$$ gave no $100/$101"
        st.close()
    finally:
        fake.close()


def test_a_port_that_does_not_answer_times_out_with_one_line():
    fake = FakeGrbl(mute=True)
    try:
        with pytest.raises(DeviceTimeoutError) as ei:
            GrblStage(fake.port, startup_s=0.1, timeout_s=0.3)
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


@pytest.mark.parametrize(
    "line, want",
    [
        ("<Idle|MPos:1.000,-2.500,0.000|FS:0,0>", GrblReport("Idle", None, 1.0, -2.5, "MPos")),
        (
            "<Run|MPos:0.100,0.200,0.000|FS:500,0|WCO:0.000,0.000,0.000>",
            GrblReport("Run", None, 0.1, 0.2, "MPos", (0.0, 0.0)),
        ),
        ("<Hold:1|MPos:-0.292,-0.292,0.000|FS:127,0|Pn:PXYZRHS>", GrblReport("Hold", 1, -0.292, -0.292, "MPos")),
        (
            "<Hold:0|WPos:-0.1969,0.0000,0.0000|FS:0.0,0|WCO:0.1969,0.0000,0.0000>",
            GrblReport("Hold", 0, -0.1969, 0.0, "WPos", (0.1969, 0.0)),
        ),
        ("<Idle,MPos:5.000,6.000,0.000,WPos:5.000,6.000,0.000>", GrblReport("Idle", None, 5.0, 6.0, "MPos")),
        ("<Idle|MPos:1.0", None),
        ("<Idle|MPos:1..0,2,3>", None),
        ("ok", None),
    ],
)
def test_parse_status(line, want):
    assert parse_status(line) == want
    if want is not None:
        assert want.full_state == (want.state if want.sub is None else f"{want.state}:{want.sub}")


@given(st.text(max_size=80))
@settings(max_examples=200, deadline=None)
def test_parse_status_never_raises(text):
    r = parse_status(text)
    assert r is None or all(math.isfinite(v) for v in (r.x, r.y))
