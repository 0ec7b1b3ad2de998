"""The coarse absolute fix: a robust fit of the whole pattern model to the edge points.

Model.  An edge point seen at camera pixel u lies at the screen point
S = (x, y) + s R(theta) (u - c), and S must lie on one of the pattern's drawn edges:

* a line edge: ``|d(S)|`` = w/2, with d the signed distance to the nearest arm of the zone S
  falls in (:func:`spiralpos.raster.line_distance_mm`) and w the (effective) line width;
* the central marker's rim: ``|S - centre|`` = R_marker + (w - w_nominal)/2;
* the screen's border (beyond it the bezel is dark).

Each point's residual is its distance to the nearest of these; the fit minimises a
robust (Cauchy) sum of them by Gauss-Newton with analytic derivatives (the gradient of d
is the arm's unit normal).  The unknowns are (x, y, w) when the lattice gives theta and s,
(x, y, theta, w) in the spiral-only fallback (s from the camera).

Initialisation, with no prior.  The normal of a log-spiral arm makes the constant angle
atan(b) with the radius, so every edge point's normal, turned by atan(b), points along
the ray to the spiral centre (in camera coordinates too: the pose is a rotation).  The
rays' least-squares intersection gives the spiral centre in camera pixels, precisely in
the tangential direction; along the ray (where a far view's rays are nearly parallel)
the pattern repeats up to a scale factor from arm to arm (self-similarity), so a 1-D
search along the ray, scoring every candidate with the full model at the known scale,
picks the arm; the known scale (lattice or camera) is what breaks the self-similarity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..geometry import wrap_angle_rad
from ..raster import line_distance_mm
from .kernels import spiral as kernels
from .kernels.order_stats import median

__all__ = [
    "SpiralFit",
    "model_residuals",
    "model_residuals_numpy",
    "ray_centre_px",
    "find_centre_px",
    "refine",
    "fit_spiral",
    "robust_cost",
    "screen_offsets",
]


@dataclass(frozen=True)
class SpiralFit:
    """Result of the coarse fit.

    Attributes
    ----------
    success : bool
    message : str
    x_mm, y_mm, theta_rad, scale_mm_per_px : float
        The fitted pose (theta and scale as given when they were held fixed).
    cov : ndarray (k, k)
        Covariance of the free parameters (x, y[, theta]) from the fit, mm and rad.
    line_width_mm : float
        Fitted effective line width.
    rms_um : float
        Robust RMS of the inlier residuals, micrometres.
    inliers : int
        Points with residual below 3 robust sigma.
    n_points : int
        Points used.
    arms_seen : int
        Distinct (zone, arm) pairs the inliers lie on.
    ambiguity : float
        Cost of the best rival candidate over the cost of the chosen one (>= 1; large is
        unambiguous).
    free : tuple of str
        Names of the free pose parameters.
    """

    success: bool
    message: str
    x_mm: float
    y_mm: float
    theta_rad: float
    scale_mm_per_px: float
    cov: np.ndarray
    line_width_mm: float
    rms_um: float
    inliers: int
    n_points: int
    arms_seen: int
    ambiguity: float
    free: tuple[str, ...]


def _failed(message, theta=math.nan, scale=math.nan, n=0) -> SpiralFit:
    return SpiralFit(
        success=False,
        message=message,
        x_mm=math.nan,
        y_mm=math.nan,
        theta_rad=theta,
        scale_mm_per_px=scale,
        cov=np.full((2, 2), np.nan),
        line_width_mm=math.nan,
        rms_um=math.nan,
        inliers=0,
        n_points=n,
        arms_seen=0,
        ambiguity=0.0,
        free=(),
    )


def model_residuals(pattern, s_mm: np.ndarray, width_mm: float, *, gradient: bool = True):
    """Distance of screen points to the nearest drawn edge, and its gradient in S.

    The compiled loop of :mod:`.kernels` (the same branches as
    :func:`model_residuals_numpy`, one pass and no temporaries).

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    s_mm : ndarray (..., 2)
        Screen points, mm.
    width_mm : float
        Effective line width, mm.
    gradient : bool
        False: residuals and kinds only (``grad`` is None), for the grid searches.

    Returns
    -------
    e_mm : ndarray (...)
        Signed residual, mm (positive outside the ink).
    grad : ndarray (..., 2) or None
        d e / d S, relative.
    kind : ndarray (...) int
        0 line edge, 1 marker rim, 2 screen border.
    """
    s_mm = np.asarray(s_mm, dtype=np.float64)
    shp = s_mm.shape[:-1]
    flat = s_mm.reshape(-1, 2)
    e, gx, gy, kind = kernels.residuals(
        np.ascontiguousarray(flat[:, 0]), np.ascontiguousarray(flat[:, 1]), *kernels.model_params(pattern, width_mm)
    )
    if not gradient:
        return e.reshape(shp), None, kind.reshape(shp)
    return e.reshape(shp), np.stack([gx, gy], axis=-1).reshape(shp + (2,)), kind.reshape(shp)


def model_residuals_numpy(pattern, s_mm: np.ndarray, width_mm: float, *, gradient: bool = True):
    """Distance of screen points to the nearest drawn edge, and its gradient in S (NumPy
    reference of :func:`model_residuals`).

    Parameters
    ----------
    pattern : Pattern
    s_mm : ndarray (..., 2)
        Screen points.
    width_mm : float
        Effective line width.
    gradient : bool
        False: residuals and kinds only (``grad`` is None), for the grid searches.

    Returns
    -------
    e_mm : ndarray (...)
        Signed residual (positive outside the ink).
    grad : ndarray (..., 2)
        d e / d S.
    kind : ndarray (...) int
        0 line edge, 1 marker rim, 2 screen border.
    """
    # component arrays and nested np.where instead of stacked candidates: this runs ~20
    # times per cold fix on up to 30,000 points, and the stacks / argmin / choose of a
    # straightforward version cost more than the geometry itself (same results, ties too)
    des = pattern.design
    scr = pattern.screen
    x, y = s_mm[..., 0], s_mm[..., 1]
    d, nx, ny, r = line_distance_mm(pattern, x, y)
    half = 0.5 * width_mm
    sd = np.where(d >= 0, 1.0, -1.0)
    e_line = np.abs(d) - half
    rm = des.marker_radius_mm + 0.5 * (width_mm - des.line_width_px * scr.pitch_mm)
    cx, cy = des.centre_mm
    with np.errstate(invalid="ignore", divide="ignore"):
        gm_x, gm_y = (x - cx) / r, (y - cy) / r
    e_mark = r - rm
    if des.marker_radius_mm <= 0:
        e_mark = np.full_like(e_mark, np.inf)
    # inside the marker there are no arms; off the screen neither arms nor marker
    off = ~scr.contains_mm(x, y)
    e_line = np.where((r < des.marker_radius_mm) | off, np.inf, e_line)
    e_mark = np.where(off, np.inf, e_mark)
    # border: distance to the nearest of the four edges (positive towards the screen),
    # the first of x, W - x, y, H - y on a tie
    wmm, hmm = scr.width_mm, scr.height_mm
    x_near = np.abs(x) <= np.abs(wmm - x)
    ex = np.where(x_near, x, wmm - x)
    y_near = np.abs(y) <= np.abs(hmm - y)
    ey = np.where(y_near, y, hmm - y)
    b_x = np.abs(ex) <= np.abs(ey)
    e_b = np.where(b_x, ex, ey)
    with np.errstate(invalid="ignore"):
        al = np.abs(e_line)
        am = np.abs(e_mark)
        ab = np.abs(e_b)
    al = np.where(np.isnan(al), np.inf, al)
    am = np.where(np.isnan(am), np.inf, am)
    ab = np.where(np.isnan(ab), np.inf, ab)
    with np.errstate(invalid="ignore"):
        kind = np.where(al <= am, np.where(al <= ab, 0, 2), np.where(am <= ab, 1, 2))
    k0, k1 = kind == 0, kind == 1
    e = np.where(k0, e_line, np.where(k1, e_mark, e_b))
    if not gradient:
        return np.nan_to_num(e, nan=1e3, posinf=1e3), None, kind
    gb_x = np.where(b_x, np.where(x_near, 1.0, -1.0), 0.0)
    gb_y = np.where(b_x, 0.0, np.where(y_near, 1.0, -1.0))
    gx = np.where(k0, sd * nx, np.where(k1, gm_x, gb_x))
    gy = np.where(k0, sd * ny, np.where(k1, gm_y, gb_y))
    g = np.stack([gx, gy], axis=-1)
    return np.nan_to_num(e, nan=1e3, posinf=1e3), np.nan_to_num(g), kind


def ray_centre_px(uv_px: np.ndarray, normal: np.ndarray, weight: np.ndarray, b: float, iterations: int = 4):
    """Least-squares intersection of the rays through the points towards the spiral centre.

    Parameters
    ----------
    uv_px : ndarray (n, 2)
        The edge points, camera px.
    normal : ndarray (n, 2)
        The unit image gradient at each.
    weight : ndarray (n,)
        Their weights (the gradient's strength, DN per px).
    b : float
        The log spiral's growth rate (r = a e^(b phi)), relative.
    iterations : int
        Reweighting iterations.

    Returns
    -------
    (ndarray (2,), ndarray (2, 2)) or None
        The centre, camera px, and its covariance, px^2 (the normal matrix's inverse
        times the residual variance: tangential well-determined, radial poorly); None
        where the rays do not intersect.
    """
    ang = math.atan(b) + math.pi / 2.0
    # the reweighting loop compiled (kernels.ray_irls: the NumPy version's steps, same to
    # ~1e-12 px; its per-iteration temporaries, median and solve cost ~2 ms a cold fix)
    cen, a, swr, sw, ok = kernels.ray_irls(
        np.ascontiguousarray(uv_px, dtype=np.float64),
        np.ascontiguousarray(normal, dtype=np.float64),
        np.ascontiguousarray(weight, dtype=np.float64),
        math.cos(ang),
        math.sin(ang),
        int(iterations),
    )
    if not ok:
        return None
    var = float(swr / max(sw, 1e-12))
    cov = np.linalg.pinv(a) * var * max(sw, 1.0) / max(len(weight) / 8.0, 1.0)
    return cen, cov


def screen_offsets(uv_px, shape_hw, theta, scale):
    """Camera points as screen offsets from the frame centre's screen point.

    Parameters
    ----------
    uv_px : ndarray (n, 2)
        The points, camera px.
    shape_hw : (int, int)
        The frame's (H, W), px.
    theta : float
        The camera's rotation, rad.
    scale : float
        The camera's scale, mm per px.

    Returns
    -------
    ndarray (n, 2)
        The offsets along the screen's axes, mm.
    """
    h, w = shape_hw
    du = uv_px[:, 0] - w / 2.0
    dv = uv_px[:, 1] - h / 2.0
    c, s = math.cos(theta), math.sin(theta)
    return np.stack([scale * (c * du - s * dv), scale * (s * du + c * dv)], axis=1)


def robust_cost(e_mm, tau_mm):
    """The truncated quadratic cost of residuals: sum of min((e / tau)^2, 1) over the last axis.

    Parameters
    ----------
    e_mm : ndarray (..., n)
        Residuals, mm.
    tau_mm : float
        Where the cost stops growing, mm.

    Returns
    -------
    ndarray (...)
        The cost, relative (at most n).
    """
    q = (e_mm / tau_mm) ** 2
    return np.sum(np.minimum(q, 1.0), axis=-1)


def refine(
    pattern,
    uv_px,
    shape_hw,
    x0,
    y0,
    theta,
    scale,
    width_mm,
    *,
    fit_theta=False,
    iterations: int = 8,
    tau_um: float | None = None,
    stats: bool = True,
):
    """Robust Gauss-Newton of (x, y[, theta], w).

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    uv_px : ndarray (n, 2)
        The edge points, camera px.
    shape_hw : (int, int)
        The frame's (H, W), px.
    x0, y0 : float
        The start position of the frame centre on the screen, mm.
    theta : float
        The start rotation, rad.
    scale : float
        The camera's scale, mm per px (held).
    width_mm : float
        The start effective line width, mm.
    fit_theta : bool
        Fit the rotation too (else held).
    iterations : int
        At most this many Gauss-Newton steps.
    tau_um : float, optional
        The Cauchy weights' scale, um; None: from the residuals' spread.
    stats : bool
        False: the fitted (x, y, theta, w) only; the residual statistics (RMS, inliers,
        covariance, arms seen) are left NaN / 0.  For the starts of the robust
        initialisation, which are compared by :func:`_final_cost` alone: their statistics
        (a third of the spiral fit's time) were computed and thrown away.

    Returns
    -------
    SpiralFit
        The fit (``success`` False when singular or diverged).
    """
    h, w = shape_hw
    du = np.ascontiguousarray(uv_px[:, 0] - w / 2.0)
    dv = np.ascontiguousarray(uv_px[:, 1] - h / 2.0)
    p = np.array([x0, y0, theta, width_mm], float)
    pose_free = [0, 1] + ([2] if fit_theta else [])
    tau = None if tau_um is None else tau_um * 1e-3
    # the Gauss-Newton loop, compiled (kernels.gauss_newton: residuals, Cauchy weights,
    # normal equations and the 2-4 unknowns' solve without NumPy's per-call overhead)
    des = pattern.design
    prm = kernels.model_params(pattern, width_mm)
    code = kernels.gauss_newton(
        du,
        dv,
        p,
        float(scale),
        float(width_mm),
        des.line_width_px * pattern.screen.pitch_mm,
        bool(fit_theta),
        int(iterations),
        -1.0 if tau is None else float(tau),
        *prm[:8],
        prm[10],
        prm[11],
    )
    if code == kernels.GN_SINGULAR:
        return _failed("spiral fit singular", theta, scale, len(du))
    if code == kernels.GN_DIVERGED:
        return _failed("spiral fit diverged", theta, scale, len(du))
    if not stats:
        return SpiralFit(
            success=True,
            message="",
            x_mm=float(p[0]),
            y_mm=float(p[1]),
            theta_rad=float(p[2]),
            scale_mm_per_px=float(scale),
            cov=np.full((2, 2), np.nan),
            line_width_mm=float(p[3]),
            rms_um=math.nan,
            inliers=0,
            n_points=int(len(du)),
            arms_seen=0,
            ambiguity=math.inf,
            free=(),
        )
    free = pose_free + [3]
    # final statistics at the solution
    e, gx, gy, kind, ox, oy = kernels.pose_residuals(
        du, dv, p[0], p[1], math.cos(p[2]), math.sin(p[2]), scale, *kernels.model_params(pattern, p[3])
    )
    g = np.stack([gx, gy], axis=1)
    pts = np.stack([p[0] + ox, p[1] + oy], axis=1)
    mad = 1.4826 * median(np.abs(e - median(e)))
    sig = max(mad, 1e-5)
    inl = np.abs(e) < INLIER_SIGMAS * sig + 1e-4
    jac = np.zeros((len(e), 4))
    jac[:, 0], jac[:, 1] = g[:, 0], g[:, 1]
    jac[:, 2] = g[:, 0] * (-oy) + g[:, 1] * ox
    jac[:, 3] = np.where(kind == 2, 0.0, -0.5)
    jf = jac[inl][:, free]
    rms = float(np.sqrt(np.mean(e[inl] ** 2))) if inl.any() else math.inf
    try:
        # edge points along a line are correlated (neighbouring decimated pixels see the
        # same blurred edge): count one independent point per line width of edge
        cov_full = np.linalg.inv(jf.T @ jf) * rms**2 * 4.0
    except np.linalg.LinAlgError:
        cov_full = np.full((len(free), len(free)), np.inf)
    pose_free = [i for i in free if i != 3]
    sel = [free.index(i) for i in pose_free]
    cov = cov_full[np.ix_(sel, sel)]
    # distinct arms among inliers on lines (a thinned set is enough to count them)
    on_line = np.flatnonzero(inl & (kind == 0))
    arms = _count_arms(pattern, pts[on_line[:: max(1, len(on_line) // 400)]])
    names = ("x_mm", "y_mm", "theta_rad")
    return SpiralFit(
        success=True,
        message="",
        x_mm=float(p[0]),
        y_mm=float(p[1]),
        theta_rad=float(p[2]),
        scale_mm_per_px=float(scale),
        cov=cov,
        line_width_mm=float(p[3]),
        rms_um=rms * 1e3,
        inliers=int(inl.sum()),
        n_points=int(len(e)),
        arms_seen=arms,
        ambiguity=math.inf,
        free=tuple(names[i] for i in pose_free),
    )


def _count_arms(pattern, pts):
    if pts.shape[0] == 0:
        return 0
    des = pattern.design
    cx, cy = des.centre_mm
    r = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
    zone = des.zone_index(r)
    n = 0
    for z in np.unique(zone):
        sp = des.spiral(int(z))
        a = sp.assign(pts[zone == z])
        # winding index too: arms of one zone seen at different windings are distinct lines;
        # (arm, winding) as one integer key (a 1-D unique: np.unique(axis=0) sorts rows
        # as opaque records, ~1 ms here)
        wind = np.floor((a.t + sp.phase_rad) / (2 * math.pi) + 0.5).astype(np.int64)
        key = (wind - wind.min()) * sp.arms + a.arm.astype(np.int64)
        n += int(np.unique(key).shape[0])
    return n


def _coherence(q_px, wts, centres_px, scale, a_mm, b, n_arms, r_min_mm, dtype=np.float64):
    """``|weighted mean of exp(i N psi)|`` for each candidate centre (rows of centres_px).

    psi = phi - ln(r / a) / b is constant along every arm (log-polar straight line); with
    N the common multiple of the zones' arm counts every arm of every zone gives the same
    N psi modulo 2 pi.  Returns (coherence, mean phasor) per candidate.

    ``dtype=np.float32`` for the wide scan (hundreds of candidates; numpy's float32
    transcendentals are several times faster, and N psi of at most ~10^3 rad keeps
    ~1e-4 rad, far inside the peak's width); the finer steps use float64, in the compiled
    loop of :func:`.kernels.coherence` (NumPy's float32 SIMD still beats it for the wide
    scan).
    """
    if dtype == np.float64:
        # the compiled loop (the same sums to ~1e-14; no candidates x points temporaries)
        mag, zr, zi = kernels.coherence(
            np.ascontiguousarray(q_px, dtype=np.float64),
            np.ascontiguousarray(wts, dtype=np.float64),
            np.ascontiguousarray(centres_px, dtype=np.float64),
            float(scale),
            float(a_mm),
            float(b),
            float(n_arms),
            float(r_min_mm),
        )
        return mag, zr + 1j * zi
    # u and v apart: NumPy's loops over a last axis of length 2 cost more than the arithmetic
    du = (q_px[None, :, 0] - centres_px[:, None, 0]).astype(dtype, copy=False)
    dv = (q_px[None, :, 1] - centres_px[:, None, 1]).astype(dtype, copy=False)
    rr = np.hypot(du, dv) * dtype(scale)
    ph = np.arctan2(dv, du)
    with np.errstate(divide="ignore", invalid="ignore"):
        psi = ph - np.log(rr / dtype(a_mm)) / dtype(b)
    ww = np.where(rr > r_min_mm, wts[None, :].astype(dtype), dtype(0.0))
    arg = dtype(n_arms) * np.nan_to_num(psi)
    sw = np.maximum(ww.sum(axis=1, dtype=np.float64), 1e-12)
    z = (
        np.sum(ww * np.cos(arg), axis=1, dtype=np.float64) + 1j * np.sum(ww * np.sin(arg), axis=1, dtype=np.float64)
    ) / sw
    return np.abs(z), z


# Fewer edge points than this fit nothing (3-4 pose parameters and the line width from a
# handful of crossings is a guess, and the mask and symmetry checks need points too).
MIN_EDGE_POINTS = 20
# Below this log-polar coherence of the edge directions no spiral is in view (a view of
# the bezel, of text, of a blank screen); a weak one (WEAK_COHERENCE) is still tried.
NO_SPIRAL_COHERENCE = 0.3
# The branch fits run on this many edge points, the final fit of a cold fix on this many:
# the grid search needs the spread, not the count; the fit's sigma falls as 1 / sqrt(n)
# and its time grows with n.
BRANCH_POINTS, FINAL_POINTS = 500, 1500
# Two fits are rivals (another arm, another 90-degree branch) when this far apart, mm and
# rad; closer, they are one solution reached from two starts.
RIVAL_MM, RIVAL_RAD = 0.05, 0.01
# An edge point is an inlier of the fit within this many robust sigmas (MAD) of it.
INLIER_SIGMAS = 3.0


# below this log-polar coherence the best centre is not trusted alone: the rays'
# intersection itself, polished, becomes a second set of starts for the model fit (a good
# view's coherence is 0.8-1)
WEAK_COHERENCE = 0.5


def find_centre_px(pattern, edges, scale, *, n_probe: int = 100, with_rays: bool = False):
    """The spiral centre in camera pixels from the edge points, with no prior.

    Direction: the rays' intersection (:func:`ray_centre_px`), good to a few mrad.
    Distance: maximise the log-polar coherence along that direction (coarse 0.25 mm steps
    over the whole screen, then finer), then a small 2-D polish.  Returns
    (centre_px, coherence, phasor) or None; ``with_rays``: a fourth item, the rays'
    intersection polished the same way, where the best centre's coherence is below
    ``WEAK_COHERENCE`` and the two are more than 0.5 mm apart (else None).  Why: the
    coherence takes every zone's arms alike, and a view of the single-arm zone that also
    sees the 5-arm one (the paper rig 3 mm from the centre, the marker cut by the frame's
    edge) had 0.26 at the true centre, which the rays found, and 0.33 at a side peak 13 mm
    away: no fix in 5 of 8 noise draws.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    edges : EdgePoints
        The front end's edge points, camera px.
    scale : float
        The camera's scale, mm per px.
    n_probe : int
        The number of edge points the coherence is computed on.
    with_rays : bool
        Add the rays' own polished centre as a fourth item.

    Returns
    -------
    tuple or None
        (centre_px (2,), coherence (relative, 0 .. 1), phasor), with ``with_rays`` and a
        fourth item, the rays' centre polished the same way or None; None without enough
        line points or when the rays do not intersect.
    """
    des = pattern.design
    n_lcm = _arm_lcm(des)
    wpx = des.line_width_px * pattern.screen.pitch_mm / scale
    is_line = ~edges.wide
    if is_line.sum() < MIN_EDGE_POINTS:
        return None
    li = np.flatnonzero(is_line)  # take(): several times faster than boolean row indexing
    uvl, nrl, stl = (a.take(li, axis=0) for a in (edges.uv_px, edges.normal, edges.strength))
    q = uvl - 0.5 * wpx * nrl  # centre-line points: half a width into the ink
    idx = np.linspace(0, len(q) - 1, min(n_probe, len(q))).astype(int)
    qq, ww = q[idx], stl[idx]
    rc = ray_centre_px(uvl, nrl, stl, des.b)
    if rc is None:
        return None
    cen_rays, _ = rc
    ref = np.mean(uvl, axis=0)
    vec = cen_rays - ref
    dist = float(np.hypot(*vec))
    rmin = des.marker_radius_mm + des.line_width_px * pattern.screen.pitch_mm
    diag_mm = math.hypot(pattern.screen.width_mm, pattern.screen.height_mm)
    cands = [cen_rays]
    if dist > 1e-6:
        e = vec / dist
        # distances in 2 % steps (the coherence peak is about 2 % of the distance wide),
        # then the three highest local maxima in 0.2 % steps: a peak sampled off its top
        # must not lose to a side lobe
        dd = 0.25 * np.exp(np.arange(0.0, math.log((diag_mm + 8.0) / 0.25), 0.02)) / scale
        nd = len(dd)
        line = np.concatenate([ref[None, :] + dd[:, None] * e, ref[None, :] - dd[:, None] * e])
        # every other probe point: the scan only has to rank the peaks, which the finer
        # steps below then take with all of them (half the scan's ~60,000 evaluations)
        coh, _ = _coherence(qq[::2], ww[::2], line, scale, des.a_mm, des.b, n_lcm, rmin, dtype=np.float32)
        c2 = coh.reshape(2, nd)
        pad = np.pad(c2, ((0, 0), (1, 1)), constant_values=-1.0)
        peaks = np.flatnonzero(((pad[:, 1:-1] >= pad[:, :-2]) & (pad[:, 1:-1] >= pad[:, 2:])).ravel())
        for j in peaks[np.argsort(coh[peaks])[::-1][:3]]:
            sgn = 1.0 if j < nd else -1.0
            fine = dd[j % nd] * (1.0 + np.arange(-0.02, 0.02001, 0.002))
            line2 = ref[None, :] + sgn * fine[:, None] * e
            coh2, _ = _coherence(qq, ww, line2, scale, des.a_mm, des.b, n_lcm, rmin)
            cands.append(line2[int(np.argmax(coh2))])
    cands = np.array(cands)
    coh, _ = _coherence(qq, ww, cands, scale, des.a_mm, des.b, n_lcm, rmin)
    found = _polish_centre(cands[int(np.argmax(coh))], qq, ww, scale, des, n_lcm, rmin)
    if not with_rays:
        return found
    rays = None
    if found[1] < WEAK_COHERENCE and float(np.hypot(*(found[0] - cen_rays))) * scale > 0.5:
        rays = _polish_centre(cen_rays, qq, ww, scale, des, n_lcm, rmin)
    return found + (rays,)


def _polish_centre(best, qq, ww, scale, des, n_lcm, rmin):
    """A centre candidate polished in 2-D (the tangential direction too): (centre, coherence,
    phasor)."""
    for step_mm in (0.08, 0.02):
        g = np.arange(-3, 4) * step_mm / scale
        gx, gy = np.meshgrid(g, g)
        grid = best[None, :] + np.stack([gx.ravel(), gy.ravel()], axis=1)
        coh, _ = _coherence(qq, ww, grid, scale, des.a_mm, des.b, n_lcm, rmin)
        best = grid[int(np.argmax(coh))]
    coh, z = _coherence(qq, ww, best[None, :], scale, des.a_mm, des.b, n_lcm, rmin)
    return best, float(coh[0]), complex(z[0])


def _polish_start(
    pattern,
    uv,
    shape_hw,
    x0,
    y0,
    theta,
    scale,
    width_mm,
    n_probe: int = 90,
    fine: bool = False,
    wide: bool = False,
    bound: float = math.inf,
):
    """Grid search around a start: the ray direction (to the spiral centre) is known to a
    few mrad, i.e. a few tenths of a mm across the ray at tens of mm, too far for
    Gauss-Newton to pull in; along the ray the coherence search is good to ~0.05 mm.

    Returns (x, y, cost per point); ``(x0, y0, inf)`` when no candidate costs less than
    ``bound`` (per point)."""
    des = pattern.design
    idx = np.linspace(0, len(uv) - 1, min(n_probe, len(uv))).astype(int)
    dlt = screen_offsets(uv[idx], shape_hw, theta, scale)
    rv = np.array([x0 - des.centre_mm[0], y0 - des.centre_mm[1]])
    rr = float(np.hypot(*rv))
    er = rv / rr if rr > 1e-9 else np.array([1.0, 0.0])
    et = np.array([-er[1], er[0]])
    if fine:  # around a polished start: a quarter of the first grid's range
        half_t, half_r = 0.1, 0.04
    elif wide:  # second attempt, when the first did not pass the integrity checks
        half_t, half_r = min(1.2, 0.04 * rr + 0.2), 0.5
    else:
        half_t, half_r = min(0.6, 0.02 * rr + 0.1), 0.16
    st_t, st_r = 0.3 * width_mm, 0.25 * width_mm
    at = st_t * np.arange(-int(half_t / st_t), int(half_t / st_t) + 1)  # symmetric: 0 included
    ar = st_r * np.arange(-int(half_r / st_r), int(half_r / st_r) + 1)
    cand = np.array([x0, y0])[None, None, :] + ar[:, None, None] * er + at[None, :, None] * et
    cand = cand.reshape(-1, 2)
    # argmin of robust_cost(model_residuals(cand + dlt), 0.25 w) over the candidates, in
    # one compiled loop that drops a candidate once its partial cost exceeds the best
    # the candidates nearest the start first (the argmin does not depend on the order,
    # only how soon the others can stop)
    ii, jj = np.meshgrid(np.arange(len(ar)) - len(ar) // 2, np.arange(len(at)) - len(at) // 2, indexing="ij")
    order = np.argsort((ii * st_r) ** 2 + (jj * st_t) ** 2, axis=None, kind="stable")
    j, cost = kernels.grid_best_below(
        np.ascontiguousarray(cand),
        np.ascontiguousarray(dlt),
        0.25 * width_mm,
        order.astype(np.int64),
        float(bound) * len(idx),
        *kernels.model_params(pattern, width_mm),
    )
    if j < 0:
        return float(x0), float(y0), math.inf
    return float(cand[j, 0]), float(cand[j, 1]), float(cost) / len(idx)


def _arm_lcm(des) -> int:
    n = 1
    for z in des.zones:
        n = n * z.arms // math.gcd(n, z.arms)
    return n


# The bound on a branch's grid in the robust initialisation: (factor, floor) on the per-point
# cost, max(factor x the best branch so far, floor).  A branch above it would need its
# cost to fall by more than half in the fine polish (the same grid step over a smaller
# range, on twice the points) to pass the filter max(3 x best, 0.05) that follows; on
# 1000 cached poses the starts that reach Gauss-Newton were the same as without it.
# None: no bound.
BRANCH_BOUND = (6.0, 0.3)


def fit_spiral(
    pattern, edges, shape_hw, *, thetas, scale, fit_theta=False, prior_xy=None, max_refine: int = 4, wide: bool = False
):
    """Coarse fix from edge points.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    edges : EdgePoints
        The front end's edge points, camera px.
    shape_hw : (int, int)
        The frame's (H, W), px.
    thetas : sequence of float
        Admissible camera rotations (the lattice's theta + k 90 degrees), or None for any
        rotation (the spiral-only fallback).
    scale : float
        Camera scale, mm per px (from the lattice, or the camera's nominal value).
    fit_theta : bool
        Fit the rotation too (else held at each admissible one).
    prior_xy : (float, float), optional
        Start position (tracking), mm: skips the search.
    max_refine : int
        Not used.
    wide : bool
        Search three times wider around each start (a second attempt).

    Returns
    -------
    SpiralFit
        The best fit (``success`` False, with the reason, when none is found).
    """
    if edges.n < MIN_EDGE_POINTS:
        return _failed(f"too few edge points ({edges.n})", n=edges.n)
    des = pattern.design
    width = des.line_width_px * pattern.screen.pitch_mm
    uv = edges.uv_px
    h, w = shape_hw
    starts = []
    if prior_xy is not None:
        starts = [(prior_xy[0], prior_xy[1], th) for th in thetas]
    else:
        found = find_centre_px(pattern, edges, scale, with_rays=True)
        if found is None:
            return _failed("spiral rays do not intersect", n=edges.n)
        cen, coh, z, rays = found
        if coh < NO_SPIRAL_COHERENCE:
            return _failed(f"no spiral in view (log-polar coherence {coh:.2f})", n=edges.n)
        n_lcm = _arm_lcm(des)
        period = 2 * math.pi / n_lcm
        c_run = math.inf
        for cen, z in [(cen, z)] + ([] if rays is None else [(rays[0], rays[2])]):  # noqa: B020 - the last one tried stays
            # the arm condition phi_screen - ln(r/a)/b - phase = 0 mod 2 pi / N, with
            # phi_screen = phi_camera + theta, fixes theta modulo 2 pi / N
            th_n = -np.angle(z) / n_lcm + des.phase_rad
            if thetas is None:
                cand_th = [th_n + k * period for k in range(n_lcm)]
            else:
                cand_th = sorted(thetas, key=lambda t: abs(((t - th_n + period / 2) % period) - period / 2))
            dc = cen - np.array([w / 2.0, h / 2.0])
            for th in cand_th:
                c, s = math.cos(th), math.sin(th)
                x0 = des.centre_mm[0] - scale * (c * dc[0] - s * dc[1])
                y0 = des.centre_mm[1] - scale * (s * dc[0] + c * dc[1])
                # branches in order of their closeness to the coherence's theta (the best
                # one first, nearly always): a branch far worse than the best so far is
                # dropped by the cost filter below, so its grid need not finish (BRANCH_BOUND)
                bnd = max(BRANCH_BOUND[0] * c_run, BRANCH_BOUND[1]) if BRANCH_BOUND else math.inf
                x0, y0, pc = _polish_start(
                    pattern, uv, shape_hw, x0, y0, th, scale, width, n_probe=80, wide=wide, bound=bnd
                )
                c_run = min(c_run, pc)
                starts.append((x0, y0, th, pc))
        # the two best branches again with more points (the cost decides among them)
        starts.sort(key=lambda t: t[3])
        for i in range(min(2, len(starts))):
            x0, y0, th, pc = starts[i]
            if not math.isfinite(pc):
                continue  # above the branch bound: dropped below whatever the fine cost
            x0, y0, pc = _polish_start(pattern, uv, shape_hw, x0, y0, th, scale, width, n_probe=160, fine=True)
            starts[i] = (x0, y0, th, pc)
        # every branch whose grid cost is not hopeless goes on to Gauss-Newton: the 15-arm
        # zone is nearly symmetric under the lattice's 90 degrees (90 = 4 x 24 - 6 degrees,
        # i.e. a 0.5 % scale change about the centre), which only the full fit tells apart
        starts.sort(key=lambda t: t[3])
        starts = [st[:3] for st in starts if st[3] < max(3.0 * starts[0][3], 0.05)]
    best, best_cost, rival = None, math.inf, math.inf
    n_sub = min(edges.n, BRANCH_POINTS)
    sub = np.linspace(0, edges.n - 1, n_sub).astype(int)
    scored = []
    for x0, y0, th in starts:
        # tracking returns this fit itself: its statistics are needed only then
        f = refine(
            pattern,
            uv[sub],
            shape_hw,
            x0,
            y0,
            th,
            scale,
            width,
            fit_theta=fit_theta,
            iterations=6,
            stats=prior_xy is not None,
        )
        if f.success and math.isfinite(f.x_mm) and math.isfinite(f.y_mm):
            cst = _final_cost(pattern, uv[sub], shape_hw, f)
            if math.isfinite(cst):
                scored.append((cst, f))
    if not scored:
        return _failed("spiral fit did not converge", n=edges.n)
    scored.sort(key=lambda t: t[0])
    best_cost, f0 = scored[0]
    # a rival is a different solution (another arm, another 90-degree branch), not the
    # same one reached from another start
    rival = next(
        (
            c
            for c, f in scored[1:]
            if math.hypot(f.x_mm - f0.x_mm, f.y_mm - f0.y_mm) > RIVAL_MM
            or abs(float(wrap_angle_rad(f.theta_rad - f0.theta_rad))) > RIVAL_RAD
        ),
        math.inf,
    )
    if prior_xy is not None:
        best = f0  # tracking: the fit from the prior on the thinned points is the answer
    else:
        final = np.linspace(0, edges.n - 1, min(edges.n, FINAL_POINTS)).astype(int)
        best = refine(
            pattern,
            uv[final],
            shape_hw,
            f0.x_mm,
            f0.y_mm,
            f0.theta_rad,
            scale,
            f0.line_width_mm,
            fit_theta=fit_theta,
            iterations=4,
        )
    if not best.success:
        return best
    # the chosen solution's cost after the final fit (a start may need the full point set
    # to converge), on the same points as the rivals'
    best_cost = min(best_cost, _final_cost(pattern, uv[sub], shape_hw, best))
    amb = rival / max(best_cost, 1e-12)
    return replace(best, ambiguity=float(amb))


def _final_cost(pattern, uv, shape_hw, f: SpiralFit):
    h, w = shape_hw
    dlt = screen_offsets(uv, shape_hw, f.theta_rad, f.scale_mm_per_px)
    cost = kernels.grid_costs(
        np.array([[f.x_mm, f.y_mm]]), np.ascontiguousarray(dlt), 0.01, *kernels.model_params(pattern, f.line_width_mm)
    )
    return float(cost[0] / len(dlt))
