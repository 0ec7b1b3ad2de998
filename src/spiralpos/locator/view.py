"""What of the screen a view at a pose holds: its edges, the central marker.

Decided from the pose and the pattern, not from the image (a dark blob in the frame may be
the marker or the bezel beyond the screen's edge).
"""

from __future__ import annotations

import math

import numpy as np

from ..pose import Pose, camera_to_screen_mm, screen_to_camera_px

__all__ = ["borders_in_view", "marker_in_view"]


def borders_in_view(pattern, pose: Pose, shape_hw) -> tuple[bool, bool]:
    """Whether a vertical (x) or horizontal (y) edge of the screen lies in the view at ``pose``.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The camera's pose (mm, rad, mm / px).
    shape_hw : (int, int)
        The frame's (H, W), px.

    Returns
    -------
    (bool, bool)
        An x edge, a y edge in view.
    """

    h, w = shape_hw
    c = camera_to_screen_mm(pose, np.array([[0, 0], [w, 0], [0, h], [w, h]], float), (h, w))
    bx = bool(np.any((c[:, 0] < 0) | (c[:, 0] > pattern.screen.width_mm)))
    by = bool(np.any((c[:, 1] < 0) | (c[:, 1] > pattern.screen.height_mm)))
    return bx, by


def marker_in_view(pattern, pose: Pose, shape_hw) -> bool:
    """Whether the central marker disk overlaps the camera's view at ``pose``.

    Decided from the pose, not from the image: wide ink in the frame is also the dark bezel
    beyond the screen's edge, so a dark blob alone does not mean the marker is seen.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The camera's pose (mm, rad, mm / px).
    shape_hw : (int, int)
        The frame's (H, W), px.

    Returns
    -------
    bool
        The marker overlaps the frame.
    """

    h, w = shape_hw
    r_px = pattern.design.marker_radius_mm / pose.scale_mm_per_px
    if not (r_px > 0 and math.isfinite(r_px)):
        return False
    u, v = screen_to_camera_px(pose, np.asarray(pattern.design.centre_mm, float), (h, w))
    # distance from the marker centre to the nearest point of the frame rectangle
    du = max(0.0, -u, u - w)
    dv = max(0.0, -v, v - h)
    return bool(math.hypot(du, dv) < r_px)
