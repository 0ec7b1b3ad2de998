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
    """A GRBL 1.1 controller on a pseudo-terminal, answering from a background thread.

    Moves take ``move_s`` of wall time, then the report says Idle at the target.
    ``mute`` makes it answer nothing at all (a port with no GRBL behind it).
    """

    BANNER = b"\r\nGrbl 1.1h ['$' for help]\r\n"

    def __init__(self, *, steps_per_mm=(250.0, 250.0), max_rate=(500.0, 500.0), move_s=0.05,
                 mute=False):
        self.master, self.slave = os.openpty()
        self.port = os.ttyname(self.slave)
        self.spm = steps_per_mm
        self.max_rate = max_rate
        self.move_s = move_s
        self.mute = mute
        self.received = bytearray()
        self.lines: list[str] = []
        self.pos = [0.0, 0.0]
        self._from = [0.0, 0.0]
        self._to = [0.0, 0.0]
        self._t0 = 0.0
        self._moving = False
        self._hold = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _out(self, b: bytes):
        if not self.mute:
            os.write(self.master, b)

    def _position(self):
        if self._moving:
            f = min(1.0, (time.monotonic() - self._t0) / self.move_s)
            if self._hold:
                f = min(f, 0.5)
            self.pos = [a + f * (b - a) for a, b in zip(self._from, self._to)]
            if f >= 1.0:
                self._moving = False
        return self.pos

    def _report(self):
        x, y = self._position()
        state = "Hold:0" if self._hold else ("Run" if self._moving else "Idle")
        return f"<{state}|MPos:{x:.3f},{y:.3f},0.000|FS:0,0>\r\n".encode()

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
            for ch in data:
                c = bytes([ch])
                if c == b"?":
                    self._out(self._report())
                elif c == b"!":
                    self._position()
                    self._hold = True
                elif c == b"\x18":
                    self._position()
                    self._moving = False
                    self._hold = False
                    self._out(self.BANNER)
                elif c == b"\n":
                    self._line(buf.decode().strip())
                    buf = b""
                elif c != b"\r":
                    buf += c

    def _line(self, line):
        if not line:
            self._out(self.BANNER if not self.lines else b"ok\r\n")
            return
        self.lines.append(line)
        if line == "$$":
            self._out(f"$100={self.spm[0]:.3f}\r\n$101={self.spm[1]:.3f}\r\n"
                      f"$110={self.max_rate[0]:.3f}\r\n$111={self.max_rate[1]:.3f}\r\nok\r\n".encode())
            return
        m = re.match(r"G1 X(-?[\d.]+) Y(-?[\d.]+) F([\d.]+)$", line)
        if m:
            self._position()
            self._from = list(self.pos)
            self._to = [float(m.group(1)), float(m.group(2))]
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
