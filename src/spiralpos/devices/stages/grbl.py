"""Two axes on a GRBL-style G-code motion controller over a serial port (pyserial).

Protocol (GRBL 1.1; 0.9 status reports are read too):

* on connect: ``\\r\\n\\r\\n`` to wake the controller, its banner (``Grbl 1.1h ...``) is
  awaited for at most ``startup_s`` (opening the port resets an Arduino), then
  ``$$`` must answer with the settings and ``ok`` within ``timeout_s``: steps per mm
  come from ``$100``/``$101``, the top speeds from ``$110``/``$111`` (mm/min);
* ``G21 G90 G94`` once (mm, absolute, feed per minute);
* a move is ``G1 X.. Y.. F..`` in mm with 4 decimals, answered ``ok`` when queued;
  then ``?`` is polled until the report says ``Idle`` (``error:N`` and ``ALARM:N``
  become DeviceError);
* stop is the real-time feed hold ``!``, then the soft reset ``0x18`` (GRBL keeps its
  position after a reset from hold).

Counters are GRBL's machine position times its steps per mm, plus an offset of our own
(:meth:`set_position_steps` changes the offset, never GRBL's coordinates).  GRBL reports
positions to 0.001 mm; after an undisturbed move the counters take the commanded target.
Soft limits are ours and are checked before a line is sent; GRBL's own ($20) may be on
as well.
"""

from __future__ import annotations

import math
import re
import threading
import time

from ...errors import ConfigError, DeviceError, DeviceTimeoutError
from ..abc import Stage, Status

__all__ = ["GrblStage", "parse_status"]

_STATUS = re.compile(r"<([A-Za-z]+)[^|,>]*[|,]MPos:(-?[\d.]+),(-?[\d.]+)")
_SETTING = re.compile(r"^\$(\d+)=(-?[\d.]+)")


def parse_status(line: str):
    """('Idle', x_mm, y_mm) from a GRBL status report, or None."""
    m = _STATUS.search(line)
    if not m:
        return None
    return m.group(1), float(m.group(2)), float(m.group(3))


