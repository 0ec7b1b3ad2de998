"""The errors spiralpos raises.

Every error is a :class:`SpiralposError` and also inherits the builtin that a caller
would expect (``ValueError`` for bad parameters, ``TimeoutError`` for a device that does
not answer), so ``except ValueError`` keeps working for code that does not know us.
"""

from __future__ import annotations

__all__ = [
    "SpiralposError",
    "ConfigError",
    "PatternFileError",
    "FrameError",
    "LimitError",
    "DeviceError",
    "DeviceTimeoutError",
]


class SpiralposError(Exception):
    """Base class of every error raised on purpose by spiralpos."""


class ConfigError(SpiralposError, ValueError):
    """A parameter is outside its allowed range.

    Parameters
    ----------
    field : str
        Dotted name of the offending field, e.g. ``"pattern.b"``.
    value : object
        The value that was given.
    allowed : str
        Human-readable statement of the allowed range, e.g. ``"> 0"``.
    """

    def __init__(self, field: str, value: object, allowed: str):
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field} = {value!r}: must be {allowed}")


class PatternFileError(SpiralposError, ValueError):
    """A pattern.json that can not be read, or is of an unsupported format version."""


class FrameError(SpiralposError, ValueError):
    """A camera frame that is not an image the locator can take (wrong dtype, shape...)."""


class LimitError(SpiralposError, ValueError):
    """A move or a plan would leave the stage's soft limits; nothing was moved."""


class DeviceError(SpiralposError, RuntimeError):
    """A device is missing, refused a command or reported a fault."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """A device did not answer, or a status did not finish, within the allowed time."""
