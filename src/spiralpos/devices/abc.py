"""The device contracts: a camera, a two-axis stage and the status of a move.

One module of contracts, real and simulated backends beside each other
(``cameras/``, ``stages/``, ``simulators/``) and one conformance test-suite run
against every backend (``tests/devices/test_*_contract.py``).

Units: a :class:`Stage` speaks **steps** only (its counters, limits and moves).
Millimetres enter at one boundary, the stage-to-screen calibration
(:mod:`spiralpos.control.calibration`), so that no driver ever guesses a unit.

Moves are asynchronous: they return a :class:`Status` that can be waited on with a
timeout, as in ophyd.  Every move is checked against the soft limits *before* anything
moves (:class:`~spiralpos.errors.LimitError`, a ``ValueError``).
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, DeviceError, DeviceTimeoutError, LimitError

__all__ = ["Status", "Frame", "Camera", "Stage", "AXES"]

AXES = ("x", "y")


class Status:
    """The completion of one device action (a move), waitable with a timeout.

    A status finishes exactly once, either successfully or with an exception.
    ``wait`` re-raises that exception in the waiting thread.
    """

    def __init__(self, description: str = "move"):
        self.description = description
        self._event = threading.Event()
        self._exc: BaseException | None = None
        self._callbacks: list[Callable[[Status], None]] = []
        self._lock = threading.Lock()

    @classmethod
    def completed(cls, description: str = "move") -> Status:
        """A status that is already finished successfully."""
        st = cls(description)
        st.set_finished()
        return st

    @property
    def done(self) -> bool:
        return self._event.is_set()

    @property
    def success(self) -> bool:
        """True once finished without an exception (False while running)."""
        return self._event.is_set() and self._exc is None

    @property
    def exception(self) -> BaseException | None:
        return self._exc

    def set_finished(self) -> None:
        self._finish(None)

    def set_exception(self, exc: BaseException) -> None:
        self._finish(exc)

    def _finish(self, exc):
        with self._lock:
            if self._event.is_set():
                return  # a status finishes once; later reports are ignored
            self._exc = exc
            self._event.set()
            callbacks = list(self._callbacks)
        for cb in callbacks:
            cb(self)

    def add_callback(self, cb: Callable[[Status], None]) -> None:
        """Call ``cb(status)`` when finished (at once if it already is)."""
        with self._lock:
            if not self._event.is_set():
                self._callbacks.append(cb)
                return
        cb(self)

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until finished; raise its exception, or DeviceTimeoutError after ``timeout_s``."""
        if not self._event.wait(timeout_s):
            raise DeviceTimeoutError(f"{self.description} not finished within {timeout_s:g} s")
        if self._exc is not None:
            raise self._exc

    def __repr__(self):
        state = "running" if not self.done else ("ok" if self.success else f"failed: {self._exc}")
        return f"Status({self.description!r}, {state})"


@dataclass(frozen=True)
class Frame:
    """One camera frame.

    Parameters
    ----------
    image : ndarray
        2-D array (rows x cols), uint8 or uint16: the colour plane the camera was set to.
    timestamp_s : float
        Time of exposure on the camera's clock, s (monotonic; simulated time for the twin).
    index : int
        Running number of the frame since the camera was opened.
    truth : object, optional
        The true :class:`~spiralpos.pose.Pose` for simulated cameras, None for real ones.
    """

    image: np.ndarray
    timestamp_s: float
    index: int
    truth: object = None


class Camera(ABC):
    """A source of frames.  Use as a context manager or call open()/close()."""

    #: bound on the time one grab may take before DeviceTimeoutError, s
    timeout_s: float = 2.0

    def __init__(self):
        self._open = False

    @property
    def is_open(self) -> bool:
        return self._open

    def open(self) -> Camera:
        if not self._open:
            self._open_device()
            self._open = True
        return self

    def close(self) -> None:
        if self._open:
            self._open = False
            self._close_device()

    def grab(self, timeout_s: float | None = None) -> Frame:
        """The next frame; DeviceTimeoutError if none arrives within ``timeout_s`` (default ``self.timeout_s``)."""
        if not self._open:
            raise DeviceError(f"{type(self).__name__}: grab on a closed camera (call open() first)")
        t = self.timeout_s if timeout_s is None else float(timeout_s)
        if not (math.isfinite(t) and t > 0):
            raise ConfigError("camera.timeout_s", timeout_s, "a finite number > 0")
        return self._grab(t)

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    @abstractmethod
    def _open_device(self) -> None: ...

    @abstractmethod
    def _close_device(self) -> None: ...

    @abstractmethod
    def _grab(self, timeout_s: float) -> Frame: ...


@dataclass(frozen=True)
class _Limits:
    lo: int
    hi: int


