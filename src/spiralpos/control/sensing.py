"""Getting a trustworthy fix: fresh frames, bounded retries, a named cause when it fails.

A fix is only used if its frame was exposed after the last move ended (else the loop
would correct an error it has already corrected).  A camera that repeats its last frame
(same index, same timestamp, or a bit-identical image: real sensors never give two
identical noisy frames) is *frozen*; a frame without a fix is retried a bounded number of
times.  Failures raise :class:`SensingError` with ``cause`` one of ``"no_fix"``,
``"frozen_camera"``, ``"camera_timeout"``, ``"camera_error"``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import ConfigError, DeviceError, DeviceTimeoutError

__all__ = ["SensingError", "FixSource"]


class SensingError(DeviceError):
    """No usable fix; ``cause`` names why ('no_fix', 'frozen_camera', 'camera_timeout')."""

    def __init__(self, cause: str, message: str, *, frames: int = 0):
        self.cause = cause
        self.frames = frames
        super().__init__(f"{cause}: {message}")


class FixSource:
    """Frames from ``camera`` turned into fixes by ``locate(frame, prior)``.

    Parameters
    ----------
    camera : Camera
        An open camera.
    locate : callable
        ``locate(frame, prior) -> fix`` with ``.status`` ('ok' or not), ``.reason``,
        ``.x_mm``, ``.y_mm``.
    fix_retries : int
        Frames without a fix tolerated in a row before giving up.
    frozen_retries : int
        Repeated (stale) frames tolerated in a row before declaring the camera frozen.
    grab_timeout_s : float, optional
        Bound for one grab (default: the camera's own).
    """

    def __init__(
        self, camera, locate, *, fix_retries: int = 5, frozen_retries: int = 3, grab_timeout_s: float | None = None
    ):
        for name, v in (("fix_retries", fix_retries), ("frozen_retries", frozen_retries)):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 1000:
                raise ConfigError(f"control.{name}", v, "an integer in 0 .. 1000")
        if grab_timeout_s is not None and not (math.isfinite(grab_timeout_s) and grab_timeout_s > 0):
            raise ConfigError("control.grab_timeout_s", grab_timeout_s, "> 0")
        self.camera = camera
        self.locate = locate
        self.fix_retries = fix_retries
        self.frozen_retries = frozen_retries
        self.grab_timeout_s = grab_timeout_s
        self._last = None  # last frame seen
        self.frames_grabbed = 0
        self.no_fix_frames = 0
        self.locate_wall_s = 0.0

    def _is_repeat(self, frame) -> bool:
        last = self._last
        if last is None:
            return False
        if frame.index == last.index or frame.timestamp_s <= last.timestamp_s:
            return True
        a, b = frame.image, last.image
        # A blank (dropped) frame may repeat a blank one; that is a dropped frame, not a freeze.
        return a.shape == b.shape and a.any() and np.array_equal(a, b)

    def fresh(self, after_s: float | None = None, prior=None):
        """The next usable (fix, frame) exposed after ``after_s``; SensingError otherwise."""
        stale = 0
        misses = 0
        last_reason = ""
        while True:
            try:
                frame = self.camera.grab(self.grab_timeout_s)
            except DeviceTimeoutError as exc:
                raise SensingError("camera_timeout", str(exc), frames=self.frames_grabbed) from exc
            except DeviceError as exc:
                raise SensingError("camera_error", str(exc), frames=self.frames_grabbed) from exc
            self.frames_grabbed += 1
            repeat = self._is_repeat(frame)
            if not repeat:
                self._last = frame
            if repeat or (after_s is not None and frame.timestamp_s < after_s):
                stale += 1
                if stale > self.frozen_retries:
                    raise SensingError(
                        "frozen_camera",
                        f"{stale} frames in a row repeat frame {frame.index} "
                        f"(t = {frame.timestamp_s:.3f} s); the camera delivers no new images",
                        frames=self.frames_grabbed,
                    )
                continue
            stale = 0
            t0 = time.perf_counter()
            fix = self.locate(frame, prior)
            self.locate_wall_s += time.perf_counter() - t0
            if getattr(fix, "status", None) == "ok" and math.isfinite(fix.x_mm) and math.isfinite(fix.y_mm):
                return fix, frame
            misses += 1
            self.no_fix_frames += 1
            last_reason = getattr(fix, "reason", "") or str(getattr(fix, "status", "?"))
            if misses > self.fix_retries:
                raise SensingError(
                    "no_fix",
                    f"{misses} frames in a row without a fix (last: {last_reason})",
                    frames=self.frames_grabbed,
                )
