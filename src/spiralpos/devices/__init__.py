"""Device contracts (:mod:`.abc`) and their backends: real by kind, simulated beside them.

Hardware libraries (nidaqmx, pyserial, harvesters, OpenCV capture) are imported inside
the backends that need them, never here.
"""

from .abc import AXES, Camera, Frame, Stage, Status

__all__ = ["AXES", "Camera", "Frame", "Stage", "Status"]
