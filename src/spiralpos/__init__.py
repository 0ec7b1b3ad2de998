"""spiralpos: absolute XY micro-positioning from a camera looking at a spiral on an LCD."""

from .errors import (ConfigError, DeviceError, DeviceTimeoutError, FrameError, LimitError,
                     PatternFileError, SpiralposError)
from .geometry import LogSpiral
from .pattern import ArmZone, Pattern, PatternDesign, Screen, load_pattern
from .presets import pattern_preset

__version__ = "0.1.0"

__all__ = [
    "SpiralposError", "ConfigError", "PatternFileError", "FrameError", "LimitError",
    "DeviceError", "DeviceTimeoutError", "LogSpiral", "Screen", "ArmZone", "PatternDesign",
    "Pattern", "load_pattern", "pattern_preset", "__version__",
]
