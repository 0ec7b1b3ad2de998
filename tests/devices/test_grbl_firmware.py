"""The GRBL driver against the real GRBL 1.1h firmware (grbl-sim, built with gcc here).

Each case of issue 25 that the fake once got wrong, on the firmware itself: stop without
ALARM:3, a homing-locked board, GRBL's negative soft-limit space, a stored G54 offset,
WPos and inch reports, feeds below 0.5 mm/min, the boot race and a board that resets on
open.  The simulator now and then drops a '?' answer or stalls (its README): a time-out
is retried once, a wrong answer never.  Skipped, with the reason, without gcc or the
sources in ../shared/grbl-sim.
"""

from __future__ import annotations

import itertools

import pytest
from grbl_firmware import firmware_or_skip, start

from spiralpos.devices.stages.grbl import GrblStage
from spiralpos.errors import DeviceError, DeviceTimeoutError, LimitError

pytestmark = pytest.mark.firmware

LIM = ((-5000, 5000), (-5000, 5000))
_n = itertools.count()
# The simulator boots slowly (2 s, 6 s with settings in its EEPROM): one board serves the
# tests that need no fresh power-up; each test first sets the settings it relies on
# (fast acceleration, 500 mm/s^2, except where a deceleration has to be watched).
DEFAULTS = [
    "$10=1",
    "$13=0",
    "$20=0",
    "$22=0",
    "G10 L2 P1 X0 Y0",
    "$120=500",
    "$121=500",
    "G53 G0 X0 Y0",
    "G4 P0.01",
]  # back at machine zero (G4 answers once it is there)


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    firmware_or_skip()
    made = {}

    def get(key, **kw):
        if key not in made:
            made[key] = start(tmp_path_factory.mktemp(f"grbl-{key}"), **kw)
        return made[key]

    yield get
    for g in made.values():
        g.close()


def configure(g, lines):
    """Settings and offsets written through the driver's own connection (kept in EEPROM).

    Set-up, not under test: a board found in Alarm is unlocked first (the simulator now and
    then boots into Alarm under load; the tests themselves connect without unlocking)."""
    st = GrblStage(g.port, startup_s=2.5, unlock=True)
    try:
        for ln in lines:
            st._command(ln, timeout_s=30.0)  # G4 answers when the way home is done
    finally:
        st.close()


def run(g, body, *, setup=(), **stage_kw):
    """body(log_start, stage) on board ``g``; one retry on a time-out only."""
    for attempt in (0, 1):
        i0 = len(g.log)
        if setup is not None:
            configure(g, list(DEFAULTS) + list(setup))
        i0 = len(g.log)
        st = None
        try:
            stage_kw.setdefault("startup_s", 2.5)
            st = GrblStage(g.port, **stage_kw)
            return body(i0, st)
        except DeviceTimeoutError:
            if attempt:
                g.dump(i0)  # shown by pytest with the failure
                raise
        except BaseException:
            g.dump(i0)
            raise
        finally:
            if st is not None:
                try:
                    st.close()
                except DeviceError:
                    pass


def _host(g, i0=0) -> bytes:
    return b"".join(b for _, d, b in g.log[i0:] if d == "H>G").replace(b"?", b"")


def _grbl(g, i0=0) -> bytes:
    return b"".join(b for _, d, b in g.log[i0:] if d == "G>H")


def test_connect_and_move_in_machine_coordinates(boards):
    g = boards("plain")

    def body(i0, st):
        assert st.steps_per_mm == (250.0, 250.0) and st.version.startswith("1.1h")
        st.enable()
        st.move_to_steps(500, -250).wait(10)
        assert st.position_steps() == (500, -250)
        rep = st.query_status()
        assert rep.full_state == "Idle" and (rep.x, rep.y) == (2.0, -1.0)
        assert _host(g, i0) == (b"\r\n\r\n$I\n$$\n$#\n$G\nG21 G90 G94\nG53 G1 X2.0000 Y-1.0000 F500\n")
        assert b"error" not in _grbl(g, i0) and b"ALARM" not in _grbl(g, i0)

    run(g, body, limits_steps=LIM)


