"""Two axes on a GRBL 1.1 G-code motion controller over a serial port (pyserial).

Written against the real firmware (GRBL 1.1h compiled for the PC, ``../shared/grbl-sim``;
``tests/devices/test_grbl_firmware.py`` runs this driver against it) and a byte-exact fake
that agrees with it (``tests/devices/fakes.py``).  What the firmware does, and what the
driver does about it:

* **Connect.**  ``\\r\\n\\r\\n`` wakes the controller; a running board answers ``ok`` four
  times, one that resets when its port opens prints its banner about a second later.
  The driver reads until the line is quiet (at most ``startup_s``), then asks ``$I``,
  ``$$``, ``$#`` and ``?`` and takes only answers of the right kind: an ``ok`` that
  arrives before the answer's own lines is a late answer to the wake bytes (a board
  still booting when they came), not the answer.  Messages (``[MSG:...]``) are kept
  (:attr:`GrblStage.messages`) and quoted in errors, never thrown away.
* **Locked at boot.**  With homing enabled (``$22=1``) the board boots in ``Alarm``
  (``[MSG:'$H'|'$X' to unlock]``).  The connection then fails with one line saying so,
  unless ``home=True`` (sends ``$H``) or ``unlock=True`` (sends ``$X``: only if the
  machine position is known to be safe) was given.
* **Report settings.**  ``$10`` (MPos or WPos in reports) and ``$13`` (mm or inches in
  reports) are read at connect; WPos reports are turned into machine positions with the
  work offset (``WCO`` of the reports, first from ``$#``), inch reports into mm.
* **Machine coordinates.**  Every move is ``G53 G1 X.. Y.. F..``: machine coordinates,
  whatever G54..G59 / G92 offsets the board has stored.  Counters are the machine
  position times ``$100``/``$101`` plus an offset of our own (:meth:`set_position_steps`).
* **Soft limits.**  With ``$20=1`` GRBL allows machine positions from minus ``$130`` /
  ``$131`` (max travel) to 0 only; the default limits are that space (less 0.01 mm), and
  every target is checked against it in machine coordinates before a line is sent, so
  GRBL's own check (``ALARM:2``) never trips.  Without ``$20`` the default is 0 .. 50 mm.
* **Feed.**  Sent with up to 3 decimals (a feed that rounds to ``F0``, which GRBL refuses
  with ``error:22``, is a ConfigError at construction).
* **Polling.**  ``?`` is re-sent when a report does not come within ``poll_timeout_s``
  or is garbled, up to ``poll_retries`` times, before the move fails.
* **Stop.**  Feed hold ``!``, then ``?`` until the report says ``Hold:0`` (the axes have
  stopped), then soft reset ``0x18``: GRBL keeps its position, raises no alarm, and drops
  the rest of the move.  A reset while the axes still decelerate would give ``ALARM:3``
  and lock every later move (``error:9``); if the hold does not complete within
  ``timeout_s`` the reset is sent anyway, the alarm is reported by :meth:`stop` (a
  DeviceError), and the stage stays locked until :meth:`unlock` (``$X``) - the driver
  never clears an alarm by itself.
"""

from __future__ import annotations

import math
import re
import threading
import time
from dataclasses import dataclass

from ...errors import ConfigError, DeviceError, DeviceTimeoutError, LimitError
from ..abc import Stage, Status

__all__ = ["GrblStage", "GrblReport", "parse_status", "ALARMS"]

#: GRBL 1.1 alarm codes
ALARMS = {
    1: "hard limit triggered",
    2: "soft limit: target outside the machine travel",
    3: "reset while in motion: position lost",
    4: "probe fail",
    5: "probe fail",
    6: "homing fail: reset during the cycle",
    7: "homing fail: door opened",
    8: "homing fail: pull-off did not clear the switch",
    9: "homing fail: switch not found",
    10: "homing fail: second switch",
}

_SETTING = re.compile(r"^\$(\d+)=(-?[\d.]+)")
_NUMS = r"(-?[\d.]+),(-?[\d.]+)(?:,(-?[\d.]+))?"
_REPORT = re.compile(r"^<([A-Za-z]+)(?::(\d+))?([|,].*)>$")
_FIELD = {k: re.compile(rf"{k}:{_NUMS}") for k in ("MPos", "WPos", "WCO")}


