"""The overlay drawn over the camera frame on the monitor: a small JSON of primitives.

Coordinates are camera pixels (u, v) of the design notes (origin at the top-left corner of
the frame, u right, v down), so the browser only scales them to the canvas.  Format,
version 1::

    {
        "version": 1,
        "frame_px": [W, H],
        "items": [
            {"type": "polyline", "role": "arm", "label": "zone 2 arm 7", "points": [[u, v], ...]},
            {"type": "circle", "role": "marker", "centre": [u, v], "radius_px": r},
            {"type": "lattice", "role": "lattice", "origin": [u, v], "a": [du, dv], "b": [du, dv], "cells": n},
            {"type": "points", "role": "used", "label": "...", "points": [[u, v], ...]},
            {"type": "cross", "role": "centre", "centre": [u, v]},
        ],
    }

``role`` picks the colour: ``arm`` (the pattern's arms where the fix puts them),
``marker`` (the central disk's edge), ``lattice`` (the LCD pixel grid near the frame
centre: one cell is one LCD pixel), ``used`` (points the locator measured), ``centre``.
Arms, marker and lattice are the pattern drawn through the fix's pose, so they lie on
the frame's dark lines exactly when the fix is right; points come from the fix's own
diagnostics where it has them.
"""

from __future__ import annotations

import math

import numpy as np

from ..pattern import Pattern
from ..pose import Pose, camera_to_screen_mm, screen_to_camera_px

__all__ = ["OVERLAY_VERSION", "pose_overlay", "points_item", "empty_overlay"]

OVERLAY_VERSION = 1
_DECIMALS = 1  # 0.1 camera px: finer than anyone can see, and keeps the JSON small


def empty_overlay(frame_size_px: tuple[int, int]) -> dict:
    """An overlay without items.

    Parameters
    ----------
    frame_size_px : (int, int)
        Frame width and height, camera px.

    Returns
    -------
    dict
        ``{"version": OVERLAY_VERSION, "frame_px": [W, H], "items": []}``.
    """
    return {"version": OVERLAY_VERSION, "frame_px": [int(frame_size_px[0]), int(frame_size_px[1])], "items": []}


def _uv_list(uv: np.ndarray) -> list:
    return np.round(np.asarray(uv, float), _DECIMALS).tolist()


def points_item(points_uv, *, role: str = "used", label: str = "", max_points: int = 2000) -> dict:
    """A ``points`` item from an (n, 2) array of camera points (thinned to ``max_points``).

    Parameters
    ----------
    points_uv : array_like (n, 2)
        Camera points (u, v), px; non-finite ones are left out.
    role : str
        The item's role (its colour), e.g. ``"used"``.
    label : str
        The item's label.
    max_points : int
        At most this many points, evenly thinned.

    Returns
    -------
    dict
        The item (module docstring), camera px to 0.1 px.
    """
    pts = np.asarray(points_uv, float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    return {"type": "points", "role": role, "label": label, "points": _uv_list(pts)}


def pose_overlay(
    pattern: Pattern, pose: Pose, frame_size_px: tuple[int, int], *, step_px: float = 6.0, lattice_cells: int = 3
) -> dict:
    """Arms, marker and LCD lattice of ``pattern`` as seen through ``pose``.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The fix's pose (x, y mm, theta rad, scale mm per camera px).
    frame_size_px : (int, int)
        Frame width and height, camera px.
    step_px : float
        Spacing of polyline points along an arm, camera px.
    lattice_cells : int
        Half-width, in LCD pixels, of the lattice patch drawn around the frame centre.

    Returns
    -------
    dict
        The overlay (module docstring), camera px.
    """
    w, h = int(frame_size_px[0]), int(frame_size_px[1])
    hw = (h, w)
    out = empty_overlay((w, h))
    items = out["items"]
    d = pattern.design
    cx, cy = d.centre_mm
    corners = camera_to_screen_mm(pose, np.array([[0, 0], [w, 0], [w, h], [0, h]], float), hw)
    r_corner = np.hypot(corners[:, 0] - cx, corners[:, 1] - cy)
    centre_uv = screen_to_camera_px(pose, np.array([cx, cy]), hw)
    centre_inside = 0 <= centre_uv[0] <= w and 0 <= centre_uv[1] <= h
    # nearest point of the view to the spiral centre (the view is a rectangle in camera px)
    near_uv = np.clip(centre_uv, [0, 0], [w, h])
    r_lo = 0.0 if centre_inside else float(np.hypot(*(camera_to_screen_mm(pose, near_uv, hw) - np.array([cx, cy]))))
    r_hi = float(r_corner.max())
    step_mm = step_px * pose.scale_mm_per_px

    radii = [z.r_min_mm for z in d.zones] + [math.inf]
    for zi, zone in enumerate(d.zones):
        r1 = max(r_lo, radii[zi], d.marker_radius_mm)
        r2 = min(r_hi, radii[zi + 1])
        if not r2 > r1:
            continue
        sp = d.spiral(zi)
        t1, t2 = float(sp.t_at_radius(r1)), float(sp.t_at_radius(r2))
        for arm in range(zone.arms):
            t = sp.sample_equal_arc(t1, t2 + 1e-12, step_mm, arm)
            if len(t) < 2:
                continue
            uv = screen_to_camera_px(pose, sp.point_mm(t, arm), hw)
            inside = (
                (uv[:, 0] >= -step_px) & (uv[:, 0] <= w + step_px) & (uv[:, 1] >= -step_px) & (uv[:, 1] <= h + step_px)
            )
            for run in _runs(inside):
                if len(run) >= 2:
                    items.append(
                        {
                            "type": "polyline",
                            "role": "arm",
                            "label": f"zone {zi} arm {arm}",
                            "points": _uv_list(uv[run]),
                        }
                    )

    if d.marker_radius_mm > 0:
        r_px = d.marker_radius_mm / pose.scale_mm_per_px
        gap = np.hypot(*(np.clip(centre_uv, [0, 0], [w, h]) - centre_uv))
        if gap <= r_px:
            items.append(
                {
                    "type": "circle",
                    "role": "marker",
                    "centre": _uv_list(centre_uv),
                    "radius_px": round(float(r_px), _DECIMALS),
                }
            )

    # The LCD lattice near the frame centre: the corner of the LCD pixel nearest to it, and
    # the camera-pixel vectors of one LCD pixel along the screen's x and y.
    p = pattern.screen.pitch_mm
    corner_mm = np.round(np.array([pose.x_mm, pose.y_mm]) / p) * p
    origin_uv = screen_to_camera_px(pose, corner_mm, hw)
    a_uv = screen_to_camera_px(pose, corner_mm + [p, 0.0], hw) - origin_uv
    b_uv = screen_to_camera_px(pose, corner_mm + [0.0, p], hw) - origin_uv
    items.append(
        {
            "type": "lattice",
            "role": "lattice",
            "origin": _uv_list(origin_uv),
            "a": np.round(a_uv, 3).tolist(),
            "b": np.round(b_uv, 3).tolist(),
            "cells": int(lattice_cells),
        }
    )
    items.append({"type": "cross", "role": "centre", "centre": [w / 2.0, h / 2.0]})
    return out


def _runs(mask: np.ndarray) -> list[np.ndarray]:
    """Index arrays of the consecutive True stretches of a boolean array."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1) + 1
    return np.split(idx, breaks)
