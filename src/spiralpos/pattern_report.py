"""How many spiral arms a camera view sees, everywhere on the screen.

A line of the pattern that crosses a view crosses its border, so counting the distinct
lines met along the border of the view rectangle counts the arms in view (an arm that
winds through the view twice counts twice: the locator sees two lines).  Lines are told
apart by their winding index c = (ln(r/a)/b - phi + phase) N / (2 pi), an integer on each
line, with phi unwrapped about the view's own direction from the centre so that c is
continuous inside one view; in nested zones the index is expressed in the finest zone's
numbering so that an arm that runs through a zone boundary counts once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .raster import line_distance_mm

__all__ = ["ArmVisibility", "arm_visibility_map"]

# Object-space field of view of the default camera: 1280 x 1024 px at 5.2 um/px.
DEFAULT_VIEW_MM = (1280 * 0.0052, 1024 * 0.0052)


@dataclass(frozen=True)
class ArmVisibility:
    """Arms seen by a view centred at each grid position (minimum over the rotations).

    Attributes
    ----------
    x_mm, y_mm : ndarray
        Grid of view centres (1-D each).
    arms_in_view : ndarray (len(y_mm), len(x_mm)) of int
        Minimum over the rotations of the number of distinct lines crossing the view.
    marker_in_view : ndarray of bool
        The view overlaps the central marker (it sees the marker's edge instead).
    on_screen : ndarray of bool
        The whole view lies on the screen (at every rotation tested).
    worst_arms : int
        Fewest arms over views wholly on the screen and clear of the marker.
    worst_xy_mm : (float, float)
        Where that worst view is.
    """

    x_mm: np.ndarray
    y_mm: np.ndarray
    arms_in_view: np.ndarray
    marker_in_view: np.ndarray
    on_screen: np.ndarray
    worst_arms: int
    worst_xy_mm: tuple[float, float]
    view_mm: tuple[float, float]


def _border_points(w_mm: float, h_mm: float, step_mm: float) -> np.ndarray:
    n_w = max(int(math.ceil(w_mm / step_mm)), 2)
    n_h = max(int(math.ceil(h_mm / step_mm)), 2)
    u = np.linspace(-w_mm / 2, w_mm / 2, n_w)
    v = np.linspace(-h_mm / 2, h_mm / 2, n_h)
    top = np.stack([u, np.full_like(u, -h_mm / 2)], 1)
    bottom = np.stack([u, np.full_like(u, h_mm / 2)], 1)
    left = np.stack([np.full_like(v, -w_mm / 2), v], 1)
    right = np.stack([np.full_like(v, w_mm / 2), v], 1)
    return np.concatenate([top, right, bottom[::-1], left[::-1]])


def _count_lines(pattern, cx: np.ndarray, cy: np.ndarray, border: np.ndarray) -> np.ndarray:
    """Distinct lines crossing the border for views centred at (cx, cy) (1-D arrays)."""
    des = pattern.design
    x = cx[:, None] + border[None, :, 0]
    y = cy[:, None] + border[None, :, 1]
    d, _, _, r = line_distance_mm(pattern, x, y)
    ink = np.abs(d) < des.line_width_px * pattern.screen.pitch_mm / 2.0
    zone = des.zone_index(r)
    arms = np.array([z.arms for z in des.zones])[zone]
    n_max = max(z.arms for z in des.zones)
    nested = all(n_max % z.arms == 0 for z in des.zones)
    phi_view = np.arctan2(cy - des.centre_mm[1], cx - des.centre_mm[0])[:, None]
    phi = np.arctan2(y - des.centre_mm[1], x - des.centre_mm[0])
    phi_u = phi_view + (phi - phi_view + math.pi) % (2 * math.pi) - math.pi
    with np.errstate(divide="ignore"):
        c = np.round((np.log(r / des.a_mm) / des.b - phi_u + des.phase_rad) * arms / (2 * math.pi))
    if nested:
        ident = c * (n_max // arms)
    else:
        ident = c * len(des.zones) + zone  # distinct per zone
    ident = np.where(ink, ident, np.nan)
    s = np.sort(ident, axis=1)
    distinct = (np.diff(s, axis=1) != 0) & np.isfinite(s[:, 1:])
    return np.where(np.isfinite(s[:, 0]), 1 + distinct.sum(axis=1), 0)


def arm_visibility_map(
    pattern,
    *,
    view_mm: tuple[float, float] = DEFAULT_VIEW_MM,
    step_mm: float = 0.5,
    rotations_rad=(0.0, math.pi / 4, math.pi / 2),
    border_step_mm: float | None = None,
    progress=None,
) -> ArmVisibility:
    """Count the arms a view of ``view_mm`` (width, height) sees at every grid position.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    view_mm : (float, float)
        View width and height on the screen, mm.
    step_mm : float
        Grid step of the view centres, mm.
    rotations_rad : sequence of float
        View rotations tested; the minimum count over them is reported.
    border_step_mm : float, optional
        Sampling step along the view's border; default a quarter of the line width.
    progress : callable, optional
        Called with the number of grid rows done, for progress bars.

    Returns
    -------
    ArmVisibility
        The arm counts on the grid of view centres.
    """
    scr = pattern.screen
    w, h = view_mm
    bstep = border_step_mm or pattern.design.line_width_px * scr.pitch_mm / 4.0
    border0 = _border_points(w, h, bstep)
    xs = np.arange(step_mm / 2, scr.width_mm, step_mm)
    ys = np.arange(step_mm / 2, scr.height_mm, step_mm)
    counts = np.full((ys.size, xs.size), np.iinfo(np.int64).max, dtype=np.int64)
    on_screen = np.ones((ys.size, xs.size), bool)
    cxm, cym = np.meshgrid(xs, ys)
    des = pattern.design
    for rot in rotations_rad:
        c, s = math.cos(rot), math.sin(rot)
        border = border0 @ np.array([[c, s], [-s, c]])
        ext_x = np.abs(border[:, 0]).max()
        ext_y = np.abs(border[:, 1]).max()
        on_screen &= (
            (cxm - ext_x >= 0) & (cxm + ext_x <= scr.width_mm) & (cym - ext_y >= 0) & (cym + ext_y <= scr.height_mm)
        )
        for iy in range(ys.size):
            counts[iy] = np.minimum(counts[iy], _count_lines(pattern, xs, np.full_like(xs, ys[iy]), border))
            if progress is not None:
                progress(1)
    # conservatively: a view overlaps the marker if its circumscribed circle does
    half_diag = math.hypot(w, h) / 2
    dist_c = np.hypot(cxm - des.centre_mm[0], cym - des.centre_mm[1])
    marker = dist_c < des.marker_radius_mm + half_diag
    valid = on_screen & ~marker
    if valid.any():
        masked = np.where(valid, counts, np.iinfo(np.int64).max)
        iy, ix = np.unravel_index(np.argmin(masked), masked.shape)
        worst, where = int(counts[iy, ix]), (float(xs[ix]), float(ys[iy]))
    else:
        worst, where = 0, (math.nan, math.nan)
    return ArmVisibility(xs, ys, counts, marker, on_screen, worst, where, (w, h))
