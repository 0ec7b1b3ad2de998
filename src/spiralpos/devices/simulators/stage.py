"""A simulated two-axis stage of geared steppers on ball screws.

Each axis has a step counter (what a driver counts: the steps it *commanded*) and a
physical carriage position (where the stage *is*).  They part ways by

* missed steps: each commanded step is lost with probability ``missed_step_probability``
  (a binomial draw per move, from the injected generator);
* backlash: the carriage follows the motor through a play of ``backlash_mm``, so after a
  reversal the first ``backlash_mm`` of motor travel moves nothing;
* a scale error: the true steps per mm may differ from the nominal ones
  (``steps_per_mm_error``), which the stage calibration has to find;
* end stops: the carriage can not leave [0, stroke]; steps against a stop are lost;
* a stall: an axis set ``stalled`` (or stepped faster than ``max_step_rate_hz``) loses
  every step;
* a power cycle: :meth:`SimStage.power_cycle` zeroes the counters and disables the motors,
  but the carriage stays where it is - the incremental reference is gone.

Moves take ``max(|dx|, |dy|) / step_rate_hz`` of simulated time.  With ``realtime=True``
they run in a background thread in chunks (so ``stop()`` and ``Status.wait(timeout)``
can be exercised); by default they complete at once and advance the :class:`SimClock`.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from ...errors import ConfigError
from ..abc import AXES, Stage, Status
from .clock import SimClock

__all__ = ["SimAxis", "SimStage"]

# A 28BYJ/ST28-class geared stepper: 32 full steps x 64:1 gear = 2048 full steps per
# output turn, on an M3 screw (0.5 mm lead): 4096 full steps per mm, 0.244 um per step.
DEFAULT_STEPS_PER_MM = 4096.0


def _check(name, v, ok, allowed):
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float, np.integer, np.floating))
        or not math.isfinite(float(v))
        or not ok(float(v))
    ):
        raise ConfigError(name, v, allowed)
    return float(v)


@dataclass(frozen=True)
class SimAxis:
    """Parameters of one simulated axis (see the module docstring).

    Parameters
    ----------
    steps_per_mm : float
        Nominal steps per mm (what the stage reports).
    steps_per_mm_error : float
        Relative error of the nominal value: true = nominal * (1 + error).
    backlash_mm : float
        Play between motor and carriage, mm.
    missed_step_probability : float
        Probability that one commanded step is lost, 0 .. 1.
    max_step_rate_hz : float
        Fastest step rate the motor follows; faster stepping stalls it.
    stroke_mm : float
        Travel between the end stops, mm.
    """

    steps_per_mm: float = DEFAULT_STEPS_PER_MM
    steps_per_mm_error: float = 0.0
    backlash_mm: float = 0.0
    missed_step_probability: float = 0.0
    max_step_rate_hz: float = 1000.0
    stroke_mm: float = 50.0

    def __post_init__(self):
        _check("axis.steps_per_mm", self.steps_per_mm, lambda v: v > 0, "a finite number > 0")
        _check("axis.steps_per_mm_error", self.steps_per_mm_error, lambda v: -0.5 < v < 0.5, "in (-0.5, 0.5)")
        _check("axis.backlash_mm", self.backlash_mm, lambda v: 0 <= v < 1, "in [0, 1) mm")
        _check("axis.missed_step_probability", self.missed_step_probability, lambda v: 0 <= v < 1, "in [0, 1)")
        _check("axis.max_step_rate_hz", self.max_step_rate_hz, lambda v: v > 0, "a finite number > 0")
        _check("axis.stroke_mm", self.stroke_mm, lambda v: v > 0, "a finite number > 0")

    @property
    def true_steps_per_mm(self) -> float:
        return self.steps_per_mm * (1.0 + self.steps_per_mm_error)


class SimStage(Stage):
    """Simulated two-axis stepper stage.

    Parameters
    ----------
    axes : (SimAxis, SimAxis), optional
        Axis parameters (x, y); default: two ideal 50 mm axes of 4096 steps/mm.
    rng : numpy.random.Generator
        Source of every random draw (missed steps).
    clock : SimClock, optional
        Shared simulated clock (a new one by default).
    start_mm : (float, float)
        Physical start position of the carriages, mm; the counters start at the matching
        step count, as after homing.
    limits_steps : ((int, int), (int, int)), optional
        Soft limits; default: the full stroke of each axis.
    step_rate_hz : float, optional
        Commanded step rate; default: the slower axis' maximum.
    settle_s : float
        Simulated settling time added to every move.
    realtime : bool
        Run moves in a thread in (scaled) real time instead of at once.
    time_scale : float
        With ``realtime``, wall seconds per simulated second.
    """

    def __init__(
        self,
        axes=None,
        *,
        rng: np.random.Generator,
        clock: SimClock | None = None,
        start_mm=(0.0, 0.0),
        limits_steps=None,
        step_rate_hz: float | None = None,
        settle_s: float = 0.01,
        realtime: bool = False,
        time_scale: float = 1.0,
    ):
        if axes is None:
            axes = (SimAxis(), SimAxis())
        if len(axes) != 2 or not all(isinstance(a, SimAxis) for a in axes):
            raise ConfigError("stage.axes", axes, "two SimAxis")
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("stage.rng", rng, "a numpy.random.Generator")
        self.axes = tuple(axes)
        if limits_steps is None:
            limits_steps = tuple((0, int(math.floor(a.stroke_mm * a.steps_per_mm))) for a in self.axes)
        super().__init__(limits_steps, tuple(a.steps_per_mm for a in self.axes))
        self.rng = rng
        self.clock = clock if clock is not None else SimClock()
        self.settle_s = _check("stage.settle_s", settle_s, lambda v: v >= 0, ">= 0")
        self.step_rate_hz = _check(
            "stage.step_rate_hz",
            min(a.max_step_rate_hz for a in self.axes) if step_rate_hz is None else step_rate_hz,
            lambda v: v > 0,
            "a finite number > 0",
        )
        self.realtime = bool(realtime)
        self.time_scale = _check("stage.time_scale", time_scale, lambda v: v >= 0, ">= 0")
        self.stalled = [False, False]
        start = [
            _check(
                f"stage.start_mm.{ax}",
                v,
                lambda v, a=a: 0 <= v <= a.stroke_mm,
                f"within the stroke [0, {a.stroke_mm}] mm",
            )
            for ax, v, a in zip(AXES, start_mm, self.axes)
        ]
        self._carriage_mm = list(start)
        self._motor_mm = list(start)
        self._set_counter(*[int(round(v * a.steps_per_mm)) for v, a in zip(start, self.axes)])
        self._stop_flag = threading.Event()
        self.steps_commanded = [0, 0]
        self.steps_missed = [0, 0]
        self.steps_blocked = [0, 0]  # lost against an end stop
        self.power_cycles = 0

    # -- simulation-only read-out ---------------------------------------------------------
    def true_position_mm(self) -> tuple[float, float]:
        """Where the carriages physically are, mm (simulation only)."""
        with self._lock:
            return (self._carriage_mm[0], self._carriage_mm[1])

    def power_cycle(self) -> None:
        """Drop power: the counters restart at 0, motors disabled, carriages stay."""
        self.stop()
        with self._lock:
            self._set_counter(0, 0)
            self._enabled = False
            self.power_cycles += 1

    def stall(self, axis: str, stalled: bool = True) -> None:
        """Inject (or clear) a stalled axis: every step commanded to it is lost."""
        if axis not in AXES:
            raise ConfigError("stage.stall.axis", axis, "'x' or 'y'")
        self.stalled[AXES.index(axis)] = bool(stalled)

    # -- physics ----------------------------------------------------------------------------
    def _apply_steps(self, i: int, n: int) -> None:
        """Command ``n`` (signed) steps to axis ``i``: counter, lost steps, play, end stops."""
        if n == 0:
            return
        a = self.axes[i]
        k = abs(n)
        if self.stalled[i] or self.step_rate_hz > a.max_step_rate_hz:
            lost = k
        elif a.missed_step_probability > 0:
            lost = int(self.rng.binomial(k, a.missed_step_probability))
        else:
            lost = 0
        self._counter[i] += n
        self.steps_commanded[i] += k
        self.steps_missed[i] += lost
        self._motor_mm[i] += math.copysign(k - lost, n) / a.true_steps_per_mm
        half = a.backlash_mm / 2.0
        c = self._carriage_mm[i]
        m = self._motor_mm[i]
        if m - c > half:
            c = m - half
        elif c - m > half:
            c = m + half
        if not 0.0 <= c <= a.stroke_mm:
            # Against an end stop the carriage stops and the motor slips with it.
            cc = min(max(c, 0.0), a.stroke_mm)
            self.steps_blocked[i] += int(round(abs(c - cc) * a.true_steps_per_mm))
            self._motor_mm[i] += cc - c
            c = cc
        self._carriage_mm[i] = c

    def _duration_s(self, dx: int, dy: int) -> float:
        return max(abs(dx), abs(dy)) / self.step_rate_hz + self.settle_s

    def _start_move(self, target, status: Status) -> None:
        x0, y0 = self.position_steps()
        dx, dy = target[0] - x0, target[1] - y0
        self._stop_flag.clear()
        if not self.realtime:
            with self._lock:
                self._apply_steps(0, dx)
                self._apply_steps(1, dy)
            self.clock.advance(self._duration_s(dx, dy))
            status.set_finished()
            return
        self._thread = threading.Thread(
            target=self._run_realtime, args=(dx, dy, status), daemon=True, name="SimStage-move"
        )
        self._thread.start()

    def _run_realtime(self, dx: int, dy: int, status: Status) -> None:
        # Chunks of 10 ms of simulated time; both axes advance in proportion.
        n = max(abs(dx), abs(dy))
        chunk = max(1, int(self.step_rate_hz * 0.01))
        done = 0
        sent = [0, 0]
        try:
            while done < n:
                if self._stop_flag.is_set():
                    return  # stop() has failed the status already
                done = min(n, done + chunk)
                with self._lock:
                    for i, d in enumerate((dx, dy)):
                        want = int(round(d * done / n))
                        self._apply_steps(i, want - sent[i])
                        sent[i] = want
                dt = chunk / self.step_rate_hz
                self.clock.advance(dt)
                time.sleep(dt * self.time_scale)
            self.clock.advance(self.settle_s)
            status.set_finished()
        except BaseException as exc:  # pragma: no cover - reported through the status
            status.set_exception(exc)

    def _stop_motion(self) -> None:
        self._stop_flag.set()
        t = getattr(self, "_thread", None)
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
