"""spiralpos: absolute XY micro-positioning from a camera looking at a spiral on an LCD."""

from .errors import (
    ConfigError,
    DeviceError,
    DeviceTimeoutError,
    FrameError,
    LimitError,
    PatternFileError,
    SpiralposError,
)
from .geometry import LogSpiral
from .pattern import ArmZone, Pattern, PatternDesign, Screen, load_pattern
from .presets import pattern_preset

__version__ = "0.1.0"


def __getattr__(name):
    # The locator is loaded on first use, not at import (it pulls in OpenCV and SciPy).
    # Its package is spiralpos.locator; the function is spiralpos.locate.
    if name in ("locate", "Fix", "CameraInfo", "load_camera", "Limits"):
        from . import locator

        return getattr(locator, name)
    if name in ("calibrate_camera", "fit_camera"):
        from . import calibration

        return getattr(calibration, name)
    raise AttributeError(f"module 'spiralpos' has no attribute {name!r}")


__all__ = [
    "SpiralposError",
    "ConfigError",
    "PatternFileError",
    "FrameError",
    "LimitError",
    "DeviceError",
    "DeviceTimeoutError",
    "LogSpiral",
    "Screen",
    "ArmZone",
    "PatternDesign",
    "Pattern",
    "load_pattern",
    "pattern_preset",
    "locate",
    "Fix",
    "CameraInfo",
    "load_camera",
    "Limits",
    "calibrate_camera",
    "fit_camera",
    "__version__",
]
