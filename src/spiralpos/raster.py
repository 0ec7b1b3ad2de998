"""Rasterise a pattern into the screen's 8-bit framebuffer with exact-area anti-aliasing.

Each LCD pixel gets the fraction of its area covered by ink (lines and marker), then that
fraction is written in linear light through the screen's gamma, so that the light the
panel emits from each pixel is proportional to the covered area.

Coverage of a line is computed in closed form: within one pixel the line is treated as a
straight band (the signed distance to the arm is linearised about the pixel centre), and
the area of a unit square between two parallel lines is a piecewise-quadratic function of
their offsets (:func:`band_coverage`).  The neglected curvature term is of order
pitch^2 / (2 r): below 0.003 px for r >= 1 mm.  Pixels within a pixel diagonal of a circle
where the drawing changes abruptly (the marker's edge, the start of a zone, where the new
arms begin with a square end) are super-sampled instead (32 x 32 per pixel, area
quantised to 1/1024).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["band_coverage", "ink_coverage", "render_framebuffer", "line_distance_mm", "is_ink"]

SUPERSAMPLE = 32


def _square_projection_cdf(t, a, b):
    """P(a U1 + b U2 < t) for U1, U2 uniform on [-1/2, 1/2], a >= b >= 0 (arrays).

    That is the area of the unit square (centred at 0) on the negative side of a line with
    unit normal (a, b) at offset t.
    """
    b = np.maximum(b, 1e-12)
    half_sum = (a + b) / 2.0
    half_diff = (a - b) / 2.0
    t = np.clip(t, -half_sum, half_sum)
    lo = (t + half_sum) ** 2 / (2.0 * a * b)
    mid = 0.5 + t / a
    hi = 1.0 - (half_sum - t) ** 2 / (2.0 * a * b)
    return np.where(t < -half_diff, lo, np.where(t > half_diff, hi, mid))


def band_coverage(distance_px, normal_x, normal_y, half_width_px):
    """Area fraction of a unit pixel inside the band ``|d|`` < half_width.

    Parameters
    ----------
    distance_px : array
        Signed distance from the pixel centre to the band's mid-line, in pixels.
    normal_x, normal_y : array
        Unit normal of the band (only the magnitudes matter).
    half_width_px : float
        Half of the band's width, in pixels.

    Returns
    -------
    ndarray
        The covered fraction of the pixel's area, 0 .. 1.
    """
    ax, ay = np.abs(normal_x), np.abs(normal_y)
    a = np.maximum(ax, ay)
    b = np.minimum(ax, ay)
    d = np.asarray(distance_px, float)
    return _square_projection_cdf(half_width_px - d, a, b) - _square_projection_cdf(-half_width_px - d, a, b)


def line_distance_mm(pattern, x_mm, y_mm):
    """Signed distance to the nearest line of the zone each point falls in, and its normal.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    x_mm, y_mm : array_like
        Screen points, mm.

    Returns
    -------
    d_mm : ndarray
        The first-order perpendicular distance, mm (see
        :meth:`spiralpos.geometry.LogSpiral.assign`).
    nx, ny : ndarray
        The line's unit normal.
    r_mm : ndarray
        The distance from the spiral centre, mm.
    """
    des = pattern.design
    cx, cy = des.centre_mm
    dx = np.asarray(x_mm, float) - cx
    dy = np.asarray(y_mm, float) - cy
    r = np.hypot(dx, dy)
    zone = des.zone_index(r)
    arms = np.array([z.arms for z in des.zones])[zone]
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.arctan2(dy, dx) - des.phase_rad - np.log(r / des.a_mm) / des.b
        period = 2.0 * math.pi / arms
        res = (rho + period / 2.0) % period - period / 2.0
        k = math.hypot(1.0, des.b)
        d = r * des.b * res / k
        er_x, er_y = dx / r, dy / r
    # unit normal (b e_phi - e_r) / sqrt(1 + b^2), with e_phi = (-er_y, er_x)
    nx = (-des.b * er_y - er_x) / k
    ny = (des.b * er_x - er_y) / k
    return d, nx, ny, r


def is_ink(pattern, x_mm, y_mm):
    """True where the screen point is covered by a line or the marker (exact indicator).

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    x_mm, y_mm : array_like
        Screen points, mm.

    Returns
    -------
    ndarray of bool
        Ink there.
    """
    d, _, _, r = line_distance_mm(pattern, x_mm, y_mm)
    half = pattern.design.line_width_px * pattern.screen.pitch_mm / 2.0
    return (np.abs(d) < half) | (r < pattern.design.marker_radius_mm)


def ink_coverage(pattern) -> np.ndarray:
    """Covered area fraction of every LCD pixel, shape (rows, cols), float64 in [0, 1].

    Parameters
    ----------
    pattern : Pattern
        The pattern and its screen.

    Returns
    -------
    ndarray (rows, cols) float64
        The fraction of each screen pixel covered by a line or the marker, 0 .. 1.
    """
    scr = pattern.screen
    p = scr.pitch_mm
    rows, cols = np.mgrid[0 : scr.height_px, 0 : scr.width_px]
    x = (cols + 0.5) * p
    y = (rows + 0.5) * p
    d, nx, ny, r = line_distance_mm(pattern, x, y)
    cov = band_coverage(
        np.nan_to_num(d / p), np.nan_to_num(nx, nan=1.0), np.nan_to_num(ny), pattern.design.line_width_px / 2.0
    )
    cov = np.where(r < pattern.design.marker_radius_mm, 1.0, cov)

    # pixels that a boundary circle crosses: super-sample the exact indicator
    diag = p / math.sqrt(2.0) + 1e-9
    near = np.zeros(r.shape, bool)
    for rb in pattern.design.boundary_radii_mm:
        near |= np.abs(r - rb) <= diag
    near |= r <= diag  # the centre pixel (log-polar distance undefined at r = 0)
    ii, jj = np.nonzero(near)
    if ii.size:
        n = SUPERSAMPLE
        offs = (np.arange(n) + 0.5) / n
        ox, oy = np.meshgrid(offs, offs)
        ox, oy = ox.ravel(), oy.ravel()
        for start in range(0, ii.size, 2048):
            i = ii[start : start + 2048, None]
            j = jj[start : start + 2048, None]
            sx = (j + ox[None, :]) * p
            sy = (i + oy[None, :]) * p
            cov[i[:, 0], j[:, 0]] = is_ink(pattern, sx, sy).mean(axis=1)
    return np.clip(cov, 0.0, 1.0)


def render_framebuffer(pattern) -> np.ndarray:
    """The 8-bit framebuffer that makes the panel emit light in proportion to the lit area.

    Parameters
    ----------
    pattern : Pattern
        The pattern and its screen (polarity, gamma).

    Returns
    -------
    ndarray (rows, cols) uint8
        The framebuffer, one value per screen pixel, DN.
    """
    cov = ink_coverage(pattern)
    emission = 1.0 - cov if pattern.design.polarity == "dark-on-light" else cov
    return np.round(255.0 * emission ** (1.0 / pattern.screen.gamma)).astype(np.uint8)