def test_stop_mid_move_waits_for_hold_0_and_leaves_no_alarm(boards):
    g = boards("plain")

    def body(i0, st):
        st.enable()
        s = st.move_to_steps(5000, 0)  # 20 mm at 500 mm/min: 2.4 s
        for _ in range(500):  # bounded: a few polls at most
            if st.query_status().state == "Run":
                break
        else:
            raise DeviceTimeoutError("the move never started (a simulator stall): retried once")
        st.stop()
        with pytest.raises(DeviceError, match="stopped"):
            s.wait(1)
        log = g.log[i0:]
        i_hold = next(i for i, (_, d, b) in enumerate(log) if d == "H>G" and b"!" in b)
        i_reset = next(i for i, (_, d, b) in enumerate(log) if d == "H>G" and b"\x18" in b)
        reports = b"".join(b for _, d, b in log[i_hold:i_reset] if d == "G>H").split(b"\r\n")
        reports = [r for r in reports if r.startswith(b"<")]
        assert reports[-1].startswith(b"<Hold:0|")  # the reset only once the axes stood still
        assert any(r.startswith(b"<Hold:1|") for r in reports)
        assert b"ALARM" not in _grbl(g, i0) and st.alarm is None  # was ALARM:3, then error:9
        x, _ = st.position_steps()
        assert 0 < x < 5000
        st.move_to_steps(x - 100, 0).wait(10)  # not locked
        assert st.position_steps() == (x - 100, 0)

    run(g, body, setup=["$120=10", "$121=10"], limits_steps=LIM)  # 10 mm/s^2: a visible hold


def test_a_homing_locked_board_is_named_unlocked_or_homed_on_request(boards):
    g = boards("locked", settings=["$22=1"])  # boots locked (power-up with homing on)

    def refused(i0, st):  # pragma: no cover - the constructor raises
        raise AssertionError("connected to a locked board")

    with pytest.raises(DeviceError) as ei:
        run(g, refused, setup=None)
    assert "locked in Alarm" in str(ei.value) and "$22=1" in str(ei.value)

    def unlocked(i0, st):
        assert b"$X\n" in _host(g, i0) and st.query_status().state == "Idle"
        st.enable()
        st.move_to_steps(-250, -250).wait(10)
        assert st.position_steps() == (-250, -250)
        st._command("G53 G1 X-10 F500")  # then a reset mid-move: ALARM:3, locked again
        st._send(b"\x18")

    run(g, unlocked, setup=None, unlock=True, limits_steps=LIM)

    # $H on the simulator fails (its switch pins read as pressed): said in one line
    with pytest.raises(DeviceError, match=r"homing \(\$H\) failed.*ALARM:"):
        run(g, refused, setup=None, home=True, homing_timeout_s=10)


def test_grbl_soft_limits_are_the_negative_machine_space(boards):
    g = boards("plain")

    def body(i0, st):
        assert st.limits_steps == ((-7497, -3), (-4997, -3))
        st.enable()
        with pytest.raises(LimitError):
            st.move_to_steps(250, -250)  # was ALARM:2 on the first move
        st.move_to_steps(-1000, -500).wait(10)
        assert st.position_steps() == (-1000, -500)
        assert b"ALARM" not in _grbl(g, i0)

    run(g, body, setup=["$22=1", "$20=1", "$130=30", "$131=20"])


def test_a_stored_g54_offset_does_not_move_the_target(boards):
    g = boards("plain")

    def body(i0, st):
        st.enable()
        st.move_to_steps(400, 0).wait(10)
        rep = st.query_status()
        assert rep.kind == "MPos" and rep.x == pytest.approx(1.6)  # was 6.6 mm

    run(g, body, setup=["G10 L2 P1 X5"], limits_steps=LIM)


@pytest.mark.parametrize("settings", [["$10=0"], ["$13=1"], ["$10=0", "$13=1"]])
def test_wpos_and_inch_reports(boards, settings):
    g = boards("plain")

    def body(i0, st):
        assert st.reports_mpos == ("$10=0" not in settings)
        assert st.report_inches == ("$13=1" in settings)
        st.enable()
        st.move_to_steps(254, -100).wait(10)  # 1.016 mm = 0.04 in
        assert st.position_steps() == (254, -100)
        assert st.machine_mm(st.query_status()) == pytest.approx((1.016, -0.4), abs=3e-3)

    run(g, body, setup=["G10 L2 P1 X5 Y-2"] + settings, limits_steps=LIM)


def test_a_feed_below_half_a_mm_per_minute_is_accepted(boards):
    g = boards("plain")

    def body(i0, st):
        st.enable()
        st.move_to_steps(1, 0).wait(10)  # 0.004 mm at 0.4 mm/min: 0.6 s
        assert b"F0.4\n" in _host(g, i0) and b"error" not in _grbl(g, i0)  # was F0: error:22

    run(g, body, limits_steps=LIM, feed_mm_per_min=0.4)


@pytest.mark.parametrize("sim", [{"wait_boot": False}, {"reset_on_open": True}])
def test_boot_race_and_reset_on_open(boards, sim):
    g = boards(f"boot-{sorted(sim)[0]}", **sim)

    def body(i0, st):
        assert st.steps_per_mm == (250.0, 250.0)  # was "$$ gave no $100/$101", 5 of 6 runs
        st.enable()
        st.move_to_steps(100, 0).wait(10)
        assert st.position_steps() == (100, 0)

    run(g, body, setup=None, limits_steps=LIM)
