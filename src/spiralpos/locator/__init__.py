"""The absolute locator: one camera frame to the camera's (x, y, theta) on the screen.

::

    from spiralpos import locate, load_pattern

    fix = locate(frame, load_pattern("out/pattern.json"))
    if fix.ok:
        print(fix.x_mm, fix.y_mm, fix.theta_rad, fix.sigma_x_mm)

Pipeline (docs/locator.md): front end (plane, low-pass, mask, particles, edge points)
-> LCD lattice (scale, rotation mod 90 deg, phase) -> coarse spiral fit at the lattice's
scale (absolute to a few um, picks the 90 deg branch) -> fusion (integer lattice index)
-> integrity checks -> with a calibrated screen response, the polish (the image model
fitted to every pixel, at the Cramer-Rao bound); a spiral-only fallback when the lattice
is not resolved.
"""

from __future__ import annotations

from .fix import Diagnostics, Fix
from .limits import DEFAULT_LIMITS, Limits
from .locate import METHODS, locate
from .models.camera import CameraInfo, load_camera

__all__ = ["locate", "Fix", "Diagnostics", "CameraInfo", "load_camera", "Limits", "DEFAULT_LIMITS", "METHODS"]
