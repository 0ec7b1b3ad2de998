"""The camera pose on the screen and the one mapping between camera and screen coordinates.

Conventions (design notes, section 2; tested in tests/test_pose.py):

* camera frame: continuous pixel coordinates (u, v), origin at the top-left corner of the
  top-left camera pixel, u right, v down; pixel (row, col) has its centre at
  (col + 0.5, row + 0.5); a frame is W x H pixels;
* pose (x, y, theta, s): the screen point imaged at camera point (u, v) is
  S = (x, y) + s R(theta) (u - W/2, v - H/2), R(theta) = [[cos, -sin], [sin, cos]];
  (x, y) is the screen point at the centre of the frame, theta turns the camera's u axis
  into the screen's x axis, s is the object-space size of a camera pixel in mm.  The
  camera sees the screen face on, not mirrored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import ConfigError

__all__ = ["Pose", "camera_to_screen_mm", "screen_to_camera_px"]


@dataclass(frozen=True)
class Pose:
    """Camera pose on the screen.

    Parameters
    ----------
    x_mm, y_mm : float
        Screen point at the centre of the frame, mm.
    theta_rad : float
        Rotation from camera u axis to screen x axis, rad.
    scale_mm_per_px : float
        Object-space size of one camera pixel, mm (> 0).
    """

    x_mm: float
    y_mm: float
    theta_rad: float = 0.0
    scale_mm_per_px: float = 0.0052

    def __post_init__(self):
        for f in ("x_mm", "y_mm", "theta_rad"):
            if not math.isfinite(getattr(self, f)):
                raise ConfigError(f"pose.{f}", getattr(self, f), "finite")
        if not (math.isfinite(self.scale_mm_per_px) and self.scale_mm_per_px > 0):
            raise ConfigError("pose.scale_mm_per_px", self.scale_mm_per_px, "a finite number > 0")

    def to_dict(self) -> dict:
        return {
            "x_mm": self.x_mm,
            "y_mm": self.y_mm,
            "theta_rad": self.theta_rad,
            "scale_mm_per_px": self.scale_mm_per_px,
        }

    @classmethod
    def from_dict(cls, d: dict) -> Pose:
        return cls(float(d["x_mm"]), float(d["y_mm"]), float(d["theta_rad"]), float(d["scale_mm_per_px"]))


def camera_to_screen_mm(pose: Pose, uv_px: ArrayLike, frame_shape_hw: tuple[int, int]) -> np.ndarray:
    """Screen points (x, y) mm seen at camera points (u, v) px; arrays of shape (..., 2).

    Parameters
    ----------
    pose : Pose
        The camera's pose: the frame centre on the screen (mm), rotation (rad), scale (mm / px).
    uv_px : array_like (..., 2)
        Camera points (u, v), px from the frame's top-left corner.
    frame_shape_hw : (int, int)
        The frame's (H, W), px.

    Returns
    -------
    ndarray (..., 2)
        The screen points (x, y), mm.
    """
    h, w = frame_shape_hw
    uv = np.asarray(uv_px, float)
    du = uv[..., 0] - w / 2.0
    dv = uv[..., 1] - h / 2.0
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    k = pose.scale_mm_per_px
    return np.stack([pose.x_mm + k * (c * du - s * dv), pose.y_mm + k * (s * du + c * dv)], axis=-1)


def screen_to_camera_px(pose: Pose, xy_mm: ArrayLike, frame_shape_hw: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`camera_to_screen_mm`: camera points (u, v) px of screen points.

    Parameters
    ----------
    pose : Pose
        The camera's pose: the frame centre on the screen (mm), rotation (rad), scale (mm / px).
    xy_mm : array_like (..., 2)
        Screen points (x, y), mm.
    frame_shape_hw : (int, int)
        The frame's (H, W), px.

    Returns
    -------
    ndarray (..., 2)
        The camera points (u, v), px.
    """
    h, w = frame_shape_hw
    xy = np.asarray(xy_mm, float)
    dx = (xy[..., 0] - pose.x_mm) / pose.scale_mm_per_px
    dy = (xy[..., 1] - pose.y_mm) / pose.scale_mm_per_px
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    return np.stack([w / 2.0 + c * dx + s * dy, h / 2.0 - s * dx + c * dy], axis=-1)
