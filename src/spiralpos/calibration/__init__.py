"""Calibration: frames of the screen -> the camera's model (:class:`~spiralpos.locator.CameraInfo`).

Every fit that turns frames into a camera model lives here, never in the locator: runtime
code only reads the models (:mod:`spiralpos.locator.models`), as OpenCV's ``calibrateCamera``
is apart from ``solvePnP``.

* :func:`fit_camera` (the model and a :class:`CalibrationReport`) and :func:`calibrate_camera`
  (the model alone) -- the whole camera (lattice offsets, lens, tilt, screen
  response, rolling shutter) from frames at known poses;
* :func:`calibrate_distortion` -- the lens and the view's projection from the lattice of
  frames at any poses;
* :func:`calibrate_screen_response` -- the image model the polish fits.
"""

from __future__ import annotations

from .camera import CalibrationReport, CameraCalibration, calibrate_camera, calibrate_lattice_offset, fit_camera
from .lens import DistortionFit, calibrate_distortion
from .screen_response import ResponseCalibration, calibrate_screen_response

__all__ = [
    "calibrate_camera",
    "fit_camera",
    "CameraCalibration",
    "CalibrationReport",
    "calibrate_lattice_offset",
    "calibrate_distortion",
    "DistortionFit",
    "calibrate_screen_response",
    "ResponseCalibration",
]
