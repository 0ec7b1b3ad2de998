"""Two stepper axes on NI-DAQmx digital lines through two L293 H-bridges (the paper's rig).

Wiring (``docs/hardware.md`` has the full pin map): each motor's two coils hang on one
L293; its four inputs 1A, 2A (coil A) and 3A, 4A (coil B) come from four digital lines,
and both enable pins (1,2EN and 3,4EN) from a fifth.  The default lines are those of an
NI USB-6001: x on P0.0-P0.3, y on P0.4-P0.7, enables on P1.0 (x) and P1.1 (y).

The lines are software-timed (the USB-6001 has no hardware-timed digital output): one
write of all ten line states per step tick, paced against a monotonic deadline.  Both
axes step together, the shorter move spread evenly over the longer (Bresenham).  On
stop, disable and close the coils are released (every line low), so nothing heats while
idle and a stopped stage can be moved by hand.

Sequences, as (1A, 2A, 3A, 4A) per step; +1 step walks forward through the table:

* full step (two coils on, most torque): 1010, 0110, 0101, 1001;
* half step (twice the resolution): 1000, 1010, 0010, 0110, 0100, 0101, 0001, 1001.

nidaqmx is imported here, lazily; without the NI driver it raises DaqNotFoundError,
which becomes one clear :class:`~spiralpos.errors.DeviceError`.
"""

from __future__ import annotations

import math
import threading
import time

from ...errors import ConfigError, DeviceError
from ..abc import Stage, Status

__all__ = ["DaqStage", "FULL_STEP", "HALF_STEP", "DEFAULT_LINES", "open_daq_task"]

FULL_STEP = ((1, 0, 1, 0), (0, 1, 1, 0), (0, 1, 0, 1), (1, 0, 0, 1))
HALF_STEP = (
    (1, 0, 0, 0),
    (1, 0, 1, 0),
    (0, 0, 1, 0),
    (0, 1, 1, 0),
    (0, 1, 0, 0),
    (0, 1, 0, 1),
    (0, 0, 0, 1),
    (1, 0, 0, 1),
)
SEQUENCES = {"full": FULL_STEP, "half": HALF_STEP}

#: line order of every write: x 1A 2A 3A 4A, y 1A 2A 3A 4A, x EN, y EN
DEFAULT_LINES = (
    "port0/line0",
    "port0/line1",
    "port0/line2",
    "port0/line3",
    "port0/line4",
    "port0/line5",
    "port0/line6",
    "port0/line7",
    "port1/line0",
    "port1/line1",
)


def open_daq_task(device: str, lines):
    """A nidaqmx Task with one digital output channel per line; DeviceError if impossible.

    Parameters
    ----------
    device : str
        The NI-DAQmx device's name, e.g. ``"Dev1"``.
    lines : iterable of str
        The digital lines, e.g. ``"port0/line0"``.

    Returns
    -------
    nidaqmx.Task
        The task, one channel per line (the caller closes it).

    Raises
    ------
    DeviceError
        nidaqmx or the NI-DAQmx driver is missing, the device is not present, or a channel
        can not be added.
    """
    try:
        import nidaqmx
        from nidaqmx.constants import LineGrouping
        from nidaqmx.errors import DaqNotFoundError
    except ImportError as exc:  # pragma: no cover - nidaqmx is in the hardware extra
        raise DeviceError(
            f"the NI-DAQmx backend needs the nidaqmx package (pip install 'spiralpos[hardware]'): {exc}"
        ) from None
    try:
        names = [d.name for d in nidaqmx.system.System.local().devices]
    except DaqNotFoundError:
        raise DeviceError(
            "NI-DAQmx driver not found on this computer (nidaqmx raised "
            "DaqNotFoundError): install NI-DAQmx, or use --sim"
        ) from None
    except nidaqmx.errors.DaqError as exc:
        raise DeviceError(f"NI-DAQmx: {exc}") from None
    if device not in names:
        raise DeviceError(f"NI-DAQmx device {device!r} not found; present: {', '.join(names) or 'none'}")
    try:
        task = nidaqmx.Task()
        for line in lines:
            task.do_channels.add_do_chan(f"{device}/{line}", line_grouping=LineGrouping.CHAN_PER_LINE)
    except nidaqmx.errors.DaqError as exc:
        raise DeviceError(f"NI-DAQmx {device}: {exc}") from None
    return task


