"""Protocol fakes for the hardware backends: a recording DAQ task and a GRBL on a pty."""

from __future__ import annotations

import os
import re
import threading
import time


class FakeDaqTask:
    """Stands in for nidaqmx.Task: records every line state written."""

    def __init__(self, device, lines):
        self.device = device
        self.lines = tuple(lines)
        self.writes: list[tuple[bool, ...]] = []
        self.closed = False
        self.fail = False

    def write(self, data, auto_start=True):
        assert len(data) == len(self.lines) and all(isinstance(v, bool) for v in data)
        if self.fail:
            raise RuntimeError("device unplugged")
        self.writes.append(tuple(data))

    def close(self):
        self.closed = True


class FakeGrbl:
    """A GRBL 1.1h controller on a pseudo-terminal, answering from a background thread.

    It agrees with the real firmware (``../shared/grbl-sim``, checked by
    test_grbl_firmware.py) where the driver relies on it: the wake bytes are answered
    ``ok``; ``!`` during a move reports ``Hold:1`` for ``decel_polls`` reports, then
    ``Hold:0``; ``0x18`` while moving or still decelerating raises ``ALARM:3`` and locks
    the board (``error:9`` for every motion line until ``$X``); ``$22=1`` boots locked;
    ``$20=1`` allows machine positions in [-$130, 0] only (``ALARM:2`` otherwise); motion
    words are in work coordinates (``g54`` offset) unless ``G53``; ``$10=0`` reports WPos
    (with ``WCO``), ``$13=1`` inches; ``F0`` is ``error:22``.

    Moves take ``move_s`` of wall time, then the report says Idle at the target.
    ``reset_on_open`` loses the first bytes and prints the boot banner (and the unlock
    hint when locked), as a board that resets when its port opens.  ``mute`` answers
    nothing at all (a port with no GRBL behind it); ``drop_polls`` and
    ``garble_polls`` (0-based indices of ``?`` requests) go unanswered or come back
    garbled; ``wake_ok_delay_s`` delays the answers to the wake bytes (a board still
    booting when they came: its ``ok`` arrive late).
    """

    BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"
    UNLOCK_MSG = b"[MSG:'$H'|'$X' to unlock]\r\n"

    def __init__(
        self,
        *,
        steps_per_mm=(250.0, 250.0),
        max_rate=(500.0, 500.0),
        move_s=0.05,
        mute=False,
        settings=None,
        g54=(0.0, 0.0),
        decel_polls=2,
        drop_polls=(),
        garble_polls=(),
        wake_ok_delay_s=0.0,
        home_ok=True,
        reset_on_open=False,
    ):
        self.master, self.slave = os.openpty()
        import tty

        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self.spm = steps_per_mm
        self.max_rate = max_rate
        self.settings = {10: 1, 13: 0, 20: 0, 22: 0, 130: 200.0, 131: 200.0}
        self.settings.update(settings or {})
        self.g54 = list(g54)
        self.move_s = move_s
        self.mute = mute
        self.decel_polls = decel_polls
        self.drop_polls = set(drop_polls)
        self.garble_polls = set(garble_polls)
        self.wake_ok_delay_s = wake_ok_delay_s
        self.home_ok = home_ok
        self.reset_on_open = reset_on_open  # the first bytes are lost, then the boot banner
        self.received = bytearray()
        self.lines: list[str] = []
        self.pos = [0.0, 0.0]  # machine position, mm
        self._from = [0.0, 0.0]
        self._to = [0.0, 0.0]
        self._t0 = 0.0
        self._moving = False
        self._hold = None  # None, or polls left until Hold:0
        self._polls = 0
        self.state = "Alarm" if self.settings[22] == 1 else "Idle"
        self.resets = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _out(self, b: bytes):
        if not self.mute:
            os.write(self.master, b)

    def _position(self):
        if self._moving and self._hold is None:
            f = min(1.0, (time.monotonic() - self._t0) / self.move_s)
            self.pos = [a + f * (b - a) for a, b in zip(self._from, self._to)]
            if f >= 1.0:
                self._moving = False
        return self.pos

    def _u(self, v):
        return v / 25.4 if self.settings[13] == 1 else v

    def _fmt(self, v):
        return f"{self._u(v):.4f}" if self.settings[13] == 1 else f"{v:.3f}"

    def _report(self):
        x, y = self._position()
        if self._hold is not None:
            state = "Hold:1" if self._hold > 0 else "Hold:0"
            if self._hold > 0:
                self._hold -= 1
        elif self.state == "Alarm":
            state = "Alarm"
        else:
            state = "Run" if self._moving else "Idle"
        if self.settings[10] & 1:
            pos = f"MPos:{self._fmt(x)},{self._fmt(y)},{self._fmt(0.0)}"
        else:
            pos = f"WPos:{self._fmt(x - self.g54[0])},{self._fmt(y - self.g54[1])},{self._fmt(0.0)}"
        wco = ""
        if self._polls % 10 == 1:
            wco = f"|WCO:{self._fmt(self.g54[0])},{self._fmt(self.g54[1])},{self._fmt(0.0)}"
        return f"<{state}|{pos}|FS:0,0{wco}>\r\n".encode()

    def _serve(self):
        import select

        buf = b""
        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.02)
            if not r:
                continue
            try:
                data = os.read(self.master, 1024)
            except OSError:
                return
            self.received += data
            if self.reset_on_open:
                self.reset_on_open = False
                time.sleep(0.2)  # the bootloader eats the bytes; the firmware boots
                self._out(self.BANNER + (self.UNLOCK_MSG if self.state == "Alarm" else b""))
                continue
            for ch in data:
                c = bytes([ch])
                if c == b"?":
                    i = self._polls
                    self._polls += 1
                    if i in self.drop_polls:
                        continue
                    rep = self._report()
                    self._out(rep[:9] + b"#!\r\n" if i in self.garble_polls else rep)
                elif c == b"!":
                    self._position()
                    if self._moving and self._hold is None:
                        self._hold = self.decel_polls
                    elif self.state == "Idle":
                        self._hold = 0
                elif c == b"~":
                    if self._hold == 0:
                        self._hold = None
                        self._t0 = time.monotonic() - 0.0
                elif c == b"\x18":
                    self._position()
                    self.resets += 1
                    in_motion = (self._moving and self._hold is None) or (self._hold or 0) > 0
                    self._moving = False
                    self._hold = None
                    if in_motion:
                        self.state = "Alarm"
                        self._out(b"ALARM:3\r\n")
                    self._out(self.BANNER)
                    if self.state == "Alarm":
                        self._out(self.UNLOCK_MSG)
                elif c == b"\n":
                    self._line(buf.decode().strip())
                    buf = b""
                elif c != b"\r":
                    buf += c

    def _wake_ok(self):
        if self.wake_ok_delay_s > 0:
            t = threading.Timer(self.wake_ok_delay_s, self._out, args=(b"ok\r\n",))
            t.daemon = True
            t.start()
        else:
            self._out(b"ok\r\n")

    def _line(self, line):
        if not line:
            self._wake_ok()
            return
        self.lines.append(line)
        if line == "$$":
            st = dict(self.settings)
            st.update({100: self.spm[0], 101: self.spm[1], 110: self.max_rate[0], 111: self.max_rate[1]})
            body = "".join(
                f"${k}={v:.3f}\r\n" if isinstance(v, float) else f"${k}={v}\r\n" for k, v in sorted(st.items())
            )
            self._out(body.encode() + b"ok\r\n")
            return
        if line == "$I":
            self._out(b"[VER:1.1h.20190830:]\r\n[OPT:V,15,128]\r\nok\r\n")
            return
        if line == "$#":
            z = self._fmt(0.0)
            rows = [f"[G54:{self._fmt(self.g54[0])},{self._fmt(self.g54[1])},{z}]"]
            rows += [f"[{g}:{z},{z},{z}]" for g in ("G55", "G56", "G57", "G58", "G59", "G28", "G30", "G92")]
            rows += [f"[TLO:{z}]", f"[PRB:{z},{z},{z}:0]"]
            self._out(("\r\n".join(rows) + "\r\nok\r\n").encode())
            return
        if line == "$G":
            self._out(b"[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]\r\nok\r\n")
            return
        if line == "$X":
            if self.state == "Alarm":
                self.state = "Idle"
                self._out(b"[MSG:Caution: Unlocked]\r\n")
            self._out(b"ok\r\n")
            return
        if line == "$H":
            if self.settings[22] != 1:
                self._out(b"error:5\r\n")
            elif not self.home_ok:
                self.state = "Alarm"
                self._out(b"ALARM:9\r\n")
            else:
                self.pos = [-1.0, -1.0]  # pulled off the switches
                self.state = "Idle"
                self._out(b"ok\r\n")
            return
        if self.state == "Alarm":
            self._out(b"error:9\r\n")
            return
        m = re.match(r"(G53 )?G1 X(-?[\d.]+) Y(-?[\d.]+) F([\d.]+)$", line)
        if m:
            if float(m.group(4)) == 0:
                self._out(b"error:22\r\n")
                return
            to = [float(m.group(2)), float(m.group(3))]
            if not m.group(1):
                to = [to[0] + self.g54[0], to[1] + self.g54[1]]
            if self.settings[20] == 1 and not all(
                -t <= v <= 0 for v, t in zip(to, (self.settings[130], self.settings[131]))
            ):
                self.state = "Alarm"
                self._out(b"ALARM:2\r\n[MSG:Reset to continue]\r\nok\r\n")
                return
            self._position()
            self._from = list(self.pos)
            self._to = to
            self._t0 = time.monotonic()
            self._moving = True
            self._out(b"ok\r\n")
            return
        if line.startswith("G21"):
            self._out(b"ok\r\n")
            return
        self._out(b"error:20\r\n")

    def close(self):
        self._stop.set()
        self._thread.join(1.0)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
