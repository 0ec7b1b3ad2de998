"""What the monitor shows, and where it comes from.

A live data source implements :class:`MonitorSource`: it runs its own loop (camera frame,
locator, stage) in a thread the :class:`Hub` gives it and hands each result over as a
:class:`MonitorUpdate`; it accepts a goto request.  The hub keeps the latest update and a
short trace, and wakes every browser connection (server-sent events) when a new one
arrives, so updates go out at the source's own rate.  A slow browser skips updates; it
never delays the source.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Protocol, runtime_checkable

from ..errors import SpiralposError
from ..jsonfile import json_safe

__all__ = [
    "AxisStatus",
    "StageStatus",
    "FixSummary",
    "MonitorUpdate",
    "MonitorSource",
    "Hub",
    "json_safe",
    "MoveBusyError",
]


class MoveBusyError(SpiralposError):
    """A goto while another move is queued or running, without ``replace`` (HTTP 409)."""


def _num(v):
    """A float for JSON: None for NaN/inf/None (JSON has no NaN)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class AxisStatus:
    """One stage axis as the stage reports it.

    Parameters
    ----------
    name : str
        ``"x"``, ``"y"``, ...
    position_mm : float
        Position the stage reports (commanded steps for an open-loop stepper), mm.
    target_mm : float or None
        Where it is going, mm; None when idle.
    moving : bool
    homed : bool or None
        None where the stage has no homing.
    fault : str or None
        A fault or limit message; None when healthy.
    """

    name: str
    position_mm: float
    target_mm: float | None = None
    moving: bool = False
    homed: bool | None = None
    fault: str | None = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["position_mm"] = _num(self.position_mm)
        d["target_mm"] = _num(self.target_mm)
        return d


@dataclass(frozen=True)
class StageStatus:
    """A stage: its name, whether it is simulated, and its axes."""

    name: str
    simulated: bool
    axes: tuple[AxisStatus, ...]

    def to_dict(self) -> dict:
        return {"name": self.name, "simulated": self.simulated, "axes": [a.to_dict() for a in self.axes]}


@dataclass(frozen=True)
class FixSummary:
    """The figures of one locator fix that the monitor shows.

    Lengths in mm, angles in rad; NaN where the fix has none (failed fix, no estimate).
    """

    success: bool
    status: str
    message: str = ""
    x_mm: float = math.nan
    y_mm: float = math.nan
    theta_rad: float = math.nan
    sigma_x_mm: float = math.nan
    sigma_y_mm: float = math.nan
    sigma_theta_rad: float = math.nan
    scale_mm_per_px: float = math.nan
    elapsed_s: float = math.nan

    def to_dict(self) -> dict:
        return {k: (_num(v) if isinstance(v, float) else v) for k, v in asdict(self).items()}


@dataclass(frozen=True)
class MonitorUpdate:
    """One step of the live system.

    Parameters
    ----------
    t_s : float
        Source time of the frame, s since the source started.
    frame : bytes or None
        The camera frame, encoded (JPEG or PNG).
    frame_mime : str
        ``"image/jpeg"`` or ``"image/png"``.
    frame_size_px : (int, int)
        Width and height of the frame in camera pixels (overlay coordinates).
    fix : FixSummary or None
    overlay : dict
        The overlay JSON (see :mod:`spiralpos.web.overlay`).
    stages : tuple of StageStatus
    truth : dict or None
        Simulated mode only: the true pose (``x_mm``, ``y_mm``, ``theta_rad``).
    details : dict
        Further figures shown as a table (locator diagnostics, frame index...).
    seq : int
        Set by the hub: 1, 2, ... in the order published.
    """

    t_s: float
    frame: bytes | None = None
    frame_mime: str = "image/jpeg"
    frame_size_px: tuple[int, int] = (0, 0)
    fix: FixSummary | None = None
    overlay: dict = field(default_factory=dict)
    stages: tuple[StageStatus, ...] = ()
    truth: dict | None = None
    details: dict = field(default_factory=dict)
    seq: int = 0

    def to_dict(self) -> dict:
        """Everything but the frame bytes (those are fetched from /api/frame)."""
        return {
            "seq": self.seq,
            "t_s": _num(self.t_s),
            "frame": (
                {
                    "mime": self.frame_mime,
                    "width_px": self.frame_size_px[0],
                    "height_px": self.frame_size_px[1],
                    "url": f"/api/frame?seq={self.seq}",
                }
                if self.frame is not None
                else None
            ),
            "fix": self.fix.to_dict() if self.fix is not None else None,
            "overlay": self.overlay,
            "stages": [s.to_dict() for s in self.stages],
            "truth": ({k: _num(v) for k, v in self.truth.items()} if self.truth else None),
            "details": json_safe(self.details),
        }


