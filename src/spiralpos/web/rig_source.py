"""The monitor's adapter to a rig: stage, camera, locator and controller.

:meth:`RigSource.simulated` builds the simulated rig (simulated stage, the twin's camera,
spiralpos.locate); :meth:`RigSource.from_session` takes the devices that
:func:`spiralpos.control.session.open_session` opened (real hardware too).

One worker thread owns the rig.  When idle it grabs a frame and locates it (tracking: the
last fix is the prior); a goto request runs the closed loop
(:meth:`spiralpos.control.Controller.move_to`) in the same thread, and every fix the
controller takes on the way is published too, so the page follows the move iteration by
iteration.  Updates therefore come at the locator's own rate (on the paper's rig, with
the twin's full 1280 x 1024 render, about one per second on two cores).

The simulated stage moves at once (not in real time): what the page shows between two
updates is the controller's next correction, not a carriage in transit.  A real stage
moves in real time, and the page shows the fixes the controller takes between moves.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from ..errors import ConfigError, SpiralposError
from ..pattern import Pattern
from ..pose import Pose
from .overlay import empty_overlay, pose_overlay
from .source import AxisStatus, FixSummary, MonitorUpdate, MoveBusyError, StageStatus

__all__ = ["RigSource", "TwinCalibratedLocator", "encode_frame"]


class _Move:
    """One goto request: its target and the event that cancels it (queued or running)."""

    def __init__(self, x_mm: float, y_mm: float, steps):
        self.target = (float(x_mm), float(y_mm))
        self.steps = steps
        self.cancel = threading.Event()


def encode_frame(image: np.ndarray, *, quality: int = 90) -> bytes:
    """A camera frame as JPEG bytes (uint16 frames scaled to 8 bit by their maximum).

    Parameters
    ----------
    image : ndarray
        The frame, (H, W) or (H, W, 3) BGR, DN.
    quality : int
        The JPEG quality, 0 .. 100.

    Returns
    -------
    bytes
        The JPEG file.
    """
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


class TwinCalibratedLocator:
    """:func:`spiralpos.locate` with this camera's lattice offsets calibrated on the twin.

    The lattice offset (where the sensor sees the centroid of an LCD pixel's light) is the
    locator's one per-camera constant; a real rig calibrates it against a reference, the
    simulated one on twin frames rendered at known poses of the chosen pattern
    (:func:`spiralpos.calibration.calibrate_camera`).  Done once, on first use.
    """

    name = "spiralpos.locate"

    def __init__(self, pattern: Pattern, render, mount, rng: np.random.Generator, *, frames: int = 4):
        if isinstance(frames, bool) or not isinstance(frames, int) or not 2 <= frames <= 100:
            raise ConfigError("calibration_frames", frames, "an integer in 2 .. 100")
        self.pattern, self._render, self._mount, self._rng = pattern, render, mount, rng
        self._frames = frames
        self.camera_info = None

    def prepare(self) -> None:
        from ..calibration import calibrate_camera
        from ..locator import CameraInfo

        if self.camera_info is not None:
            return
        m = self._mount
        w, h = self.pattern.screen.width_mm, self.pattern.screen.height_mm
        xy = self._rng.uniform((0.3 * w, 0.2 * h), (0.7 * w, 0.8 * h), (self._frames, 2))
        poses = [Pose(float(x), float(y), m.camera_theta_rad, m.scale_mm_per_px) for x, y in xy]
        frames = [self._render(p, self._rng) for p in poses]
        self.camera_info = calibrate_camera(frames, poses, self.pattern, CameraInfo(scale_mm_per_px=m.scale_mm_per_px))

    def __call__(self, frame, prior=None):
        from ..locator import locate

        self.prepare()
        return locate(frame.image, self.pattern, camera=self.camera_info, prior=prior)


class RigSource:
    """A live source on a stage, a camera and a locator.

    Parameters
    ----------
    stage, camera :
        A :class:`~spiralpos.devices.abc.Stage` (enabled) and an open
        :class:`~spiralpos.devices.abc.Camera`.
    locate : callable
        ``locate(frame, prior) -> fix``, as the controller takes it.
    calibration : StageCalibration
        Stage to screen, for the controller.
    pattern : Pattern
        The pattern on the screen (for the overlay).
    simulated : bool
        Whether the stage is simulated (control of a real one needs ``--allow-hardware``).
    clock : callable, optional
        The rig's clock (simulated time on the twin).
    locator_name, name : str
        Shown on the page.
    close : callable, optional
        Called when the source stops (closes the devices).
    """

    def __init__(
        self,
        stage,
        camera,
        locate,
        calibration,
        pattern: Pattern,
        *,
        simulated: bool,
        clock=None,
        locator_name: str = "locator",
        name: str = "rig",
        close=None,
    ):
        from ..control import Controller

        self.name = f"{name} · locator: {locator_name}"
        self.simulated_stage = bool(simulated)
        self._stage, self._camera = stage, camera
        self._clock = clock if clock is not None else time.monotonic
        self._close = close
        self._pattern = pattern
        self._inner_locate = locate
        self._ctl = Controller(stage, camera, self._locate_and_publish, calibration, clock=self._clock)
        self._publish = None
        self._lock = threading.Lock()
        self._pending: _Move | None = None  # accepted, not started
        self._running: _Move | None = None  # in the controller's loop
        self._last_move = ""
        self._t0 = time.monotonic()
        box = self._ctl.reachable_box_mm(0)
        self._limits = {
            "x": [float(box[:, 0].min()), float(box[:, 0].max())],
            "y": [float(box[:, 1].min()), float(box[:, 1].max())],
        }

    @classmethod
    def simulated(
        cls,
        pattern: Pattern,
        *,
        rng: np.random.Generator,
        rig: str = "paper",
        locator: str = "real",
        faults: bool = False,
        calibration_frames: int = 4,
    ) -> RigSource:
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
        calibration_frames : int
            Twin frames at known poses that calibrate the real locator's lattice offsets.
        """
        from ..control.rig import sim_rig
        from ..control.session import SIM_FAULTS
        from ..devices.simulators import Mount
        from ..devices.simulators.camera import twin_renderer
        from ..presets import rig_preset

        if locator not in ("real", "stub"):
            raise ConfigError("locator", locator, "'real' or 'stub'")
        render = twin_renderer(rig_preset(rig).twin(pattern))
        mount = Mount()
        seed = int(rng.integers(0, 2**31 - 1))
        loc = (
            TwinCalibratedLocator(pattern, render, mount, np.random.default_rng(seed + 1), frames=calibration_frames)
            if locator == "real"
            else None
        )
        r = sim_rig(
            seed,
            renderer=render,
            locate=loc,
            mount=mount,
            locator_name=getattr(loc, "name", None),
            **(SIM_FAULTS if faults else {}),
        )
        r.stage.enable()
        r.camera.open()
        return cls(
            r.stage,
            r.camera,
            r.locate,
            r.true_calibration(),
            pattern,
            simulated=True,
            clock=r.clock,
            locator_name=r.locator_name,
            name=f"simulated rig ({rig} twin{', faults' if faults else ''})",
        )

    @classmethod
    def from_session(cls, session, pattern: Pattern) -> RigSource:
        """The devices of a :class:`spiralpos.control.session.Session` (sim or hardware)."""
        if session.calibration is None:
            raise ConfigError("--calibration", None, "a file from 'spiralpos calibrate-stage'")
        return cls(
            session.stage,
            session.camera,
            session.locate,
            session.calibration,
            pattern,
            simulated=session.kind == "sim",
            clock=session.clock,
            locator_name=session.locator_name,
            name="simulated rig" if session.kind == "sim" else f"{session.kind} stage",
            close=session.close,
        )

    # -- the web side (any thread) ---------------------------------------------------------
    def describe(self) -> dict:
        return {
            "name": self.name,
            "rate_hz": None,
            "simulated_stage": self.simulated_stage,
            "limits_mm": self._limits,
            "note": "updates at the locator's rate",
        }

    @property
    def _target_steps(self):
        m = self._running or self._pending
        return m.steps if m is not None else None

    def goto(self, x_mm: float, y_mm: float, *, replace: bool = False) -> dict:
        """Accept a move to (x, y) mm; the worker runs it.

        While another move is queued or running it is refused (:class:`MoveBusyError`)
        unless ``replace``: then that move is halted first (within one command) and the
        answer names it under ``"superseded"``.  Never silently dropped.
        """
        steps = self._ctl.target_steps(x_mm, y_mm)  # LimitError before anything is queued
        move = _Move(x_mm, y_mm, steps)
        with self._lock:
            busy = self._running or self._pending
            if busy is not None and not replace:
                raise MoveBusyError(
                    f"a move to ({busy.target[0]:.4f}, {busy.target[1]:.4f}) mm is "
                    "under way: halt it first, or send replace: true"
                )
            superseded = None
            if busy is not None:
                superseded = list(busy.target)
                for m in (self._running, self._pending):
                    if m is not None:
                        m.cancel.set()
            self._pending = move
        if superseded is not None:
            self._ctl.halt()
        return {"queued": True, "superseded": superseded}

    def halt(self) -> dict:
        """Cancel the queued and the running move and stop the stage, at once."""
        with self._lock:
            halted = [list(m.target) for m in (self._running, self._pending) if m is not None]
            for m in (self._running, self._pending):
                if m is not None:
                    m.cancel.set()
            self._pending = None
        self._ctl.halt()  # the command in flight is stopped; none goes out after it
        return {"halted": halted}

    # -- the worker ---------------------------------------------------------------------------
    def run(self, publish, stop: threading.Event) -> None:
        self._publish = publish
        self._t0 = time.monotonic()
        try:
            prepare = getattr(self._inner_locate, "prepare", None)
            if prepare is not None:
                self._emit(None, None, 0.0, message="calibrating the locator on the twin's frames")
                prepare()
            self._loop(stop)
        finally:
            if self._close is not None:
                self._close()

    def _loop(self, stop: threading.Event) -> None:
        from ..control import ControlError

        while not stop.is_set():
            with self._lock:
                move, self._pending = self._pending, None
                self._running = move
            try:
                if move is not None:
                    target = move.target
                    try:
                        res = self._ctl.move_to(*target, cancel=move.cancel)
                    finally:
                        with self._lock:
                            self._running = None
                    self._last_move = (
                        f"move to ({target[0]:.4f}, {target[1]:.4f}) mm: {res.status}, "
                        f"{res.iterations} iteration{'s' if res.iterations != 1 else ''}, "
                        f"{res.error_um:.3f} um from target"
                    )
                    self._ctl.locate_now()  # one more update with the move's outcome
                else:
                    self._ctl.locate_now()
            except ControlError as exc:
                self._last_move = "move stopped" if exc.cause == "halted" else f"move failed: {exc}"
            except SpiralposError as exc:  # no fix, camera timeout, bad frame: shown, then retried
                self._emit(None, None, 0.0, message=str(exc))
                stop.wait(0.5)

    def _locate_and_publish(self, frame, prior=None):
        """The controller's locator: the rig's, with every result published."""
        t0 = time.perf_counter()
        fix = self._inner_locate(frame, prior)
        if prior is not None and getattr(fix, "status", "") != "ok":
            fix = self._inner_locate(frame, None)  # lost track: search the whole frame again
        self._emit(frame, fix, time.perf_counter() - t0)
        return fix

    def _emit(self, frame, fix, elapsed_s: float, *, message: str = "") -> None:
        if self._publish is None:
            return
        img = frame.image if frame is not None else None
        size = (int(img.shape[1]), int(img.shape[0])) if img is not None else (0, 0)
        ok = fix is not None and getattr(fix, "status", "") == "ok"
        summary = None
        overlay = empty_overlay(size)
        details = {}
        if fix is not None:
            summary = FixSummary(
                success=ok,
                status=str(getattr(fix, "status", "?")),
                message=message or str(getattr(fix, "reason", "")) or self._last_move,
                x_mm=_f(fix, "x_mm"),
                y_mm=_f(fix, "y_mm"),
                theta_rad=_f(fix, "theta_rad"),
                sigma_x_mm=_f(fix, "sigma_x_mm"),
                sigma_y_mm=_f(fix, "sigma_y_mm"),
                sigma_theta_rad=_f(fix, "sigma_theta_rad"),
                scale_mm_per_px=_f(fix, "scale_mm_per_px"),
                elapsed_s=elapsed_s,
            )
            if ok and math.isfinite(summary.scale_mm_per_px) and math.isfinite(summary.theta_rad):
                overlay = pose_overlay(
                    self._pattern, Pose(summary.x_mm, summary.y_mm, summary.theta_rad, summary.scale_mm_per_px), size
                )
            diag = getattr(fix, "diagnostics", None)
            if diag is not None:
                overlay["items"] = [
                    it
                    for it in overlay["items"]
                    if not (it["type"] == "circle" and not diag.marker_in_view)
                    and not (it["type"] == "lattice" and getattr(fix, "source", "") != "lattice")
                ]
                details.update(
                    {
                        "method": getattr(fix, "method", ""),
                        "fine figures from": getattr(fix, "source", ""),
                        "edge points": diag.edge_points,
                        "arms used": diag.arms_used,
                        "spiral rms (um)": diag.spiral_rms_um,
                        "spiral inliers": diag.spiral_inlier_fraction,
                        "lattice snr": diag.lattice_snr,
                        "marker in view": diag.marker_in_view,
                        "locator total (ms)": dict(diag.timings_ms).get("total", math.nan),
                    }
                )
        elif message:
            summary = FixSummary(success=False, status="no_fix", message=message)
        cam = getattr(self._inner_locate, "camera_info", None)
        if cam is not None:
            details["lattice offset (um)"] = [round(v * 1e3, 4) for v in cam.lattice.offset_mm]
        details["frame"] = getattr(frame, "index", None)
        if self.simulated_stage:
            details["sim time (s)"] = self._clock()
        if hasattr(self._camera, "frames_dropped"):  # simulation only: the faults injected
            details["frames dropped"] = self._camera.frames_dropped
        if hasattr(self._stage, "steps_missed"):
            details["steps missed"] = list(self._stage.steps_missed)
        if self._last_move:
            details["last move"] = self._last_move
        truth = getattr(frame, "truth", None)
        self._publish(
            MonitorUpdate(
                t_s=time.monotonic() - self._t0,
                frame=encode_frame(img) if img is not None else None,
                frame_mime="image/jpeg",
                frame_size_px=size,
                fix=summary,
                overlay=overlay,
                stages=(self._stage_status(),),
                truth=(
                    {"x_mm": truth.x_mm, "y_mm": truth.y_mm, "theta_rad": truth.theta_rad}
                    if truth is not None
                    else None
                ),
                details=details,
            )
        )

    def _stage_status(self) -> StageStatus:
        st = self._stage
        pos = st.position_steps()
        spm = st.steps_per_mm
        tgt = self._target_steps
        axes = []
        for i, ax in enumerate(("x", "y")):
            fault = None
            if not st.enabled:
                fault = "disabled"
            elif getattr(st, "stalled", (False, False))[i]:
                fault = "stalled (injected)"
            axes.append(
                AxisStatus(
                    name=ax,
                    position_mm=pos[i] / spm[i],
                    target_mm=tgt[i] / spm[i] if tgt is not None else None,
                    moving=bool(st.moving) or tgt is not None,
                    homed=None,
                    fault=fault,
                )
            )
        return StageStatus("stage counters", self.simulated_stage, tuple(axes))
