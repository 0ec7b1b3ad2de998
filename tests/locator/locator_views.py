"""Twin views shared by the locator tests (imported by name: pytest puts this directory first
on the path)."""

from __future__ import annotations

import math

import numpy as np

from spiralpos.pose import Pose, screen_to_camera_px


def random_views(twin, rng, n):
    """n noisy frames at random poses well inside the screen, any rotation, scale +-5 %:
    (frames, poses)."""
    frames, poses = [], []
    for _ in range(n):
        pose = Pose(
            rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), 0.0052 * rng.uniform(0.95, 1.05)
        )
        frames.append(twin.render(pose, rng).image)
        poses.append(pose)
    return frames, poses


def readout_move(pose: Pose, length_px: float, direction_deg: float):
    """(start, end) poses of a straight move of ``length_px`` image px (at the pose's scale)
    in ``direction_deg`` on the screen, centred on ``pose``: what a rolling-shutter frame
    sees during its readout (``Twin.render(start, ..., motion_to=end, rolling_shutter=True)``)."""
    d = 0.5 * length_px * pose.scale_mm_per_px
    a = math.radians(direction_deg)
    start = Pose(pose.x_mm - d * math.cos(a), pose.y_mm - d * math.sin(a), pose.theta_rad, pose.scale_mm_per_px)
    end = Pose(pose.x_mm + d * math.cos(a), pose.y_mm + d * math.sin(a), pose.theta_rad, pose.scale_mm_per_px)
    return start, end


def image_motion_px(start: Pose, end: Pose, shape_hw) -> np.ndarray:
    """How far a screen point near the view's centre moves in the image from start to end, px."""
    p = np.array([0.5 * (start.x_mm + end.x_mm), 0.5 * (start.y_mm + end.y_mm)])
    return np.asarray(screen_to_camera_px(end, p, shape_hw)) - np.asarray(screen_to_camera_px(start, p, shape_hw))


def z_score(fix, truth: Pose) -> float:
    """The larger axis's |error| / sigma of an ok fix."""
    return max(abs(fix.x_mm - truth.x_mm) / fix.sigma_x_mm, abs(fix.y_mm - truth.y_mm) / fix.sigma_y_mm)
