"""Closed-loop positioning: the controller, the stage-to-screen calibration, the demo.

Uses devices and a locator; nothing in the core imports it.
"""

from .calibration import CalibrationResult, StageCalibration, calibrate_stage
from .controller import ControlError, Controller, DeadReckoning, IterationRecord, MoveResult, default_tolerance_um
from .sensing import FixSource, SensingError
from .stub import StubFix, TruthLocator

__all__ = [
    "StageCalibration",
    "CalibrationResult",
    "calibrate_stage",
    "Controller",
    "DeadReckoning",
    "ControlError",
    "MoveResult",
    "IterationRecord",
    "FixSource",
    "SensingError",
    "StubFix",
    "TruthLocator",
    "default_tolerance_um",
]