class DaqStage(Stage):
    """Stepper stage on NI-DAQmx digital lines.

    Parameters
    ----------
    device : str
        NI-DAQmx device name, e.g. ``"Dev1"``.
    mode : {'half', 'full'}
        Step sequence; a counter step is one table entry (a half step in 'half').
    step_rate_hz : float
        Software-timed step rate (ticks per second).
    limits_steps : ((int, int), (int, int))
        Soft limits of the counters.
    steps_per_mm : (float, float)
        Nominal steps per mm (e.g. 8192 half steps per mm for a 2048-step geared motor on
        a 0.5 mm lead screw).
    lines : sequence of 10 str
        Line names in the order x 1A 2A 3A 4A, y 1A 2A 3A 4A, x EN, y EN.
    task_factory : callable, optional
        ``task_factory(device, lines) -> task`` with ``write(list_of_bool)`` and
        ``close()``; default opens a real nidaqmx task (tests pass a recording fake).
    """

    def __init__(
        self,
        device: str = "Dev1",
        *,
        mode: str = "half",
        step_rate_hz: float = 400.0,
        limits_steps=((0, 409_600), (0, 409_600)),
        steps_per_mm=(8192.0, 8192.0),
        lines=DEFAULT_LINES,
        task_factory=None,
    ):
        super().__init__(limits_steps, steps_per_mm)
        if mode not in SEQUENCES:
            raise ConfigError("daq.mode", mode, "'half' or 'full'")
        if not (isinstance(step_rate_hz, (int, float)) and math.isfinite(step_rate_hz) and 0 < step_rate_hz <= 5000):
            raise ConfigError("daq.step_rate_hz", step_rate_hz, "in (0, 5000] Hz (software timing)")
        lines = tuple(lines)
        if len(lines) != 10 or len(set(lines)) != 10:
            raise ConfigError("daq.lines", lines, "10 distinct line names")
        self.device = device
        self.mode = mode
        self.sequence = SEQUENCES[mode]
        self.step_rate_hz = float(step_rate_hz)
        self.lines = lines
        self._phase = [0, 0]  # index into the sequence, kept apart from the counters
        self._state = (False,) * 10
        self._stop_flag = threading.Event()
        self._thread: threading.Thread | None = None
        factory = task_factory if task_factory is not None else open_daq_task
        self._task = factory(device, lines)
        self._write(self._released())

    # -- line states ---------------------------------------------------------------------------
    def _released(self):
        return (False,) * 10

    def _energised(self):
        x = self.sequence[self._phase[0]]
        y = self.sequence[self._phase[1]]
        return tuple(bool(v) for v in (*x, *y, 1, 1))

    def _write(self, state) -> None:
        try:
            self._task.write(list(state))
        except Exception as exc:  # a driver error mid-move must not pass silently
            raise DeviceError(f"NI-DAQmx write failed on {self.device}: {exc}") from exc
        self._state = tuple(state)

    @property
    def line_state(self) -> tuple:
        return self._state

    # -- hooks -----------------------------------------------------------------------------------
    def _set_enabled(self, on: bool) -> None:
        self._write(self._energised() if on else self._released())

    def _start_move(self, target, status: Status) -> None:
        self._stop_flag.clear()
        x0, y0 = self.position_steps()
        if self._state == self._released():
            self._write(self._energised())  # after a stop: hold the present phase first
        self._thread = threading.Thread(
            target=self._run, args=(target[0] - x0, target[1] - y0, status), daemon=True, name=f"DaqStage-{self.device}"
        )
        self._thread.start()

    def _run(self, dx: int, dy: int, status: Status) -> None:
        n = max(abs(dx), abs(dy))
        period = 1.0 / self.step_rate_hz
        dirs = (1 if dx > 0 else -1, 1 if dy > 0 else -1)
        counts = (abs(dx), abs(dy))
        acc = [0, 0]
        deadline = time.perf_counter()
        try:
            for _ in range(n):
                if self._stop_flag.is_set():
                    return
                for k in range(2):
                    acc[k] += counts[k]
                    if acc[k] >= n:  # Bresenham: this axis steps on this tick
                        acc[k] -= n
                        self._phase[k] = (self._phase[k] + dirs[k]) % len(self.sequence)
                        with self._lock:
                            self._counter[k] += dirs[k]
                self._write(self._energised())
                deadline += period
                delay = deadline - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            status.set_finished()
        except BaseException as exc:
            try:
                self._write(self._released())
            except DeviceError:
                pass  # the line is already gone; report the first failure
            finally:
                status.set_exception(exc)

    def _stop_motion(self) -> None:
        self._stop_flag.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._write(self._released())

    def close(self) -> None:
        if self._task is None:
            return
        try:
            super().close()
            self._write(self._released())
        finally:
            task, self._task = self._task, None
            if task is not None:
                task.close()