@runtime_checkable
class MonitorSource(Protocol):
    """A live data source for the monitor.

    Attributes
    ----------
    name : str
        Shown on the page.
    simulated_stage : bool
        True when every stage it moves is simulated (control endpoints need
        ``--allow-hardware`` otherwise).
    """

    name: str
    simulated_stage: bool

    def describe(self) -> dict:
        """Static facts for the page: ``rate_hz``, ``limits_mm`` {axis: [lo, hi]}, ..."""

    def run(self, publish: Callable[[MonitorUpdate], None], stop: threading.Event) -> None:
        """Produce updates (call ``publish``) until ``stop`` is set; runs in its own thread."""

    def goto(self, x_mm: float, y_mm: float, *, replace: bool = False) -> dict | None:
        """Start moving to screen position (x, y) mm; raise LimitError out of range.

        While a move is under way: :class:`MoveBusyError`, or with ``replace`` that move
        is halted and the answer says so (``{"superseded": [x, y]}``)."""

    def halt(self) -> dict | None:
        """Stop any motion now, queued or running (``{"halted": [[x, y], ...]}``)."""


class Hub:
    """Runs a source in a thread and fans its updates out to any number of listeners.

    Parameters
    ----------
    source : MonitorSource
    trace_len : int
        Number of past positions kept for a browser that connects late.
    """

    def __init__(self, source: MonitorSource, *, trace_len: int = 1200):
        self.source = source
        self._lock = threading.Lock()
        self._latest: MonitorUpdate | None = None
        self._trace: deque = deque(maxlen=trace_len)
        self._waiters: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self._closing = False
        self.error: str | None = None

    # -- the source side (its own thread) ------------------------------------------------
    def ensure_started(self) -> None:
        """Start the source on first use (a display-only server never runs the rig)."""
        with self._lock:
            if self._thread is not None:
                return
            self._thread = threading.Thread(target=self._run, name="spiralpos-monitor-source", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        try:
            self.source.run(self.publish, self._stop)
        except Exception as exc:  # a crashed source is shown on the page, not lost in a log
            self.error = f"{type(exc).__name__}: {exc}"
            self._wake()

    def publish(self, update: MonitorUpdate) -> None:
        with self._lock:
            self._seq += 1
            update = replace(update, seq=self._seq)
            self._latest = update
            if update.fix is not None and update.fix.success:
                f = update.fix
                tr = update.truth or {}
                self._trace.append(
                    (
                        update.t_s,
                        f.x_mm,
                        f.y_mm,
                        f.theta_rad,
                        f.sigma_x_mm,
                        f.sigma_y_mm,
                        tr.get("x_mm"),
                        tr.get("y_mm"),
                    )
                )
        self._wake()

    def _wake(self) -> None:
        with self._lock:
            waiters = list(self._waiters)
        for loop, ev in waiters:
            try:
                loop.call_soon_threadsafe(ev.set)
            except RuntimeError:  # that connection's loop is closed
                pass

    def close_streams(self) -> None:
        """End every event stream (server shutdown: they would never end by themselves)."""
        self._closing = True
        self._wake()

    def stop(self, timeout_s: float = 5.0) -> None:
        self.close_streams()
        self._stop.set()
        t = self._thread
        if t is not None:
            t.join(timeout_s)

    # -- the browser side (the event loop) -----------------------------------------------
    @property
    def latest(self) -> MonitorUpdate | None:
        return self._latest

    def trace(self) -> list[dict]:
        with self._lock:
            rows = list(self._trace)
        keys = ("t_s", "x_mm", "y_mm", "theta_rad", "sigma_x_mm", "sigma_y_mm", "true_x_mm", "true_y_mm")
        return [{k: _num(v) for k, v in zip(keys, r)} for r in rows]

    async def updates(self, *, keepalive_s: float = 15.0):
        """Yield the newest update each time there is one, or None every ``keepalive_s``."""
        loop = asyncio.get_running_loop()
        ev = asyncio.Event()
        entry = (loop, ev)
        with self._lock:
            self._waiters.add(entry)
        last = 0
        last_error = None
        try:
            while not self._closing:
                u = self._latest
                if u is not None and u.seq > last:
                    last = u.seq
                    yield u
                    continue
                if self.error is not None and self.error != last_error:
                    last_error = self.error
                    yield self.error
                    continue
                try:
                    await asyncio.wait_for(ev.wait(), keepalive_s)
                except TimeoutError:
                    yield None
                ev.clear()
        finally:
            with self._lock:
                self._waiters.discard(entry)


def monotonic_clock() -> Callable[[], float]:
    """Seconds since the call, for a source's t_s."""
    t0 = time.monotonic()
    return lambda: time.monotonic() - t0
