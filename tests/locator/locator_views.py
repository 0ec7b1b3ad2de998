"""Twin views shared by the locator tests (imported by name: pytest puts this directory first
on the path)."""

from __future__ import annotations

import math

from spiralpos.pose import Pose


def random_views(twin, rng, n):
    """n noisy frames at random poses well inside the screen, any rotation, scale +-5 %:
    (frames, poses)."""
    frames, poses = [], []
    for _ in range(n):
        pose = Pose(rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi),
                    0.0052 * rng.uniform(0.95, 1.05))
        frames.append(twin.render(pose, rng).image)
        poses.append(pose)
    return frames, poses