@dataclass(frozen=True)
class GrblReport:
    """One status report: ``state`` ('Idle', 'Run', 'Hold', 'Alarm', ...), ``sub`` (the
    ``Hold:0``/``Hold:1`` sub-state, or None), the position as reported (``kind`` 'MPos'
    or 'WPos', in the report's units) and the work offset ``wco`` if the report had one."""

    state: str
    sub: int | None
    x: float
    y: float
    kind: str
    wco: tuple[float, float] | None = None

    @property
    def full_state(self) -> str:
        return self.state if self.sub is None else f"{self.state}:{self.sub}"


def parse_status(line: str) -> GrblReport | None:
    """A :class:`GrblReport` from a GRBL 1.1 (or 0.9) status report line, or None.

    Parameters
    ----------
    line : str
        The line, e.g. ``"<Idle|MPos:1.000,2.000,0.000|FS:0,0>"``.

    Returns
    -------
    GrblReport or None
        The report (position in the report's units, mm unless GRBL reports inches); None
        for a line that is not a status report or has no finite position.
    """
    m = _REPORT.match(line.strip())
    if not m:
        return None
    rest = m.group(3)
    pos = kind = None
    for k in ("MPos", "WPos"):
        f = _FIELD[k].search(rest)
        if f:
            try:
                pos, kind = (float(f.group(1)), float(f.group(2))), k
            except ValueError:
                return None
            break
    if pos is None:
        return None
    wco = None
    f = _FIELD["WCO"].search(rest)
    if f:
        try:
            wco = (float(f.group(1)), float(f.group(2)))
        except ValueError:
            return None
    if not all(math.isfinite(v) for v in pos + (wco or ())):
        return None
    return GrblReport(m.group(1), int(m.group(2)) if m.group(2) is not None else None, pos[0], pos[1], kind, wco)


def _fmt(v: float, decimals: int) -> str:
    s = f"{v:.{decimals}f}"
    return s.rstrip("0").rstrip(".") if "." in s else s


