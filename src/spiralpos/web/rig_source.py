"""The monitor's adapter to the simulated rig: stage, twin camera, locator and controller.

One worker thread owns the rig.  When idle it grabs a frame and locates it (tracking: the
last fix is the prior); a goto request runs the closed loop
(:meth:`spiralpos.control.Controller.move_to`) in the same thread, and every fix the
controller takes on the way is published too, so the page follows the move iteration by
iteration.  Updates therefore come at the locator's own rate (on the paper's rig, with
the twin's full 1280 x 1024 render, about one per second on two cores).

The simulated stage moves at once (not in real time): what the page shows between two
updates is the controller's next correction, not a carriage in transit.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from ..errors import ConfigError, LimitError
from ..pattern import Pattern
from ..pose import Pose
from .overlay import empty_overlay, pose_overlay
from .source import AxisStatus, FixSummary, MonitorUpdate, StageStatus

__all__ = ["SimRigSource", "encode_frame"]


class _Halted(Exception):
    """Raised inside the controller's loop to end a move at the user's request."""


def encode_frame(image: np.ndarray, *, quality: int = 90) -> bytes:
    """A camera frame as JPEG bytes (uint16 frames scaled to 8 bit by their maximum)."""
    import cv2

    img = np.asarray(image)
    if img.dtype != np.uint8:
        top = float(img.max()) if img.size else 1.0
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(top, 1.0))
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV encodes any 8-bit image
        raise ValueError("could not encode the frame")
    return buf.tobytes()


def _f(obj, name) -> float:
    v = getattr(obj, name, math.nan)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


class SimRigSource:
    """A live source on a :class:`spiralpos.control.rig.SimRig`.

    Parameters
    ----------
    rig : SimRig
        Its stage enabled and camera open.
    pattern : Pattern
        The pattern the twin shows (for the overlay).
    calibration : StageCalibration, optional
        For the controller; default the rig's exact one.
    name : str
        Shown on the page.
    """

    simulated_stage = True

    def __init__(self, rig, pattern: Pattern, *, calibration=None, name: str = "simulated rig"):
        from ..control import Controller

        self.name = f"{name} · locator: {rig.locator_name}"
        self._rig = rig
        self._pattern = pattern
        self._inner_locate = rig.locate
        cal = calibration if calibration is not None else rig.true_calibration()
        self._ctl = Controller(rig.stage, rig.camera, self._locate_and_publish, cal, clock=rig.clock)
        self._publish = None
        self._lock = threading.Lock()
        self._pending: tuple[float, float] | None = None
        self._target_steps: tuple[int, int] | None = None
        self._halt = threading.Event()
        self._last_move = ""
        box = self._ctl.reachable_box_mm(0)
        self._limits = {"x": [float(box[:, 0].min()), float(box[:, 0].max())],
                        "y": [float(box[:, 1].min()), float(box[:, 1].max())]}

    @classmethod
    def create(cls, pattern: Pattern, *, rng: np.random.Generator, rig: str = "paper",
               locator: str = "real", faults: bool = False) -> "SimRigSource":
        """The simulated rig of ``spiralpos demo`` with the twin's camera and a locator.

        Parameters
        ----------
        pattern : Pattern
        rng : numpy.random.Generator
            Seeds the rig (stage, camera noise, stub locator).
        rig : str
            Twin rig preset (``spiralpos.presets.RIGS``): optics and sensor.
        locator : str
            ``"real"`` (:func:`spiralpos.locate`) or ``"stub"`` (true pose + noise).
        faults : bool
            The issue's fault levels: missed steps, backlash, dropped frames.
        """
        from ..control.rig import sim_rig
        from ..control.session import SIM_FAULTS, real_locator
        from ..devices.simulators.camera import twin_renderer
        from ..presets import rig_preset

        if locator not in ("real", "stub"):
            raise ConfigError("locator", locator, "'real' or 'stub'")
        twin = rig_preset(rig).twin(pattern)
        loc = real_locator(pattern) if locator == "real" else None
        seed = int(rng.integers(0, 2**31 - 1))
        r = sim_rig(seed, renderer=twin_renderer(twin), locate=loc,
                    locator_name=getattr(loc, "name", None), **(SIM_FAULTS if faults else {}))
        r.stage.enable()
        r.camera.open()
        return cls(r, pattern, name=f"simulated rig ({rig} twin{', faults' if faults else ''})")

    # -- the web side (any thread) ---------------------------------------------------------
    def describe(self) -> dict:
        return {"name": self.name, "rate_hz": None, "simulated_stage": True,
                "limits_mm": self._limits, "note": "updates at the locator's rate"}

    def goto(self, x_mm: float, y_mm: float) -> None:
        steps = self._ctl.target_steps(x_mm, y_mm)   # LimitError before anything is queued
        with self._lock:
            self._pending = (float(x_mm), float(y_mm))
            self._target_steps = steps
            self._halt.clear()

    def halt(self) -> None:
        with self._lock:
            self._pending = None
        self._halt.set()
        self._rig.stage.stop()

    # -- the worker ---------------------------------------------------------------------------
    def run(self, publish, stop: threading.Event) -> None:
        from ..control import ControlError, SensingError

        self._publish = publish
        while not stop.is_set():
            with self._lock:
                target, self._pending = self._pending, None
            try:
                if target is not None:
                    self._halt.clear()
                    res = self._ctl.move_to(*target)
                    self._last_move = (f"move to ({target[0]:.4f}, {target[1]:.4f}) mm: {res.status}, "
                                       f"{res.iterations} iterations, {res.error_um:.3f} um from target")
                    self._target_steps = None
                    self._ctl.locate_now()           # one more update with the move's outcome
                else:
                    self._ctl.locate_now()
            except _Halted:
                self._last_move = "move stopped"
                self._target_steps = None
            except ControlError as exc:
                self._last_move = f"move failed: {exc}"
                self._target_steps = None
            except (SensingError, LimitError) as exc:
                self._emit(None, None, 0.0, message=str(exc))
                stop.wait(0.5)

    def _locate_and_publish(self, frame, prior=None):
        """The controller's locator: the rig's, with every result published."""
        if self._halt.is_set() and self._target_steps is not None:
            raise _Halted()
        t0 = time.perf_counter()
        fix = self._inner_locate(frame, prior)
        if prior is not None and getattr(fix, "status", "") != "ok":
            fix = self._inner_locate(frame, None)     # lost track: search the whole frame again
        self._emit(frame, fix, time.perf_counter() - t0)
        return fix

    def _emit(self, frame, fix, elapsed_s: float, *, message: str = "") -> None:
        if self._publish is None:
            return
        rig = self._rig
        img = frame.image if frame is not None else None
        size = (int(img.shape[1]), int(img.shape[0])) if img is not None else (0, 0)
        ok = fix is not None and getattr(fix, "status", "") == "ok"
        summary = None
        overlay = empty_overlay(size)
        details = {}
        if fix is not None:
            summary = FixSummary(
                success=ok, status=str(getattr(fix, "status", "?")),
                message=message or str(getattr(fix, "reason", "")) or self._last_move,
                x_mm=_f(fix, "x_mm"), y_mm=_f(fix, "y_mm"), theta_rad=_f(fix, "theta_rad"),
                sigma_x_mm=_f(fix, "sigma_x_mm"), sigma_y_mm=_f(fix, "sigma_y_mm"),
                sigma_theta_rad=_f(fix, "sigma_theta_rad"),
                scale_mm_per_px=_f(fix, "scale_mm_per_px"), elapsed_s=elapsed_s)
            if ok and math.isfinite(summary.scale_mm_per_px) and math.isfinite(summary.theta_rad):
                overlay = pose_overlay(self._pattern, Pose(summary.x_mm, summary.y_mm,
                                                           summary.theta_rad, summary.scale_mm_per_px),
                                       size)
            diag = getattr(fix, "diagnostics", None)
            if diag is not None:
                overlay["items"] = [it for it in overlay["items"]
                                    if not (it["type"] == "circle" and not diag.marker_in_view)
                                    and not (it["type"] == "lattice" and getattr(fix, "source", "") != "lattice")]
                details.update({
                    "method": getattr(fix, "method", ""), "fine figures from": getattr(fix, "source", ""),
                    "edge points": diag.edge_points, "arms used": diag.arms_used,
                    "spiral rms (um)": diag.spiral_rms_um, "spiral inliers": diag.spiral_inlier_fraction,
                    "lattice snr": diag.lattice_snr, "marker in view": diag.marker_in_view,
                    "locator total (ms)": dict(diag.timings_ms).get("total", math.nan)})
        elif message:
            summary = FixSummary(success=False, status="no_fix", message=message)
        details.update({"frame": getattr(frame, "index", None), "sim time (s)": rig.clock.now(),
                        "frames dropped": rig.camera.frames_dropped,
                        "steps missed": list(rig.stage.steps_missed)})
        if self._last_move:
            details["last move"] = self._last_move
        truth = getattr(frame, "truth", None)
        self._publish(MonitorUpdate(
            t_s=time.monotonic(), frame=encode_frame(img) if img is not None else None,
            frame_mime="image/jpeg", frame_size_px=size, fix=summary, overlay=overlay,
            stages=(self._stage_status(),),
            truth=({"x_mm": truth.x_mm, "y_mm": truth.y_mm, "theta_rad": truth.theta_rad}
                   if truth is not None else None),
            details=details))

    def _stage_status(self) -> StageStatus:
        st = self._rig.stage
        pos = st.position_steps()
        spm = st.steps_per_mm
        tgt = self._target_steps
        axes = []
        for i, ax in enumerate(("x", "y")):
            fault = None
            if not st.enabled:
                fault = "disabled"
            elif st.stalled[i]:
                fault = "stalled"
            axes.append(AxisStatus(name=ax, position_mm=pos[i] / spm[i],
                                   target_mm=tgt[i] / spm[i] if tgt is not None else None,
                                   moving=bool(st.moving) or tgt is not None, homed=None, fault=fault))
        return StageStatus("simulated stage (counters)", True, tuple(axes))