class GrblStage(Stage):
    """Stage on a GRBL controller.

    Parameters
    ----------
    port : str
        Serial port or pyserial URL (``/dev/ttyACM0``, ``COM3``, ``loop://``).
    baudrate : int
        115200 for GRBL 1.1.
    timeout_s : float
        Bound on every answer; a port that does not answer raises DeviceTimeoutError.
    startup_s : float
        How long to wait for the banner after opening (an Arduino resets on open).
    limits_steps : ((int, int), (int, int)), optional
        Soft limits; default 0 .. 50 mm of each axis.
    feed_mm_per_min : float, optional
        Feed of the moves; default the slower axis' ``$110``/``$111``.
    serial_factory : callable, optional
        ``serial_factory(port, baudrate, timeout) -> serial-like``; default
        ``serial.serial_for_url``.
    poll_s : float
        Interval of ``?`` status polls during a move.
    """

    def __init__(self, port: str, *, baudrate: int = 115200, timeout_s: float = 2.0,
                 startup_s: float = 2.5, limits_steps=None, feed_mm_per_min: float | None = None,
                 serial_factory=None, poll_s: float = 0.02):
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and timeout_s > 0):
            raise ConfigError("grbl.timeout_s", timeout_s, "> 0")
        self.port = port
        self.timeout_s = float(timeout_s)
        self.poll_s = float(poll_s)
        self._io = threading.RLock()
        self._ser = self._open(port, baudrate, serial_factory)
        try:
            self._wake(startup_s)
            settings = self._settings()
            spm = (settings.get(100), settings.get(101))
            if None in spm or min(spm) <= 0:
                raise DeviceError(f"GRBL on {port}: $$ gave no $100/$101 (steps per mm)")
            if limits_steps is None:
                limits_steps = tuple((0, int(50.0 * s)) for s in spm)
            super().__init__(limits_steps, spm)
            rates = [settings.get(110), settings.get(111)]
            feed = feed_mm_per_min if feed_mm_per_min is not None else min(r for r in rates if r) \
                if any(rates) else 100.0
            if not (math.isfinite(feed) and feed > 0):
                raise ConfigError("grbl.feed_mm_per_min", feed, "> 0")
            self.feed_mm_per_min = float(feed)
            self.step_rate_hz = feed / 60.0 * max(spm)
            self._offset = [0, 0]
            self._stopping = False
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
        return DeviceTimeoutError(f"no answer from a GRBL controller on {self.port} within "
                                  f"{self.timeout_s:g} s to {what} (wrong port or baud rate, or not GRBL?)")

    def _wake(self, startup_s: float) -> None:
        with self._io:
            self._send(b"\r\n\r\n")
            deadline = time.monotonic() + startup_s
            while True:
                line = self._readline(deadline)
                if line is None or line.startswith("Grbl"):
                    break
            self._ser.reset_input_buffer()

    def _command(self, line: str) -> list[str]:
        """Send one line, return the lines before its ``ok``; DeviceError on error/alarm."""
        with self._io:
            self._send(line.encode("ascii") + b"\n")
            deadline = time.monotonic() + self.timeout_s
            got = []
            while True:
                ans = self._readline(deadline)
                if ans is None:
                    raise self._no_answer(repr(line))
                if ans == "ok":
                    return got
                if ans.startswith(("error:", "ALARM:")):
                    raise DeviceError(f"GRBL on {self.port} refused {line!r}: {ans}")
                if ans.startswith(("<", "Grbl", "[MSG")):
                    continue  # late status reports and messages are not answers
                got.append(ans)

    def _settings(self) -> dict[int, float]:
        out = {}
        for ln in self._command("$$"):
            m = _SETTING.match(ln)
            if m:
                out[int(m.group(1))] = float(m.group(2))
        return out

    def query_status(self):
        """('Idle' | 'Run' | ..., x_mm, y_mm) from a ``?`` poll."""
        with self._io:
            self._send(b"?")
            deadline = time.monotonic() + self.timeout_s
            while True:
                ans = self._readline(deadline)
                if ans is None:
                    raise self._no_answer("a status query '?'")
                st = parse_status(ans)
                if st is not None:
                    return st
                if ans.startswith("ALARM:"):
                    raise DeviceError(f"GRBL on {self.port}: {ans}")

    def _sync_counters(self, target=None):
        state, x, y = self.query_status()
        raw = [x * self._steps_per_mm[0], y * self._steps_per_mm[1]]
        with self._lock:
            for k in range(2):
                c = int(round(raw[k])) + self._offset[k]
                # GRBL reports 0.001 mm; within that the commanded target is the truth.
                if target is not None and abs(raw[k] + self._offset[k] - target[k]) <= \
                        0.0015 * self._steps_per_mm[k]:
                    c = target[k]
                self._counter[k] = c
        return state

    # -- Stage hooks -------------------------------------------------------------------------
    def set_position_steps(self, x_steps: int, y_steps: int) -> None:
        have = self.position_steps()
        super().set_position_steps(x_steps, y_steps)
        self._offset[0] += int(x_steps) - have[0]
        self._offset[1] += int(y_steps) - have[1]

    def _start_move(self, target, status: Status) -> None:
        mm = [(target[k] - self._offset[k]) / self._steps_per_mm[k] for k in range(2)]
        self._command(f"G1 X{mm[0]:.4f} Y{mm[1]:.4f} F{self.feed_mm_per_min:.0f}")
        self._stopping = False
        threading.Thread(target=self._watch, args=(target, status), daemon=True,
                         name=f"GrblStage-{self.port}").start()

    def _watch(self, target, status: Status) -> None:
        try:
            while not status.done:
                if self._stopping:
                    return  # stop() fails the status
                state = self._sync_counters(target)
                if state == "Idle":
                    status.set_finished()
                    return
                if state.startswith("Alarm"):
                    raise DeviceError(f"GRBL on {self.port} in alarm during a move")
                time.sleep(self.poll_s)
        except BaseException as exc:
            if not status.done:
                status.set_exception(exc if isinstance(exc, DeviceError) else DeviceError(str(exc)))

    def _stop_motion(self) -> None:
        self._stopping = True
        with self._io:
            self._send(b"!")
            time.sleep(self.poll_s)
            self._send(b"\x18")
            deadline = time.monotonic() + self.timeout_s
            while True:  # wait for the banner of the reset, if it comes
                line = self._readline(deadline)
                if line is None or line.startswith("Grbl"):
                    break
            self._ser.reset_input_buffer()
        self._sync_counters()

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self._ser is not None and getattr(self._ser, "is_open", True):
                self._ser.close()