class GrblStage(Stage):
    """Stage on a GRBL controller (see the module docstring for the protocol).

    Parameters
    ----------
    port : str
        Serial port or pyserial URL (``/dev/ttyACM0``, ``COM3``, ``loop://``).
    baudrate : int
        115200 for GRBL 1.1.
    timeout_s : float
        Bound on every answer; a port that does not answer raises DeviceTimeoutError.
    startup_s : float
        How long to wait for the board to speak after opening (an Arduino resets on open).
    limits_steps : ((int, int), (int, int)), optional
        Soft limits of the counters.  Default: GRBL's soft-limit space with ``$20=1``,
        else 0 .. 50 mm.  With ``$20=1`` they must lie inside GRBL's space.
    feed_mm_per_min : float, optional
        Feed of the moves; default the slower axis' ``$110``/``$111``.
    home, unlock : bool
        What to do with a board that is in ``Alarm`` at connect (homing enabled): ``$H``
        or ``$X``.  Neither: the connection fails and says so.
    serial_factory : callable, optional
        ``serial_factory(port, baudrate, timeout) -> serial-like``; default
        ``serial.serial_for_url``.
    poll_s : float
        Interval of ``?`` status polls during a move.
    poll_timeout_s, poll_retries :
        A ``?`` unanswered (or answered garbled) for ``poll_timeout_s`` is sent again, at
        most ``poll_retries`` times.
    homing_timeout_s : float
        Bound on a ``$H`` cycle.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        timeout_s: float = 2.0,
        startup_s: float = 2.5,
        limits_steps=None,
        feed_mm_per_min: float | None = None,
        home: bool = False,
        unlock: bool = False,
        serial_factory=None,
        poll_s: float = 0.02,
        poll_timeout_s: float = 0.5,
        poll_retries: int = 3,
        homing_timeout_s: float = 60.0,
    ):
        for name, v in (
            ("timeout_s", timeout_s),
            ("startup_s", startup_s),
            ("poll_s", poll_s),
            ("poll_timeout_s", poll_timeout_s),
            ("homing_timeout_s", homing_timeout_s),
        ):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"grbl.{name}", v, "a finite number > 0")
        if isinstance(poll_retries, bool) or not isinstance(poll_retries, int) or not 0 <= poll_retries <= 20:
            raise ConfigError("grbl.poll_retries", poll_retries, "an integer in 0 .. 20")
        if home and unlock:
            raise ConfigError("grbl.home/unlock", (home, unlock), "one of them at most")
        self.port = port
        self.timeout_s = float(timeout_s)
        self.poll_s = float(poll_s)
        self.poll_timeout_s = float(poll_timeout_s)
        self.poll_retries = poll_retries
        self.homing_timeout_s = float(homing_timeout_s)
        self.messages: list[str] = []  # [MSG:...] and other free text GRBL sent
        self.alarm: str | None = None  # the last ALARM:N line, until unlocked
        self.polls_resent = 0
        self._io = threading.RLock()
        self._wco = (0.0, 0.0)  # work offset, report units
        self._unit = 1.0  # mm per report unit
        self._res_mm = 0.001
        self._ser = self._open(port, baudrate, serial_factory)
        try:
            self._wake(startup_s)
            self.version = self._version()
            settings = self._settings()
            self.settings = settings
            spm = (settings.get(100), settings.get(101))
            if None in spm or min(spm) <= 0:
                raise DeviceError(f"GRBL on {port}: $$ gave no $100/$101 (steps per mm)")
            self.report_inches = int(settings.get(13, 0)) & 1 == 1
            self._unit = 25.4 if self.report_inches else 1.0
            self._res_mm = 0.0001 * 25.4 if self.report_inches else 0.001
            self.reports_mpos = int(settings.get(10, 1)) & 1 == 1
            self.grbl_soft_limits = int(settings.get(20, 0)) == 1
            self.homing_enabled = int(settings.get(22, 0)) == 1
            travel = (settings.get(130), settings.get(131))
            self._machine_space = None
            if self.grbl_soft_limits:
                if None in travel or min(travel) <= 0:
                    raise DeviceError(f"GRBL on {port}: $20=1 but $$ gave no $130/$131 (max travel)")
                # GRBL 1.1: machine positions from -max travel to 0 (0.01 mm kept clear).
                self._machine_space = tuple((-t + 0.01, -0.01) for t in travel)
            space = (
                None
                if self._machine_space is None
                else tuple(
                    (int(math.ceil(lo * s)), int(math.floor(hi * s))) for (lo, hi), s in zip(self._machine_space, spm)
                )
            )
            if limits_steps is None:
                limits_steps = space if space is not None else tuple((0, int(50.0 * s)) for s in spm)
            elif space is not None:
                for ax, (lo, hi), (slo, shi) in zip("xy", limits_steps, space):
                    if lo < slo or hi > shi:
                        raise ConfigError(
                            f"grbl.limits_steps.{ax}",
                            (lo, hi),
                            f"inside GRBL's soft-limit space [{slo}, {shi}] steps ($20=1: "
                            f"machine positions from -$13{'01'['xy'.index(ax)]} to 0)",
                        )
            super().__init__(limits_steps, spm)
            rates = [r for r in (settings.get(110), settings.get(111)) if r]
            feed = feed_mm_per_min if feed_mm_per_min is not None else (min(rates) if rates else 100.0)
            if (
                isinstance(feed, bool)
                or not isinstance(feed, (int, float))
                or not math.isfinite(feed)
                or round(feed, 3) <= 0
            ):
                raise ConfigError("grbl.feed_mm_per_min", feed, ">= 0.001 (GRBL refuses F0)")
            self.feed_mm_per_min = float(feed)
            self.step_rate_hz = feed / 60.0 * max(spm)
            self._offset = [0, 0]
            self._stopping = False
            self._offsets()
            rep = self.query_status()
            if rep.state == "Alarm":
                self._locked_at_connect(home, unlock)
            elif rep.state not in ("Idle",):
                raise DeviceError(
                    f"GRBL on {port} is {rep.full_state} at connect, not Idle (a job running? stop it first)"
                )
            self._command("G21 G90 G94")
            self._sync_counters()
        except BaseException:
            self._ser.close()
            raise

    # -- serial plumbing --------------------------------------------------------------------
    def _open(self, port, baudrate, factory):
        try:
            if factory is None:
                import serial

                return serial.serial_for_url(port, baudrate=baudrate, timeout=0.05)
            return factory(port, baudrate, 0.05)
        except ImportError as exc:  # pragma: no cover - pyserial is in the hardware extra
            raise DeviceError(f"the GRBL backend needs pyserial: {exc}") from None
        except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
            raise DeviceError(f"can not open serial port {port}: {exc}") from None

    def _send(self, data: bytes) -> None:
        try:
            self._ser.write(data)
            self._ser.flush()
        except OSError as exc:
            raise DeviceError(f"GRBL on {self.port}: write failed: {exc}") from None

    def _readline(self, deadline: float) -> str | None:
        buf = b""
        while time.monotonic() < deadline:
            try:
                chunk = self._ser.readline()
            except OSError as exc:
                raise DeviceError(f"GRBL on {self.port}: read failed: {exc}") from None
            buf += chunk
            if buf.endswith(b"\n"):
                text = buf.decode("ascii", "replace").strip()
                if text:
                    return text
                buf = b""
        return None

    def _no_answer(self, what: str):
        return DeviceTimeoutError(
            f"no answer from a GRBL controller on {self.port} within "
            f"{self.timeout_s:g} s to {what} (wrong port or baud rate, or not GRBL?)"
        )

    def _note(self, line: str) -> None:
        """Lines that are no answer: messages are kept, alarms remembered, reports used."""
        if line.startswith("ALARM:"):
            self.alarm = line
        elif line.startswith(("[MSG:", "Grbl")):
            self.messages.append(line)
            del self.messages[:-50]
        elif line.startswith("<"):
            rep = parse_status(line)
            if rep is not None and rep.wco is not None:
                self._wco = rep.wco

    def _alarm_text(self, line: str) -> str:
        try:
            code = int(line.split(":", 1)[1])
        except (IndexError, ValueError):
            return line
        return f"{line} ({ALARMS.get(code, 'unknown alarm')})"

    def _wake(self, startup_s: float) -> None:
        """Wake bytes, then read until the line has been quiet a while (or startup_s)."""
        with self._io:
            self._send(b"\r\n\r\n")
            end = time.monotonic() + startup_s
            heard = False
            while time.monotonic() < end:
                quiet = min(end, time.monotonic() + (0.25 if heard else startup_s))
                line = self._readline(quiet)
                if line is None:
                    if heard:
                        break
                    continue
                heard = True
                self._note(line)

    def _command(self, line: str, *, expect: str | None = None, timeout_s: float | None = None) -> list[str]:
        """Send one line, return the lines before its ``ok``; DeviceError on error/alarm.

        ``expect``: the prefix of the answer's own lines; an ``ok`` before any of them is a
        late answer to an earlier line, and is skipped.
        """
        with self._io:
            self._send(line.encode("ascii") + b"\n")
            deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
            got = []
            while True:
                ans = self._readline(deadline)
                if ans is None:
                    raise self._no_answer(repr(line))
                if ans == "ok":
                    if expect is not None and not any(g.startswith(expect) for g in got):
                        got = []
                        continue  # a late ok (the wake bytes to a board still booting)
                    return got
                if ans.startswith("error:"):
                    raise DeviceError(
                        f"GRBL on {self.port} refused {line!r}: {ans}"
                        + (f" (locked: {self.alarm}; unlock() sends $X)" if ans == "error:9" and self.alarm else "")
                    )
                if ans.startswith("ALARM:"):
                    self._note(ans)
                    raise DeviceError(f"GRBL on {self.port}: {self._alarm_text(ans)} after {line!r}")
                if ans.startswith(("<", "Grbl", "[MSG")):
                    self._note(ans)
                    continue  # late status reports and messages are not answers
                got.append(ans)

    def _version(self) -> str:
        for ln in self._command("$I", expect="[VER:"):
            if ln.startswith("[VER:"):
                return ln[5:].rstrip("]")
        return "?"  # pragma: no cover

    def _settings(self) -> dict[int, float]:
        out = {}
        for ln in self._command("$$", expect="$"):
            m = _SETTING.match(ln)
            if m:
                try:
                    out[int(m.group(1))] = float(m.group(2))
                except ValueError:
                    continue
        return out

    def _offsets(self) -> None:
        """The work offset the reports are relative to (active G54..G59 + G92) from $# and $G."""
        params = {}
        for ln in self._command("$#", expect="[G54:"):
            m = re.match(r"^\[(G5[4-9]|G92):" + _NUMS, ln)
            if m:
                params[m.group(1)] = (float(m.group(2)), float(m.group(3)))
        active = "G54"
        for ln in self._command("$G", expect="[GC:"):
            m = re.search(r"\bG5[4-9]\b", ln)
            if m:
                active = m.group(0)
        wcs = params.get(active, (0.0, 0.0))
        g92 = params.get("G92", (0.0, 0.0))
        self._wco = (wcs[0] + g92[0], wcs[1] + g92[1])

    def _locked_at_connect(self, home: bool, unlock: bool) -> None:
        hint = "; ".join(m for m in self.messages if m.startswith("[MSG")) or "no message"
        why = " (homing is enabled, $22=1: the board boots locked)" if self.homing_enabled else ""
        if home:
            try:
                self._command("$H", timeout_s=self.homing_timeout_s)
            except DeviceError as exc:
                raise DeviceError(f"GRBL on {self.port}: homing ($H) failed: {exc}") from None
        elif unlock:
            self._command("$X")
        else:
            raise DeviceError(
                f"GRBL on {self.port} is locked in Alarm at connect{why} [{hint}]: "
                "home it (home=True, --grbl-home: $H) or, if the machine position "
                "is known to be safe, unlock it (unlock=True: $X)"
            )
        self.alarm = None
        rep = self.query_status()
        if rep.state != "Idle":
            raise DeviceError(f"GRBL on {self.port} is {rep.full_state} after {'$H' if home else '$X'}, not Idle")

    def query_status(self) -> GrblReport:
        """One status report (re-polled when unanswered or garbled); DeviceTimeoutError if none."""
        with self._io:
            for attempt in range(self.poll_retries + 1):
                if attempt:
                    self.polls_resent += 1
                self._send(b"?")
                deadline = time.monotonic() + min(self.poll_timeout_s, self.timeout_s)
                while True:
                    ans = self._readline(deadline)
                    if ans is None:
                        break  # unanswered: ask again
                    rep = parse_status(ans)
                    if rep is not None:
                        if rep.wco is not None:
                            self._wco = rep.wco
                        return rep
                    if ans.startswith("<"):
                        break  # garbled report: ask again
                    self._note(ans)
            raise self._no_answer(f"{self.poll_retries + 1} status queries '?'")

    def machine_mm(self, rep: GrblReport) -> tuple[float, float]:
        """Machine position of a report, mm."""
        x, y = rep.x, rep.y
        if rep.kind == "WPos":
            x, y = x + self._wco[0], y + self._wco[1]
        return (x * self._unit, y * self._unit)

    def _sync_counters(self, target=None) -> GrblReport:
        rep = self.query_status()
        mm = self.machine_mm(rep)
        raw = [mm[0] * self._steps_per_mm[0], mm[1] * self._steps_per_mm[1]]
        with self._lock:
            for k in range(2):
                c = int(round(raw[k])) + self._offset[k]
                # GRBL reports to 0.001 mm (0.0001 in); within that the commanded target is the truth.
                if (
                    target is not None
                    and abs(raw[k] + self._offset[k] - target[k]) <= 1.5 * self._res_mm * self._steps_per_mm[k]
                ):
                    c = target[k]
                self._counter[k] = c
        return rep

    def _at(self, target) -> bool:
        return tuple(self._counter) == tuple(target)

    # -- Stage hooks -------------------------------------------------------------------------
    def _target_mm(self, target) -> list[float]:
        return [(target[k] - self._offset[k]) / self._steps_per_mm[k] for k in range(2)]

    def check_target(self, target_steps) -> tuple[int, int]:
        """The counters' soft limits, and with ``$20=1`` GRBL's machine space too."""
        t = super().check_target(target_steps)
        if self._machine_space is not None:
            for ax, v, (lo, hi) in zip("xy", self._target_mm(t), self._machine_space):
                if not lo - 1e-9 <= v <= hi + 1e-9:
                    raise LimitError(
                        f"{ax} target {v:.4f} mm (machine) is outside GRBL's soft-limit "
                        f"space [{lo:.2f}, {hi:.2f}] mm ($20=1); nothing moved"
                    )
        return t

    def set_position_steps(self, x_steps: int, y_steps: int) -> None:
        have = self.position_steps()
        super().set_position_steps(x_steps, y_steps)
        self._offset[0] += int(x_steps) - have[0]
        self._offset[1] += int(y_steps) - have[1]

    def _start_move(self, target, status: Status) -> None:
        mm = self._target_mm(target)
        self._command(f"G53 G1 X{mm[0]:.4f} Y{mm[1]:.4f} F{_fmt(self.feed_mm_per_min, 3)}")
        self._stopping = False
        threading.Thread(target=self._watch, args=(target, status), daemon=True, name=f"GrblStage-{self.port}").start()

    def _watch(self, target, status: Status) -> None:
        idle_short = 0
        try:
            while not status.done:
                if self._stopping:
                    return  # stop() fails the status
                with self._io:
                    if self._stopping:
                        return
                    rep = self._sync_counters(target)
                if rep.state == "Idle":
                    if self._at(target):
                        status.set_finished()
                        return
                    idle_short += 1  # not started yet, or stopped short of the target
                    if idle_short >= 25:
                        raise DeviceError(
                            f"GRBL on {self.port} is Idle at counters {self.position_steps()}, short of {tuple(target)}"
                        )
                elif rep.state == "Alarm":
                    raise DeviceError(
                        f"GRBL on {self.port} in alarm during a move: "
                        f"{self._alarm_text(self.alarm) if self.alarm else 'Alarm'}"
                    )
                else:
                    idle_short = 0
                time.sleep(self.poll_s)
        except BaseException as exc:
            if not status.done:
                status.set_exception(exc if isinstance(exc, DeviceError) else DeviceError(str(exc)))

    def _stop_motion(self) -> None:
        """Feed hold, wait for Hold:0, soft reset: no alarm, position kept."""
        self._stopping = True
        with self._io:
            rep = self.query_status()
            if rep.state == "Idle" and not self.moving:
                return  # nothing runs: a hold now would only leave it in Hold:0
            self._send(b"!")
            deadline = time.monotonic() + self.timeout_s
            held = False
            while time.monotonic() < deadline:
                rep = self.query_status()
                if (rep.state == "Hold" and rep.sub == 0) or rep.state in ("Idle", "Alarm"):
                    held = True
                    break
                time.sleep(self.poll_s)
            self._send(b"\x18")
            end = time.monotonic() + self.timeout_s
            while True:  # the reset's banner (and what follows it)
                line = self._readline(end)
                if line is None:
                    break
                self._note(line)
                if line.startswith("Grbl"):
                    break
            # what else the reset says ([MSG:...] after an alarm) comes within a moment
            quiet = time.monotonic() + 0.1
            while (line := self._readline(quiet)) is not None:
                self._note(line)
            rep = self.query_status()
            if rep.state == "Alarm":
                raise DeviceError(
                    f"GRBL on {self.port}: stop ended in "
                    f"{self._alarm_text(self.alarm) if self.alarm else 'Alarm'}"
                    f"{'' if held else ' (the feed hold did not complete in time)'}; "
                    "every move is refused until unlock() ($X)"
                )
            self._command("G21 G90 G94")  # a reset restores GRBL's modal defaults
            self._sync_counters()

    def stop(self) -> None:
        """Stop at once (see the module docstring); the running move's status fails.

        Raises DeviceError if the stop ended in an alarm (the stage is then locked)."""
        try:
            self._stop_motion()
        finally:
            self._stopping = False
            st = self._moving
            if st is not None and not st.done:
                st.set_exception(DeviceError(f"{type(self).__name__}: move stopped"))

    def unlock(self) -> None:
        """Clear an alarm with ``$X`` (the machine position may be wrong after ALARM:3)."""
        with self._io:
            self._command("$X")
            self.alarm = None
            self._command("G21 G90 G94")
            self._sync_counters()

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self._ser is not None and getattr(self._ser, "is_open", True):
                self._ser.close()
