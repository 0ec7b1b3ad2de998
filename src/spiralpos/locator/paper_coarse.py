"""The paper's methods 1-3 as the locator's position estimator (``--method paper1..3``).

The paper finds the spiral centre from samples of one arm: after its enhancement chain,
particle analysis gives mass centres along the line, and methods 1-3
(:mod:`spiralpos.paper.methods`, used as they are) intersect tangent-derived lines.  The
paper's camera is aligned with the screen at a known scale; here the rotation modulo 90
degrees and the scale come from the LCD lattice (the 90-degree branch from the spiral
model's cost), which is generous to the methods: what is compared is their centre, the
absolute position then being  x = centre_on_screen - (centre seen in the view).

Samples: the ink mask of the decimated, low-passed frame is split into connected
components (particles); the line-like component nearest the frame centre is cut into
slices along its principal axis, and each slice's mass centre is one ordered sample.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..paper import methods as pm
from .fix import Diagnostics, Fix, no_fix
from .frontend import edge_points, extract_plane, lowpass_decimated
from .fusion import lattice_candidates
from .lattice.square import coarse_lattice, measure_lattice
from .spiral_fit import model_residuals, robust_cost, screen_offsets

__all__ = ["locate_paper", "arm_samples_px"]


def arm_samples_px(plane, *, decimation: int, period_px: float, line_width_px: float, min_samples: int = 45):
    """Ordered mass-centre samples (camera px) along the line nearest the frame centre.

    Parameters
    ----------
    plane : ndarray (H, W)
        One plane of the frame, DN.
    decimation : int
        Area decimation factor.
    period_px : float
        The LCD lattice period, camera px.
    line_width_px : float
        The pattern's line width, camera px.
    min_samples : int
        Fewer samples than this: None.

    Returns
    -------
    ndarray (n, 2) or None
        The samples (u, v), full-resolution camera px, in order along the line; None
        without a line long enough.
    """
    import cv2

    lp = lowpass_decimated(plane, decimation=decimation, period_px=period_px)
    lit, ink = float(np.percentile(lp, 97)), float(np.percentile(lp, 2))
    if lit - ink <= 1e-6:
        return None
    mask = (lp < 0.5 * (lit + ink)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    hd, wd = mask.shape
    lw = line_width_px / decimation
    best, best_d = None, math.inf
    for i in range(1, n):
        area = stats[i, cv2.CC_STAT_AREA]
        bw, bh = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
        length = math.hypot(bw, bh)
        if length < 10 * lw or area > 3.0 * lw * length:  # specks, or not line-like (marker, bezel)
            continue
        rr, cc = np.nonzero(labels == i)
        d = float(np.min(np.hypot(rr - hd / 2, cc - wd / 2)))
        if d < best_d:
            best, best_d = (rr, cc), d
    if best is None:
        return None
    rr, cc = best
    pts = np.stack([cc + 0.5, rr + 0.5], axis=1).astype(float)
    wts = (lit - lp[rr, cc]).clip(min=0)
    mean = np.average(pts, axis=0, weights=wts + 1e-12)
    cov = np.cov((pts - mean).T, aweights=wts + 1e-12)
    axis = np.linalg.eigh(cov)[1][:, -1]
    proj = (pts - mean) @ axis
    step = max(1.0, 0.5 * lw)
    bins = np.floor((proj - proj.min()) / step).astype(int)
    samples = []
    for bi in range(bins.max() + 1):
        sel = bins == bi
        if sel.sum() < 2:
            continue
        samples.append(np.average(pts[sel], axis=0, weights=wts[sel] + 1e-12))
    if len(samples) < min_samples:
        return None
    return (np.array(samples) - 0.5) * decimation + 0.5 * decimation


def locate_paper(frame, pattern, camera, *, method: str) -> Fix:
    """A fix whose position comes from paper method 1, 2 or 3 (see the module docstring).

    Parameters
    ----------
    frame : ndarray
        The camera frame, (H, W) or (H, W, 3) BGR, uint8 / uint16, DN.
    pattern : Pattern
        The pattern on the screen.
    camera : CameraInfo
        The camera (its colour order and nominal scale).
    method : str
        ``"paper1"``, ``"paper2"`` or ``"paper3"``.

    Returns
    -------
    Fix
        The fix (mm, rad, mm / px), or a no_fix with the reason.
    """

    t0 = time.perf_counter()
    plane = extract_plane(frame, camera.colour)
    pitch = pattern.screen.pitch_mm
    pr = camera.period_range_px(pitch)
    st = coarse_lattice(plane, period_range_px=pr)
    if st is None:
        return no_fix("paper method: the lattice (scale, rotation) is not resolved", method=method)
    lat = measure_lattice(plane, period_range_px=pr, start=st)
    if not lat.success:
        return no_fix(f"paper method: {lat.message}", method=method)
    scale, thetas = lattice_candidates(lat, pitch)
    period = lat.period_px
    lw_px = pattern.design.line_width_px * period
    decim = int(np.clip(round(period / 4.0), 1, 8))
    samples = arm_samples_px(plane, decimation=decim, period_px=period, line_width_px=lw_px)
    if samples is None:
        return no_fix("paper method: no line long enough for the method's samples", method=method)
    h, w = plane.shape
    des = pattern.design
    edges = edge_points(plane, decimation=decim, period_px=period, line_width_px=lw_px, max_points=1500)
    best = None
    for th in thetas:
        c, s = math.cos(th), math.sin(th)
        du, dv = samples[:, 0] - w / 2.0, samples[:, 1] - h / 2.0
        pts = np.stack([scale * (c * du - s * dv), scale * (s * du + c * dv)], axis=1)  # mm, screen axes
        off = min(20, max(3, len(pts) // 3))
        if method == "paper1":
            res = pm.method1_tangent_slope(pts, (0.0, 0.0), alpha_rad=math.atan(1.0 / des.b), offset_points=off)
        elif method == "paper2":
            res = pm.method2_compensated_slope(
                pts, (0.0, 0.0), alpha_rad=math.atan(1.0 / des.b), offset_points=off, lines=max(2, min(60, off))
            )
        else:
            res = pm.method3_general_system(pts, (0.0, 0.0), offset_points=off)
        if not res.success:
            if best is None:
                best = (math.inf, None, res.message)
            continue
        x = des.centre_mm[0] - res.centre[0]
        y = des.centre_mm[1] - res.centre[1]
        if edges.n >= 20:
            e, _, _ = model_residuals(
                pattern,
                np.array([x, y]) + screen_offsets(edges.uv_px, plane.shape, th, scale),
                des.line_width_px * pitch,
            )
            cost = float(robust_cost(e, 0.01))
        else:
            cost = 0.0
        if best is None or cost < best[0]:
            best = (cost, (x, y, th), "")
    if best is None or best[1] is None:
        return no_fix(f"paper method failed: {best[2] if best else 'no candidate'}", method=method)
    x, y, th = best[1]
    diag = Diagnostics(
        edge_points=int(len(samples)),
        lattice_contrast=lat.contrast,
        lattice_snr=lat.snr,
        timings_ms=(("total", 1e3 * (time.perf_counter() - t0)),),
    )
    cov = np.diag([np.nan, np.nan, lat.cov_kappa_phi[1, 1], (pitch / (2 * math.pi)) ** 2 * lat.cov_kappa_phi[0, 0]])
    return Fix(
        "ok", "", float(x), float(y), float(th), float(scale), cov, method=method, source="paper", diagnostics=diag
    )