class Stage(ABC):
    """A two-axis stepper stage, in steps.

    Subclasses implement ``_start_move(target, status)`` (begin moving the counters to
    ``target``, finish ``status`` when done, keep ``self._counter`` up to date step by
    step), ``_stop_motion()`` and, if they have hardware to switch, ``_set_enabled``.

    Parameters
    ----------
    limits_steps : ((int, int), (int, int))
        Soft limits of the step counters, inclusive, per axis (x, y).
    steps_per_mm : (float, float)
        The nominal conversion, for information and for the calibration's first guess;
        the stage itself never converts.
    """

    def __init__(self, limits_steps, steps_per_mm):
        lim = []
        for ax, (lo, hi) in zip(AXES, limits_steps):
            if int(lo) != lo or int(hi) != hi or lo >= hi:
                raise ConfigError(f"stage.limits_steps.{ax}", (lo, hi), "two integers lo < hi")
            lim.append(_Limits(int(lo), int(hi)))
        self._limits = tuple(lim)
        spm = tuple(float(v) for v in steps_per_mm)
        for ax, v in zip(AXES, spm):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"stage.steps_per_mm.{ax}", v, "a finite number > 0")
        self._steps_per_mm = spm
        self._counter = [0, 0]
        self._enabled = False
        self._moving: Status | None = None
        self._lock = threading.RLock()

    # -- read-out -------------------------------------------------------------------
    @property
    def limits_steps(self) -> tuple[tuple[int, int], tuple[int, int]]:
        return tuple((lim.lo, lim.hi) for lim in self._limits)

    @property
    def steps_per_mm(self) -> tuple[float, float]:
        return self._steps_per_mm

    @property
    def enabled(self) -> bool:
        return self._enabled

    @property
    def moving(self) -> bool:
        st = self._moving
        return st is not None and not st.done

    def position_steps(self) -> tuple[int, int]:
        """The step counters (x, y): steps commanded, not where the carriage is."""
        with self._lock:
            return (int(self._counter[0]), int(self._counter[1]))

    # -- checks -----------------------------------------------------------------------
    def check_target(self, target_steps) -> tuple[int, int]:
        """Validate a target in steps; LimitError if outside the soft limits.  Moves nothing."""
        out = []
        for ax, lim, v in zip(AXES, self._limits, target_steps):
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer, float, np.floating)):
                raise ConfigError(f"stage.target.{ax}", v, "an integer number of steps")
            if not math.isfinite(float(v)) or float(v) != int(v):
                raise ConfigError(f"stage.target.{ax}", v, "an integer number of steps")
            v = int(v)
            if not lim.lo <= v <= lim.hi:
                raise LimitError(
                    f"{ax} target {v} steps is outside the soft limits [{lim.lo}, {lim.hi}]; nothing moved"
                )
            out.append(v)
        return (out[0], out[1])

    # -- commands ---------------------------------------------------------------------
    def move_to_steps(self, x_steps, y_steps) -> Status:
        """Move the counters to (x, y) steps.  Checked before anything moves."""
        target = self.check_target((x_steps, y_steps))
        with self._lock:
            if not self._enabled:
                raise DeviceError(f"{type(self).__name__}: stage is disabled (call enable() first)")
            if self.moving:
                raise DeviceError(f"{type(self).__name__}: a move is already running")
            st = Status(f"{type(self).__name__} move to {target}")
            self._moving = st
        if target == self.position_steps():
            st.set_finished()
            return st
        try:
            self._start_move(target, st)
        except BaseException as exc:
            st.set_exception(exc)
            raise
        return st

    def move_by_steps(self, dx_steps, dy_steps) -> Status:
        """Move by (dx, dy) steps from the present counters."""
        d = []
        for ax, v in zip(AXES, (dx_steps, dy_steps)):
            if (
                isinstance(v, (bool, np.bool_))
                or not isinstance(v, (int, np.integer, float, np.floating))
                or not math.isfinite(float(v))
                or float(v) != int(v)
            ):
                raise ConfigError(f"stage.delta.{ax}", v, "an integer number of steps")
            d.append(int(v))
        x, y = self.position_steps()
        return self.move_to_steps(x + d[0], y + d[1])

    def set_position_steps(self, x_steps: int, y_steps: int) -> None:
        """Re-reference the counters (no motion), e.g. from an absolute fix after a power cycle."""
        if self.moving:
            raise DeviceError(f"{type(self).__name__}: can not re-reference while moving")
        for ax, v in zip(AXES, (x_steps, y_steps)):
            if isinstance(v, bool) or int(v) != v:
                raise ConfigError(f"stage.position.{ax}", v, "an integer number of steps")
        with self._lock:
            self._set_counter(int(x_steps), int(y_steps))

    def stop(self) -> None:
        """Stop at once; the running move's status fails with DeviceError('stopped')."""
        self._stop_motion()
        st = self._moving
        if st is not None and not st.done:
            st.set_exception(DeviceError(f"{type(self).__name__}: move stopped"))

    def enable(self) -> None:
        self._set_enabled(True)
        self._enabled = True

    def disable(self) -> None:
        if self.moving:
            self.stop()
        self._set_enabled(False)
        self._enabled = False

    def close(self) -> None:
        """Stop, release the motors and the connection.  Safe to call twice."""
        if self._enabled:
            self.disable()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- backend hooks ----------------------------------------------------------------
    def _set_counter(self, x: int, y: int) -> None:
        self._counter[0], self._counter[1] = x, y

    @abstractmethod
    def _start_move(self, target: tuple[int, int], status: Status) -> None: ...

    @abstractmethod
    def _stop_motion(self) -> None: ...

    def _set_enabled(self, on: bool) -> None:  # noqa: B027  (hardware-free stages need nothing)
        pass


def wait_all(statuses, timeout_s: float) -> None:
    """Wait for several statuses with one overall deadline."""
    deadline = time.monotonic() + timeout_s
    for st in statuses:
        st.wait(max(0.0, deadline - time.monotonic()) or 1e-6)
