"""Simulated devices: a geared stepper stage and the twin camera that looks at it."""

from .camera import Mount, TwinCamera
from .clock import SimClock
from .stage import SimAxis, SimStage

__all__ = ["SimClock", "SimAxis", "SimStage", "Mount", "TwinCamera"]
