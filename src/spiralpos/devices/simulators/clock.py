"""A simulated clock shared by the simulated stage and camera.

Simulated moves and exposures advance this clock instead of sleeping, so a thousand
moves of a stage that steps at 1 kHz run in seconds while every reported time is the
time the real rig would have taken.
"""

from __future__ import annotations

import threading

from ...errors import ConfigError

__all__ = ["SimClock"]


class SimClock:
    """Monotonic simulated time in seconds, starting at ``start_s``."""

    def __init__(self, start_s: float = 0.0):
        self._t = float(start_s)
        self._lock = threading.Lock()

    def now(self) -> float:
        with self._lock:
            return self._t

    def advance(self, dt_s: float) -> float:
        if not dt_s >= 0:  # also catches NaN
            raise ConfigError("clock.dt_s", dt_s, ">= 0")
        with self._lock:
            self._t += float(dt_s)
            return self._t

    __call__ = now
