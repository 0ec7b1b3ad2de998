"""What the locator knows about the camera, as data: runtime code reads these, the fits
in :mod:`spiralpos.calibration` write them.

* :mod:`.camera` -- :class:`CameraInfo` and camera.json;
* :mod:`.lens` -- the lens's distortion and the view's projection (a tilted camera);
* :mod:`.screen_response` -- :class:`ScreenResponse`, the image model of screen and lens
  the polish fits to every pixel.
"""

from __future__ import annotations

from .camera import CameraInfo, load_camera
from .screen_response import ScreenResponse

__all__ = ["CameraInfo", "load_camera", "ScreenResponse"]
