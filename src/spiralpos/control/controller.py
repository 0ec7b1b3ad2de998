"""The closed loop: locate, error in stage axes, step command, repeat.

:meth:`Controller.move_to` takes a target on the *screen* (mm, the absolute frame the
pattern defines) and drives the stage until a fix says the camera is within the
tolerance of it:

1. a fresh fix (:class:`~spiralpos.control.sensing.FixSource`; a frame without a fix
   pauses the loop, bounded retries, then the stage stops and the error says why);
2. the fix is *gated* against where the counters and the calibration put the camera: the
   gate is ``gate_floor_mm`` + ``gate_sigmas`` fix sigmas + the backlash + the
   ``missed_step_budget`` (plus ``gate_sigmas`` of the calibration's ``scale_sigma``) of the
   travel commanded since the last consistent fix, and until a fix has confirmed the
   counters once ``start_gate_mm`` + ``gate_sigmas`` of its ``origin_sigma_mm``.  A fix
   inside it re-references the counters (missed steps stay corrected, the soft limits
   stay physical); a fix outside it is re-grabbed (``inconsistent_retries`` times), then
   the move fails with ``inconsistent_fix`` - a wrong fix never moves the counters.
   Over one move the re-references are bounded the same way in total (no ratchet).
   After a power cycle the counters are re-established only explicitly, by
   :meth:`Controller.reference_from_fixes` (several fresh fixes that agree);
3. the target's counters are checked against the soft limits *before anything moves*
   (:class:`~spiralpos.errors.LimitError`), and so is every command, in the counters'
   frame; a command is also bounded in length (what the target needs plus the gate, the
   approach room and the backlash, and never more than ``max_command_steps``);
4. error -> steps through the stage calibration; backlash handling: every axis finishes
   its approach in one direction (``approach``), overshooting by the backlash plus a
   margin when it has to go the other way, and every reversal adds the backlash steps;
5. move, wait (bounded), check that each commanded axis did move (a stalled axis is
   named), repeat - at most ``max_iterations`` commands and ``max_seconds``.

:meth:`Controller.halt` (any thread) ends the running move within one command: the
command in flight is stopped, no command is sent after it, and the move fails with
``halted``.

Every iteration is recorded (:class:`IterationRecord`, frozen); the result
(:class:`MoveResult`) carries the trace.  A failed move raises :class:`ControlError`
with ``cause`` one of 'no_fix', 'frozen_camera', 'camera_timeout', 'camera_error',
'stalled_axis', 'not_converged', 'timeout', 'limit', 'inconsistent_fix',
'command_bound', 'halted', and the result in ``.result``.
:class:`DeadReckoning` is the incremental comparison: counts steps, never looks.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..devices.abc import AXES
from ..errors import ConfigError, DeviceError, LimitError
from .calibration import StageCalibration
from .sensing import FixSource, SensingError

__all__ = ["Controller", "DeadReckoning", "MoveResult", "IterationRecord", "ControlError", "default_tolerance_um"]

CAUSES = (
    "no_fix",
    "frozen_camera",
    "camera_timeout",
    "camera_error",
    "stalled_axis",
    "not_converged",
    "timeout",
    "limit",
    "inconsistent_fix",
    "command_bound",
    "halted",
)


@dataclass(frozen=True)
class IterationRecord:
    """One pass of the loop: the fix it used and the command it gave (0, 0 when done)."""

    iteration: int
    t_s: float
    frame_index: int
    x_mm: float
    y_mm: float
    error_x_um: float
    error_y_um: float
    error_um: float
    counter_x: int
    counter_y: int
    command_x: int
    command_y: int
    backlash_x: int
    backlash_y: int
    rereferenced_x: int
    rereferenced_y: int
    no_fix_frames: int
    note: str = ""


@dataclass(frozen=True)
class MoveResult:
    """Outcome of one :meth:`Controller.move_to`.

    ``status`` is 'ok' or a failure cause; ``x_mm``, ``y_mm`` the last fix; ``error_um``
    its distance to the target; ``iterations`` the number of step commands; ``seconds``
    on the controller's clock (simulated time on the twin), ``wall_seconds`` real time.
    """

    status: str
    reason: str
    target_x_mm: float
    target_y_mm: float
    x_mm: float
    y_mm: float
    error_um: float
    tolerance_um: float
    iterations: int
    seconds: float
    wall_seconds: float
    steps_commanded: tuple
    trace: tuple

    @property
    def success(self) -> bool:
        return self.status == "ok"

    def to_dict(self, *, trace: bool = False) -> dict:
        d = {
            k: getattr(self, k)
            for k in (
                "status",
                "reason",
                "target_x_mm",
                "target_y_mm",
                "x_mm",
                "y_mm",
                "error_um",
                "tolerance_um",
                "iterations",
                "seconds",
                "wall_seconds",
            )
        }
        d["steps_commanded"] = list(self.steps_commanded)
        if trace:
            d["trace"] = [asdict(r) for r in self.trace]
        return d


class ControlError(DeviceError):
    """A move that did not reach its target; the stage has been stopped."""

    def __init__(self, result: MoveResult):
        self.result = result
        self.cause = result.status
        super().__init__(
            f"move to ({result.target_x_mm:.4f}, {result.target_y_mm:.4f}) mm failed: {result.status}: {result.reason}"
        )


def default_tolerance_um(calibration: StageCalibration) -> float:
    """0.25 um, or one step where a step is coarser.

    Parameters
    ----------
    calibration : StageCalibration
        The stage's calibration (its step per axis, um).

    Returns
    -------
    float
        The tolerance, um.
    """
    return max(0.25, *calibration.step_um)


def _finite_target(x_mm, y_mm):
    out = []
    for name, v in (("target.x_mm", x_mm), ("target.y_mm", y_mm)):
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float, np.integer, np.floating))
            or not math.isfinite(float(v))
        ):
            raise ConfigError(name, v, "a finite number of mm")
        out.append(float(v))
    return out


class Controller:
    """Closed-loop positioning of ``stage`` from fixes of ``camera`` frames.

    Parameters
    ----------
    stage : Stage
        An enabled stage.
    camera : Camera
        An open camera riding on it.
    locate : callable
        ``locate(frame, prior) -> fix`` (``spiralpos.locate`` bound to the pattern, or the
        truth-based stub).
    calibration : StageCalibration
        Steps <-> screen mm.
    clock : callable, optional
        Time source for the time bound and the trace (the simulated clock on the twin).
    max_iterations : int
        Step commands per move at most.
    max_seconds : float
        Time per move at most (on ``clock``).
    fix_retries, frozen_retries : int
        See :class:`FixSource`.
    approach : (int, int)
        Direction (+1 or -1) in which each axis finishes its moves.
    overshoot_margin_steps : int
        Extra steps beyond the backlash when an axis has to turn round.
    stall_fraction : float
        An axis that moves less than this fraction of a command is not following.
    stall_min_steps : int
        Commands shorter than this are not judged for stalls (locator noise, backlash).
    stall_iterations : int
        Consecutive non-following commands that make an axis 'stalled'.
    takeup_fraction : float
        Part of the calibrated backlash added to a command that reverses an axis.
    confidence_sigmas : float
        A move is done when error + this many fix sigmas (if the fix reports them) is
        within the tolerance.
    move_timeout_s : float, optional
        Bound on one move; default: twice its duration at the stage's step rate + 5 s.
    rereference : bool
        Re-reference the counters to every fix that passes the gate (default).  Off, the
        fixes only steer and are still gated.
    gate_floor_mm : float
        Smallest distance a fix may be from where the counters put the camera, mm
        (default 0.02 mm: a quarter of the phone LCD's 78 um pitch, so a fix one lattice
        period off never passes at rest).
    gate_sigmas : float
        Fix sigmas added to the gate.
    missed_step_budget : float
        Fraction of the travel commanded since the last consistent fix by which the
        carriage may differ from its counters (missed steps plus the calibration's scale
        error), in the gate.
    inconsistent_retries : int
        Fresh frames tried after a fix outside the gate before the move fails.
    max_command_steps : int, optional
        Longest command per axis; default the span of the soft limits.
    start_gate_mm : float
        Added to the gate until a fix has confirmed the counters once (the calibration's
        origin error and the missed steps before this controller took over); default
        0.25 mm, well below the 3 mm a wrong fix was once trusted with.
    """

    def __init__(
        self,
        stage,
        camera,
        locate,
        calibration: StageCalibration,
        *,
        clock=None,
        max_iterations: int = 25,
        max_seconds: float = 3600.0,
        fix_retries: int = 5,
        frozen_retries: int = 3,
        approach=(1, 1),
        overshoot_margin_steps: int = 8,
        stall_fraction: float = 0.2,
        stall_min_steps: int = 40,
        stall_iterations: int = 2,
        move_timeout_s: float | None = None,
        rereference: bool = True,
        takeup_fraction: float = 0.75,
        confidence_sigmas: float = 2.0,
        gate_floor_mm: float = 0.02,
        gate_sigmas: float = 5.0,
        missed_step_budget: float = 0.1,
        inconsistent_retries: int = 2,
        max_command_steps: int | None = None,
        start_gate_mm: float = 0.25,
    ):
        if not isinstance(calibration, StageCalibration):
            raise ConfigError("control.calibration", type(calibration).__name__, "a StageCalibration")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or not 1 <= max_iterations <= 10_000:
            raise ConfigError("control.max_iterations", max_iterations, "an integer in 1 .. 10000")
        if not (math.isfinite(max_seconds) and max_seconds > 0):
            raise ConfigError("control.max_seconds", max_seconds, "> 0")
        if tuple(approach) not in {(a, b) for a in (1, -1) for b in (1, -1)}:
            raise ConfigError("control.approach", approach, "two of +1 / -1")
        if not 0 < stall_fraction < 1:
            raise ConfigError("control.stall_fraction", stall_fraction, "in (0, 1)")
        self.stage = stage
        self.camera = camera
        self.calibration = calibration
        self.clock = clock if clock is not None else time.monotonic
        self.max_iterations = max_iterations
        self.max_seconds = float(max_seconds)
        self.approach = tuple(int(a) for a in approach)
        self.overshoot_margin_steps = int(overshoot_margin_steps)
        self.stall_fraction = float(stall_fraction)
        self.stall_min_steps = int(stall_min_steps)
        self.stall_iterations = int(stall_iterations)
        self.move_timeout_s = move_timeout_s
        self.rereference = bool(rereference)
        if not 0 <= takeup_fraction <= 1:
            raise ConfigError("control.takeup_fraction", takeup_fraction, "in [0, 1]")
        if not (math.isfinite(confidence_sigmas) and confidence_sigmas >= 0):
            raise ConfigError("control.confidence_sigmas", confidence_sigmas, ">= 0")
        self.takeup_fraction = float(takeup_fraction)
        self.round_bias = 0.3
        self.prior_max_uncertainty_mm = 0.015  # a fifth of the phone LCD's 78 um pitch
        self.confidence_sigmas = float(confidence_sigmas)
        for name, v, ok in (
            ("gate_floor_mm", gate_floor_mm, lambda v: 0 < v <= 10),
            ("gate_sigmas", gate_sigmas, lambda v: 0 <= v <= 100),
            ("missed_step_budget", missed_step_budget, lambda v: 0 <= v < 1),
            ("start_gate_mm", start_gate_mm, lambda v: 0 <= v <= 10),
        ):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok(v):
                raise ConfigError(
                    f"control.{name}",
                    v,
                    {
                        "gate_floor_mm": "in (0, 10] mm",
                        "gate_sigmas": "in [0, 100]",
                        "missed_step_budget": "in [0, 1)",
                        "start_gate_mm": "in [0, 10] mm",
                    }[name],
                )
        if (
            isinstance(inconsistent_retries, bool)
            or not isinstance(inconsistent_retries, int)
            or not 0 <= inconsistent_retries <= 100
        ):
            raise ConfigError("control.inconsistent_retries", inconsistent_retries, "an integer in 0 .. 100")
        span = max(hi - lo for lo, hi in stage.limits_steps)
        if max_command_steps is None:
            max_command_steps = span
        if (
            isinstance(max_command_steps, bool)
            or not isinstance(max_command_steps, int)
            or not 1 <= max_command_steps <= span
        ):
            raise ConfigError(
                "control.max_command_steps",
                max_command_steps,
                f"an integer in 1 .. {span} (the span of the soft limits)",
            )
        self.gate_floor_mm = float(gate_floor_mm)
        self.start_gate_mm = float(start_gate_mm)
        self._confirmed = False  # has a fix confirmed the counters yet?
        self.gate_sigmas = float(gate_sigmas)
        self.missed_step_budget = float(missed_step_budget)
        self.inconsistent_retries = inconsistent_retries
        self.max_command_steps = max_command_steps
        self.fixes = FixSource(camera, locate, fix_retries=fix_retries, frozen_retries=frozen_retries)
        self._last_dir = [0, 0]  # direction of each axis' last commanded motion
        self._last_fix = None
        self._last_frame = None
        # Travel (steps per axis) commanded since the counters were last confirmed by a fix.
        self._unverified = [0, 0]
        # halt(): the running move's cancel flag; commands go out under _command_lock only.
        self._command_lock = threading.Lock()
        self._cancel: threading.Event | None = None
        self.fixes_refused = 0

    # -- helpers ---------------------------------------------------------------------------
    @property
    def backlash_steps(self) -> tuple[int, int]:
        return tuple(int(round(b)) for b in self.calibration.backlash_steps)

    @property
    def overshoot_steps(self) -> tuple[int, int]:
        return tuple(b + self.overshoot_margin_steps if b > 0 else 0 for b in self.backlash_steps)

    def _timeout_for(self, dx: int, dy: int) -> float:
        if self.move_timeout_s is not None:
            return self.move_timeout_s
        rate = getattr(self.stage, "step_rate_hz", None) or 100.0
        return 2.0 * max(abs(dx), abs(dy)) / rate + 5.0

    def locate_now(self, prior=None):
        """A fresh fix (and its frame) without moving; SensingError if there is none.

        ``prior`` (a Pose, or None for a full search) is handed to the locator.
        """
        after = self._last_frame.timestamp_s if self._last_frame is not None else None
        fix, frame = self.fixes.fresh(after_s=after, prior=prior)
        self._last_fix, self._last_frame = fix, frame
        return fix, frame

    def _predicted_prior(self, fix, command_steps):
        """Where the camera should be after ``command_steps``, as a Pose for the locator -
        only when the prediction is good to a fraction of an LCD pitch (a prior that is
        pitches off would make the locator pick a wrong lattice period), else None."""
        from ..pose import Pose

        theta = getattr(fix, "theta_rad", math.nan)
        scale = getattr(fix, "scale_mm_per_px", math.nan)
        if not (math.isfinite(theta) and math.isfinite(scale) and scale > 0):
            return None
        d_mm = self.calibration.matrix @ np.asarray(command_steps, float)
        # missed steps (a few %), backlash and the calibration's error bound the prediction
        uncertainty_mm = 0.1 * float(np.hypot(*d_mm)) + max(self.calibration.backlash_mm) + 1e-3
        if uncertainty_mm > self.prior_max_uncertainty_mm:
            return None
        return Pose(fix.x_mm + float(d_mm[0]), fix.y_mm + float(d_mm[1]), theta, scale)

    # -- the gate ------------------------------------------------------------------------------
    def predicted_mm(self) -> np.ndarray:
        """Where the counters and the calibration put the camera, screen mm."""
        return self.calibration.steps_to_screen(self.stage.position_steps())

    def gate_mm(self, fix=None, travel_steps=None) -> float:
        """Largest distance a fix may be from :meth:`predicted_mm` to be trusted, mm.

        ``travel_steps`` (per axis) is the motion commanded since the counters were last
        confirmed (default: the controller's own count).
        """
        t = np.abs(np.asarray(self._unverified if travel_steps is None else travel_steps, float))
        travel_mm = float(np.hypot(*(np.abs(self.calibration.matrix) @ t)))
        sig = [getattr(fix, n, math.nan) for n in ("sigma_x_mm", "sigma_y_mm")] if fix is not None else []
        sig_mm = float(np.hypot(*[v if math.isfinite(v) else 0.0 for v in sig])) if sig else 0.0
        cal = self.calibration
        start = 0.0 if self._confirmed else self.start_gate_mm + self.gate_sigmas * cal.origin_sigma_mm
        return (
            self.gate_floor_mm
            + self.gate_sigmas * sig_mm
            + float(np.hypot(*cal.backlash_mm))
            + (self.missed_step_budget + self.gate_sigmas * cal.scale_sigma) * travel_mm
            + start
        )

    def fix_offset_mm(self, fix) -> float:
        """Distance of a fix from where the counters put the camera, mm."""
        return float(np.hypot(*(np.array([fix.x_mm, fix.y_mm]) - self.predicted_mm())))

    def reference(self, fix=None) -> tuple[int, int]:
        """Set the counters to the ones the calibration gives for a fix; returns the change.

        Only a fix inside :meth:`gate_mm` re-references; any other raises
        :class:`ControlError` (``inconsistent_fix``) and the counters stay.  After a power
        cycle (counters lost) use :meth:`reference_from_fixes`.
        """
        if fix is None:
            fix, _ = self.locate_now()
        off, gate = self.fix_offset_mm(fix), self.gate_mm(fix)
        if not off <= gate:
            self.fixes_refused += 1
            raise ControlError(
                self._bare_result(
                    "inconsistent_fix",
                    f"fix ({fix.x_mm:.4f}, {fix.y_mm:.4f}) mm is {off:.4f} mm from "
                    f"where the counters put the camera (gate {gate:.4f} mm); counters kept",
                    fix,
                )
            )
        return self._set_counters_from(fix)

    def _set_counters_from(self, fix) -> tuple[int, int]:
        want = np.round(self.calibration.screen_to_steps((fix.x_mm, fix.y_mm))).astype(int)
        have = self.stage.position_steps()
        delta = (int(want[0] - have[0]), int(want[1] - have[1]))
        if delta != (0, 0):
            self.stage.set_position_steps(int(want[0]), int(want[1]))
        self._unverified = [0, 0]
        self._confirmed = True
        return delta

    def reference_from_fixes(self, n: int = 3) -> tuple[int, int]:
        """Re-establish lost counters (a power cycle) from ``n`` fresh fixes that agree.

        The explicit, deliberate re-reference: the fixes must agree within the gate's
        floor (plus their sigmas) and put the camera inside the soft limits; otherwise
        ControlError (``inconsistent_fix``) and the counters stay.  Returns the change.
        """
        if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 50:
            raise ConfigError("reference_from_fixes.n", n, "an integer in 2 .. 50")
        if self.stage.moving:
            raise DeviceError("can not re-reference while the stage moves")
        fixes = [self.locate_now()[0] for _ in range(n)]
        xy = np.array([[f.x_mm, f.y_mm] for f in fixes])
        spread = float(np.hypot(*(xy.max(0) - xy.min(0))))
        gate = self.gate_mm(fixes[0], travel_steps=(0, 0))
        if not spread <= gate:
            raise ControlError(
                self._bare_result(
                    "inconsistent_fix",
                    f"{n} fixes spread over {spread:.4f} mm (more than {gate:.4f} mm); counters kept",
                    fixes[-1],
                )
            )
        mean = xy.mean(0)
        c = self.calibration.screen_to_steps(mean)
        for k, ax in enumerate(AXES):
            lo, hi = self.stage.limits_steps[k]
            if not lo <= c[k] <= hi:
                raise ControlError(
                    self._bare_result(
                        "inconsistent_fix",
                        f"the fixes put {ax} at counter {c[k]:.0f}, outside the soft "
                        f"limits [{lo}, {hi}]; counters kept",
                        fixes[-1],
                    )
                )
        from types import SimpleNamespace

        return self._set_counters_from(SimpleNamespace(x_mm=float(mean[0]), y_mm=float(mean[1])))

    def _bare_result(self, status, reason, fix=None) -> MoveResult:
        x = fix.x_mm if fix is not None else math.nan
        y = fix.y_mm if fix is not None else math.nan
        return MoveResult(status, reason, math.nan, math.nan, x, y, math.nan, math.nan, 0, 0.0, 0.0, (0, 0), ())

    # -- halt -------------------------------------------------------------------------------------
    def halt(self) -> None:
        """Stop the running move from any thread: the command in flight is stopped and no
        command goes out after this returns; the move fails with ``halted``."""
        with self._command_lock:
            if self._cancel is not None:
                self._cancel.set()
            self.stage.stop()

    def target_steps(self, x_mm: float, y_mm: float) -> tuple[int, int]:
        """Counters of a screen target; LimitError if they, or the approach to them, leave the soft limits."""
        x_mm, y_mm = _finite_target(x_mm, y_mm)
        c = self.calibration.screen_to_steps((x_mm, y_mm))
        over = self.overshoot_steps
        for k, ax in enumerate(AXES):
            lo, hi = self.stage.limits_steps[k]
            # room for an approach from the far side
            need_lo = c[k] - (over[k] if self.approach[k] > 0 else 0)
            need_hi = c[k] + (over[k] if self.approach[k] < 0 else 0)
            if not (lo <= need_lo and need_hi <= hi):
                raise LimitError(
                    f"target ({x_mm:.4f}, {y_mm:.4f}) mm needs {ax} counter {c[k]:.0f} steps, outside "
                    f"the soft limits [{lo}, {hi}] (with {over[k]} steps of approach room); nothing moved"
                )
        return (int(round(c[0])), int(round(c[1])))

    def reachable_box_mm(self, margin_steps: int = 0) -> np.ndarray:
        """Screen corners (4 x 2, mm) of the soft-limit rectangle, ``margin_steps`` inside."""
        (xl, xh), (yl, yh) = self.stage.limits_steps
        m = margin_steps + max(self.overshoot_steps)
        pts = [(xl + m, yl + m), (xh - m, yl + m), (xh - m, yh - m), (xl + m, yh - m)]
        return np.array([self.calibration.steps_to_screen(p) for p in pts])

    # -- the loop -------------------------------------------------------------------------------
    def move_to(
        self, x_mm: float, y_mm: float, tolerance_um: float | None = None, *, cancel: threading.Event | None = None
    ) -> MoveResult:
        """Drive the camera to screen point (x, y) mm within ``tolerance_um``.

        ``cancel`` (optional): an event that ends the move as :meth:`halt` does, also if it
        is set before the move begins (a queued move that was cancelled never starts).

        Raises
        ------
        ConfigError
            Non-finite target or a tolerance below what one step can resolve.
        LimitError
            The target is outside the soft limits (checked before anything moves).
        ControlError
            The move failed (the stage is stopped; ``.cause`` and ``.result`` say why).
        """
        tx, ty = _finite_target(x_mm, y_mm)
        step_um = max(self.calibration.step_um)
        if tolerance_um is None:
            tol = default_tolerance_um(self.calibration)
        else:
            if (
                isinstance(tolerance_um, bool)
                or not isinstance(tolerance_um, (int, float))
                or not math.isfinite(tolerance_um)
                or tolerance_um <= 0
            ):
                raise ConfigError("tolerance_um", tolerance_um, "a finite number > 0")
            if tolerance_um < step_um / math.sqrt(2):
                raise ConfigError(
                    "tolerance_um",
                    tolerance_um,
                    f">= {step_um / math.sqrt(2):.3f} um (0.71 step of this stage; a step is {step_um:.3f} um)",
                )
            tol = float(tolerance_um)
        # Cheap check first, from the calibration alone: nothing is grabbed or moved.
        self.target_steps(tx, ty)
        with self._command_lock:
            self._cancel = cancel if cancel is not None else threading.Event()
        try:
            return self._loop(tx, ty, tol, self._cancel)
        except (ControlError, LimitError):
            raise  # the stage is stopped already, or never moved
        except BaseException:
            # Anything else (a locator bug, a driver fault, Ctrl-C): stop first, then report.
            try:
                self.stage.stop()
            finally:
                raise
        finally:
            with self._command_lock:
                self._cancel = None

    def _loop(self, tx: float, ty: float, tol: float, cancel: threading.Event) -> MoveResult:
        target = np.array([tx, ty])
        A_inv_abs = np.abs(np.linalg.inv(self.calibration.matrix))

        t0, w0 = self.clock(), time.perf_counter()
        trace: list[IterationRecord] = []
        sent = [0, 0]
        stall_count = [0, 0]
        shift_total = np.zeros(2)  # re-references of this move, steps (signed)
        fix = None
        frame = None
        iteration = 0
        nofix0 = self.fixes.no_fix_frames
        reref = (0, 0)
        start_allowance = (
            0.0 if self._confirmed else self.start_gate_mm + self.gate_sigmas * self.calibration.origin_sigma_mm
        )

        def finish(status, reason):
            x = fix.x_mm if fix is not None else math.nan
            y = fix.y_mm if fix is not None else math.nan
            err = float(np.hypot(x - tx, y - ty)) * 1e3 if fix is not None else math.nan
            res = MoveResult(
                status,
                reason,
                tx,
                ty,
                x,
                y,
                err,
                tol,
                iteration,
                self.clock() - t0,
                time.perf_counter() - w0,
                tuple(sent),
                tuple(trace),
            )
            if status != "ok":
                try:
                    self.stage.stop()
                finally:
                    raise ControlError(res)
            return res

        def check_cancel():
            if cancel.is_set():
                finish("halted", f"halted after {iteration} command{'s' if iteration != 1 else ''}")

        def fresh(prior=None):
            nonlocal fix, frame
            check_cancel()
            try:
                f, fr = self.locate_now(prior)
            except SensingError as exc:
                check_cancel()
                finish(exc.cause, str(exc).split(": ", 1)[-1])
            check_cancel()
            fix, frame = f, fr

        def gated(stalled=(), have_fix=False):
            """A fresh fix inside the gate (re-grabbed if not), else the move fails."""
            if not have_fix:
                fresh(None)
            for _ in range(self.inconsistent_retries):
                if self.fix_offset_mm(fix) <= self.gate_mm(fix):
                    break
                self.fixes_refused += 1
                fresh(None)
            off, gate = self.fix_offset_mm(fix), self.gate_mm(fix)
            if not off <= gate:
                self.fixes_refused += 1
                if stalled:
                    ax, seen, expect = stalled[0]
                    finish(
                        "stalled_axis",
                        f"{ax} axis moved {seen:.0f} of {expect} steps commanded: "
                        "stalled or disconnected (fixes outside the gate: counters kept)",
                    )
                finish(
                    "inconsistent_fix",
                    f"{self.inconsistent_retries + 1} fixes in a row, the last at ({fix.x_mm:.4f}, "
                    f"{fix.y_mm:.4f}) mm, are {off:.4f} mm from where the counters put the camera "
                    f"(gate {gate:.4f} mm); not used, counters kept",
                )
            if not self.rereference:
                return (0, 0)
            d = self._set_counters_from(fix)
            shift_total[:] += d
            # No ratchet: the re-references of one move together stay inside one gate too.
            total_gate = self.gate_mm(fix, travel_steps=sent) + start_allowance
            shift_mm = float(np.hypot(*(self.calibration.matrix @ shift_total)))
            if shift_mm > total_gate:
                finish(
                    "inconsistent_fix",
                    f"the fixes of this move moved the counters by "
                    f"{shift_mm:.4f} mm in all, more than {total_gate:.4f} mm",
                )
            return d

        reref = gated()
        # The check that counts: with counters true to the fix.
        self.target_steps(tx, ty)
        while True:
            e_mm = target - np.array([fix.x_mm, fix.y_mm])
            err_um = float(np.hypot(*e_mm)) * 1e3
            counter = self.stage.position_steps()
            nofix = self.fixes.no_fix_frames - nofix0
            nofix0 = self.fixes.no_fix_frames

            def record(cmd=(0, 0), bl=(0, 0), note=""):
                trace.append(
                    IterationRecord(
                        len(trace),
                        self.clock() - t0,
                        frame.index,
                        fix.x_mm,
                        fix.y_mm,
                        e_mm[0] * 1e3,
                        e_mm[1] * 1e3,
                        err_um,
                        counter[0],
                        counter[1],
                        int(cmd[0]),
                        int(cmd[1]),
                        int(bl[0]),
                        int(bl[1]),
                        reref[0],
                        reref[1],
                        nofix,
                        note,
                    )
                )

            # Done only when the fix is confidently inside: its own uncertainty counts.
            sig = [getattr(fix, n, math.nan) for n in ("sigma_x_mm", "sigma_y_mm")]
            sig_um = float(np.hypot(*[v if math.isfinite(v) else 0.0 for v in sig])) * 1e3
            if err_um + self.confidence_sigmas * sig_um <= tol:
                record(note="within tolerance")
                return finish("ok", "")
            if iteration >= self.max_iterations:
                record(note="iteration limit")
                return finish(
                    "not_converged", f"error {err_um:.3f} um after {iteration} commands (tolerance {tol:.3f} um)"
                )
            if self.clock() - t0 > self.max_seconds:
                record(note="time limit")
                return finish(
                    "timeout", f"error {err_um:.3f} um after {self.clock() - t0:.1f} s (limit {self.max_seconds:g} s)"
                )
            dc = self.calibration.delta_to_steps(e_mm)
            # Round towards zero (a little past 0.5 step): the approach stays on its side of
            # the target instead of hopping over it and having to turn round.
            cmd = [int(math.copysign(math.floor(abs(v) + self.round_bias), v)) for v in dc]
            if cmd == [0, 0]:
                # Off by more than the tolerance but less than half a step per axis (the
                # axes are turned against the screen): one step on the worse axis.
                k = int(np.argmax(np.abs(dc)))
                cmd[k] = 1 if dc[k] > 0 else -1
            notes = []
            over = self.overshoot_steps
            for k in range(2):
                if cmd[k] != 0 and cmd[k] * self.approach[k] < 0 and over[k]:
                    cmd[k] -= self.approach[k] * over[k]  # go past, come back the usual way
                    notes.append(f"{AXES[k]} overshoot {over[k]}")
            bl = [0, 0]
            for k in range(2):
                d = int(np.sign(cmd[k]))
                if d != 0 and self._last_dir[k] not in (0, d):
                    # Take up a safe part of the play only: too much would carry the axis
                    # past the target and make it turn round again; too little costs one
                    # more short step in the approach direction.
                    bl[k] = d * int(self.takeup_fraction * self.backlash_steps[k])
            total = (cmd[0] + bl[0], cmd[1] + bl[1])
            # Bounded: what the target needs from the counters, plus the gate, the approach
            # room and the backlash; never more than max_command_steps.
            need = np.abs(self.calibration.screen_to_steps(target) - np.asarray(counter, float))
            slack = A_inv_abs @ np.full(2, self.gate_mm(fix))
            for k in range(2):
                bound = min(self.max_command_steps, int(math.ceil(need[k] + slack[k])) + over[k] + abs(bl[k]) + 2)
                if abs(total[k]) > bound:
                    record(cmd, bl, "refused: command too long")
                    return finish(
                        "command_bound",
                        f"{AXES[k]} command of {total[k]} steps is longer "
                        f"than the bound of {bound} steps; nothing sent",
                    )
            try:
                self.stage.check_target((counter[0] + total[0], counter[1] + total[1]))
            except LimitError as exc:
                record(cmd, bl, "refused: outside the soft limits")
                return finish("limit", str(exc))
            record(total, bl, "; ".join(notes))
            with self._command_lock:  # halt() can not slip between this check and the send
                check_cancel()
                st = self.stage.move_by_steps(*total)
            for k in range(2):
                sent[k] += abs(total[k])
                self._unverified[k] += abs(total[k])
            try:
                st.wait(self._timeout_for(*total))
            except DeviceError:
                check_cancel()
                raise
            iteration += 1
            for k in range(2):
                if total[k]:
                    self._last_dir[k] = int(np.sign(total[k]))
            before = np.array([fix.x_mm, fix.y_mm])
            prior = self._predicted_prior(fix, (total[0] - bl[0], total[1] - bl[1]))
            # Did each commanded axis follow?  Observed motion in counter space, from the
            # first fresh fix (the gate then decides whether it may re-reference).
            check_cancel()

            def observe(f):
                seen = self.calibration.delta_to_steps(np.array([f.x_mm, f.y_mm]) - before)
                out = []
                for k in range(2):
                    expect = cmd[k]  # the backlash part moves nothing, by design
                    if abs(expect) < max(self.stall_min_steps, 4 * self.backlash_steps[k]):
                        out.append(None)
                    else:
                        out.append((seen[k], expect, seen[k] * np.sign(expect) < self.stall_fraction * abs(expect)))
                return out

            fresh(prior)
            obs = observe(fix)
            stalled_now = [(AXES[k], o[0], o[1]) for k, o in enumerate(obs) if o is not None and o[2]]
            # Counters follow a consistent fix (missed steps): limits stay physical.
            reref = gated(stalled_now, have_fix=True)
            for k, o in enumerate(obs):
                if o is None:
                    continue
                seen_k, expect, stalled = o
                if stalled:
                    stall_count[k] += 1
                    if stall_count[k] >= self.stall_iterations:
                        record(note=f"{AXES[k]} axis does not follow")
                        return finish(
                            "stalled_axis",
                            f"{AXES[k]} axis moved {seen_k:.0f} of {expect} steps commanded "
                            f"({stall_count[k]} commands in a row): stalled or disconnected",
                        )
                else:
                    stall_count[k] = 0


class DeadReckoning:
    """The incremental comparison: converts the target to counters and trusts them.

    Same calibration and the same backlash strategy (one-way approach), but it never
    looks: missed steps and a power cycle go unnoticed.
    """

    def __init__(
        self,
        stage,
        calibration: StageCalibration,
        *,
        clock=None,
        approach=(1, 1),
        overshoot_margin_steps: int = 8,
        move_timeout_s: float = 3600.0,
    ):
        self.stage = stage
        self.calibration = calibration
        self.clock = clock if clock is not None else time.monotonic
        self.approach = tuple(approach)
        self.overshoot_margin_steps = int(overshoot_margin_steps)
        self.move_timeout_s = float(move_timeout_s)

    def move_to(self, x_mm: float, y_mm: float) -> MoveResult:
        tx, ty = _finite_target(x_mm, y_mm)
        t0, w0 = self.clock(), time.perf_counter()
        c = np.round(self.calibration.screen_to_steps((tx, ty))).astype(int)
        target = self.stage.check_target(tuple(c))
        have = self.stage.position_steps()
        bl = [int(round(b)) for b in self.calibration.backlash_steps]
        over = [b + self.overshoot_margin_steps if b > 0 else 0 for b in bl]
        via = list(target)
        for k in range(2):
            if (target[k] - have[k]) * self.approach[k] < 0 and over[k]:
                via[k] = target[k] - self.approach[k] * over[k]
        stops = [tuple(via), target] if tuple(via) != target else [target]
        for s in stops:
            self.stage.check_target(s)
        sent = [0, 0]
        for s in stops:
            p = self.stage.position_steps()
            self.stage.move_to_steps(*s).wait(self.move_timeout_s)
            for k in range(2):
                sent[k] += abs(s[k] - p[k])
        believed = self.calibration.steps_to_screen(self.stage.position_steps())
        err = float(np.hypot(believed[0] - tx, believed[1] - ty)) * 1e3
        return MoveResult(
            "ok",
            "dead reckoning (position believed, not measured)",
            tx,
            ty,
            float(believed[0]),
            float(believed[1]),
            err,
            math.nan,
            len(stops),
            self.clock() - t0,
            time.perf_counter() - w0,
            tuple(sent),
            (),
        )
