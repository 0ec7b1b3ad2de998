"""Simulated devices: a geared stepper stage and the twin camera that looks at it."""

from .clock import SimClock
from .stage import SimAxis, SimStage
from .camera import Mount, TwinCamera

__all__ = ["SimClock", "SimAxis", "SimStage", "Mount", "TwinCamera"]
