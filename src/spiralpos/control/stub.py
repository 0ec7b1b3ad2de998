"""A truth-based stand-in for the locator, for tests and fast simulations.

It reads the true pose that a simulated camera attaches to each frame
(``Frame.truth``), adds seeded Gaussian noise and can inject ``no_fix`` at random.  A
blank (flat zero) frame, which is how the twin camera delivers a dropped frame, gives
``no_fix`` with reason ``"blank frame"``.  It never looks at the image otherwise, so it
says nothing about the real locator's accuracy; it exercises the control loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

__all__ = ["StubFix", "TruthLocator"]


@dataclass(frozen=True)
class StubFix:
    """The fields of :class:`spiralpos.Fix` that the controller reads."""

    status: str
    reason: str
    x_mm: float = math.nan
    y_mm: float = math.nan
    theta_rad: float = math.nan
    scale_mm_per_px: float = math.nan
    sigma_x_mm: float = math.nan
    sigma_y_mm: float = math.nan

    @property
    def ok(self) -> bool:
        return self.status == "ok"


class TruthLocator:
    """Callable ``(frame, prior=None) -> StubFix`` from the frame's true pose.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the noise and of injected failures.
    sigma_um : float
        Standard deviation of the position noise per axis, um.
    no_fix_probability : float
        Probability of a ``no_fix`` on a good frame, 0 .. 1.
    """

    name = "stub (true pose + noise)"

    def __init__(self, rng: np.random.Generator, *, sigma_um: float = 0.02, no_fix_probability: float = 0.0):
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("stub.rng", rng, "a numpy.random.Generator")
        if not (math.isfinite(sigma_um) and sigma_um >= 0):
            raise ConfigError("stub.sigma_um", sigma_um, ">= 0")
        if not 0 <= no_fix_probability <= 1:
            raise ConfigError("stub.no_fix_probability", no_fix_probability, "in [0, 1]")
        self.rng = rng
        self.sigma_mm = sigma_um * 1e-3
        self.no_fix_probability = float(no_fix_probability)

    def __call__(self, frame, prior=None) -> StubFix:
        truth = getattr(frame, "truth", None)
        if truth is None:
            return StubFix("no_fix", "no true pose on this frame (not a simulated camera)")
        img = frame.image
        if img.size and not img.any():
            return StubFix("no_fix", "blank frame")
        if self.no_fix_probability and self.rng.random() < self.no_fix_probability:
            return StubFix("no_fix", "injected no_fix")
        dx, dy = self.rng.normal(0.0, self.sigma_mm, 2) if self.sigma_mm else (0.0, 0.0)
        return StubFix(
            "ok",
            "",
            truth.x_mm + float(dx),
            truth.y_mm + float(dy),
            truth.theta_rad,
            truth.scale_mm_per_px,
            self.sigma_mm,
            self.sigma_mm,
        )
