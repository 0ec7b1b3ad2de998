"""A stand-in monitor source: a point that moves towards its goal, seen through the pattern.

Cheap and deterministic (seeded): for the web tests and for trying the monitor page
without the rig.  The "camera frame" is the pattern's framebuffer resampled through the
pose (nearest LCD pixel: no optics, no noise), the "fix" is the true pose plus seeded
noise, and the stage moves at a constant speed.  It is not a model of anything: the
simulated rig (:mod:`spiralpos.web.rig_source`) is.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from ..errors import ConfigError, LimitError
from ..pattern import Pattern
from ..pose import Pose
from .overlay import pose_overlay
from .source import AxisStatus, FixSummary, MonitorUpdate, MoveBusyError, StageStatus, monotonic_clock

__all__ = ["FakeSource"]


class FakeSource:
    """A fake rig for the monitor.

    Parameters
    ----------
    pattern : Pattern
    rng : numpy.random.Generator
        For the fix noise.
    start_mm : (float, float)
        Starting position (screen frame), mm; the pattern centre if None.
    speed_mm_per_s : float
    rate_hz : float
        Updates per second.
    frame_size_px : (int, int)
        Width and height of the fake frame.
    scale_mm_per_px : float
        Object-space size of a fake camera pixel, mm.
    sigma_mm : float
        Standard deviation of the fake fix's position noise, mm.
    simulated_stage : bool
        What the source claims; False lets tests check the ``--allow-hardware`` rule.
    """

    def __init__(
        self,
        pattern: Pattern,
        *,
        rng: np.random.Generator,
        start_mm=None,
        speed_mm_per_s: float = 2.0,
        rate_hz: float = 10.0,
        frame_size_px: tuple[int, int] = (320, 256),
        scale_mm_per_px: float = 0.0208,
        theta_rad: float = 0.05,
        sigma_mm: float = 0.0005,
        simulated_stage: bool = True,
    ):
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 200):
            raise ConfigError("rate_hz", rate_hz, "in (0, 200]")
        self.name = "fake rig (tests)" if simulated_stage else "fake hardware rig (tests)"
        self.simulated_stage = bool(simulated_stage)
        self._pattern = pattern
        self._rng = rng
        self._speed = float(speed_mm_per_s)
        self._rate_hz = float(rate_hz)
        self._size = (int(frame_size_px[0]), int(frame_size_px[1]))
        self._scale = float(scale_mm_per_px)
        self._theta = float(theta_rad)
        self._sigma = float(sigma_mm)
        w, h = pattern.screen.width_mm, pattern.screen.height_mm
        self._limits = {"x": (0.0, w), "y": (0.0, h)}
        x0, y0 = start_mm if start_mm is not None else pattern.design.centre_mm
        self._pos = np.array([x0, y0], float)
        self._target = self._pos.copy()
        self._lock = threading.Lock()
        self.gotos: list[tuple[float, float]] = []  # what was asked, for tests

    def describe(self) -> dict:
        return {
            "name": self.name,
            "rate_hz": self._rate_hz,
            "simulated_stage": self.simulated_stage,
            "limits_mm": {k: list(v) for k, v in self._limits.items()},
        }

    def goto(self, x_mm: float, y_mm: float, *, replace: bool = False) -> dict:
        """As :meth:`MonitorSource.goto`: busy while moving unless ``replace``."""
        for axis, v in (("x", x_mm), ("y", y_mm)):
            lo, hi = self._limits[axis]
            if not (math.isfinite(v) and lo <= v <= hi):
                raise LimitError(f"{axis} = {v} mm is outside the stage's range {lo:g} .. {hi:g} mm")
        with self._lock:
            moving = bool(np.hypot(*(self._target - self._pos)) > 1e-9)
            if moving and not replace:
                raise MoveBusyError(
                    f"a move to ({self._target[0]:.4f}, {self._target[1]:.4f}) mm is "
                    "under way: halt it first, or send replace: true"
                )
            superseded = [float(v) for v in self._target] if moving else None
            self._target = np.array([x_mm, y_mm], float)
            self.gotos.append((float(x_mm), float(y_mm)))
        return {"queued": True, "superseded": superseded}

    def halt(self) -> dict:
        with self._lock:
            moving = bool(np.hypot(*(self._target - self._pos)) > 1e-9)
            halted = [[float(v) for v in self._target]] if moving else []
            self._target = self._pos.copy()
        return {"halted": halted}

    def step(self, t_s: float, dt_s: float) -> MonitorUpdate:
        """Advance by ``dt_s`` and describe the new state (one update)."""
        with self._lock:
            d = self._target - self._pos
            dist = float(np.hypot(*d))
            move = min(dist, self._speed * dt_s)
            if dist > 0:
                self._pos = self._pos + d * (move / dist)
            pos = self._pos.copy()
            target = self._target.copy()
        moving = bool(np.hypot(*(target - pos)) > 1e-9)
        truth = Pose(float(pos[0]), float(pos[1]), self._theta, self._scale)
        noise = self._rng.normal(0.0, self._sigma, 2)
        fix = FixSummary(
            success=True,
            status="ok",
            message="fake fix: truth + noise",
            x_mm=truth.x_mm + noise[0],
            y_mm=truth.y_mm + noise[1],
            theta_rad=self._theta,
            sigma_x_mm=self._sigma,
            sigma_y_mm=self._sigma,
            sigma_theta_rad=1e-4,
            scale_mm_per_px=self._scale,
            elapsed_s=0.0,
        )
        frame = self._frame(truth)
        axes = tuple(
            AxisStatus(name=a, position_mm=float(pos[i]), target_mm=float(target[i]) if moving else None, moving=moving)
            for i, a in enumerate("xy")
        )
        return MonitorUpdate(
            t_s=t_s,
            frame=frame,
            frame_mime="image/png",
            frame_size_px=self._size,
            fix=fix,
            overlay=pose_overlay(self._pattern, Pose(fix.x_mm, fix.y_mm, fix.theta_rad, self._scale), self._size),
            stages=(StageStatus(self.name, self.simulated_stage, axes),),
            truth={"x_mm": truth.x_mm, "y_mm": truth.y_mm, "theta_rad": truth.theta_rad},
        )

    def run(self, publish, stop: threading.Event) -> None:
        clock = monotonic_clock()
        period = 1.0 / self._rate_hz
        last = clock()
        while not stop.is_set():
            now = clock()
            publish(self.step(now, now - last))
            last = now
            stop.wait(period)

    def _frame(self, pose: Pose) -> bytes:
        import cv2

        w, h = self._size
        p = self._pattern.screen.pitch_mm
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        k = pose.scale_mm_per_px / p
        # camera pixel centre (col + .5, row + .5) -> LCD pixel index (j, i) = S / p - .5
        m = np.array([[k * c, -k * s, 0.0], [k * s, k * c, 0.0]])
        off = np.array([0.5 - w / 2.0, 0.5 - h / 2.0])
        m[:, 2] = np.array([pose.x_mm, pose.y_mm]) / p - 0.5 + m[:, :2] @ off
        img = cv2.warpAffine(
            self._pattern.framebuffer,
            m,
            (w, h),
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        ok, buf = cv2.imencode(".png", img)
        return buf.tobytes()
