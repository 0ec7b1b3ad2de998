"""Random camera poses over the whole screen, for sweeps and benchmarks.

A uniform draw over the screen rarely lands on the places where estimators break: the
spiral's centre (marker and densest arms), the screen's edges and corners (views partly
off the screen).  :func:`sweep_poses` mixes those in on purpose.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from ..pose import Pose

__all__ = ["sweep_poses", "CATEGORIES"]

# category -> share of the draws
CATEGORIES = {"uniform": 0.55, "centre": 0.15, "edge": 0.15, "corner": 0.15}


def sweep_poses(pattern, camera, n: int, rng: np.random.Generator, *, scale_spread: float = 0.0):
    """``n`` random poses with their category (``uniform``, ``centre``, ``edge``, ``corner``).

    Parameters
    ----------
    pattern : Pattern
        Gives the screen size and the spiral centre.
    camera : CameraModel
        Gives the frame size and nominal scale (views near an edge straddle it).
    n : int
        Number of poses (>= 1).
    rng : numpy.random.Generator
    scale_spread : float
        The scale is drawn uniformly in nominal * (1 +- scale_spread), 0 <= spread < 0.5.

    Returns
    -------
    list of (Pose, str)
        Rotations uniform over the full circle.  ``centre``: within 2 mm of the spiral
        centre; ``edge``: the frame centre from a quarter of the view's short side outside an
        edge to 3/4 of it inside (views straddling the edge, and views wholly on the screen
        beside it); ``corner``: likewise near both edges of a corner; ``uniform``: anywhere
        on the screen.
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ConfigError("sweep", n, "an integer >= 1")
    if not (isinstance(scale_spread, (int, float)) and math.isfinite(scale_spread) and 0 <= scale_spread < 0.5):
        raise ConfigError("scale_spread", scale_spread, "a number in [0, 0.5)")
    w_mm, h_mm = pattern.screen.width_mm, pattern.screen.height_mm
    cx, cy = getattr(getattr(pattern, "design", None), "centre_mm", (w_mm / 2, h_mm / 2))
    half_view = 0.5 * camera.nominal_scale_mm_per_px * min(camera.width_px, camera.height_px)
    names = list(CATEGORIES)
    shares = np.array([CATEGORIES[k] for k in names])
    out = []
    for _ in range(n):
        cat = names[int(rng.choice(len(names), p=shares))]
        if cat == "uniform":
            x, y = rng.uniform(0, w_mm), rng.uniform(0, h_mm)
        elif cat == "centre":
            r, a = 2.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            x, y = cx + r * math.cos(a), cy + r * math.sin(a)
        elif cat == "edge":
            # signed distance of the frame centre from the edge, + inside: from a quarter
            # view off the screen to wholly on it
            d = rng.uniform(-0.5 * half_view, 1.5 * half_view)
            side = int(rng.integers(4))
            t = rng.uniform(0, w_mm if side < 2 else h_mm)
            x, y = (t, d) if side == 0 else (t, h_mm - d) if side == 1 else (d, t) if side == 2 else (w_mm - d, t)
        else:
            dx, dy = rng.uniform(-0.5 * half_view, 1.5 * half_view, size=2)
            right, bottom = bool(rng.integers(2)), bool(rng.integers(2))
            x = w_mm - dx if right else dx
            y = h_mm - dy if bottom else dy
        s = camera.nominal_scale_mm_per_px * (1.0 + rng.uniform(-scale_spread, scale_spread))
        out.append((Pose(float(x), float(y), float(rng.uniform(-math.pi, math.pi)), float(s)), cat))
    return out
