"""Compiled inner loops of the locator (numba, cached on disk).

The spiral fit evaluates the pattern model (distance of a screen point to the nearest
drawn edge) tens of thousands of times per cold fix, on small arrays: NumPy spends most
of that time in temporaries and dispatch, not in the geometry.  These loops compute the
same quantities point by point, with the same branches as the NumPy code they replace
(:func:`spiralpos.locator.spiral_fit.model_residuals_numpy`, kept as the reference the
tests compare against), so the results agree to rounding (~1e-15 relative: the angle
about the spiral's centre comes from a polynomial of its own, :func:`_atan2`, within
1e-15 rad of libm's, which cost a third of each model residual).

``cache=True``: the machine code is written next to this file's bytecode on first use,
so only the very first call on a machine pays the compile time (a few seconds).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numba import njit

__all__ = [
    "GN_DONE",
    "GN_SINGULAR",
    "GN_DIVERGED",
    "fft_ring",
    "model_params",
    "residuals",
    "grid_costs",
    "grid_best",
    "grid_best_below",
    "coherence",
    "pose_residuals",
    "gn_system",
    "gauss_newton",
    "crossings",
    "ray_irls",
    "sparse_open",
    "label_areas",
    "values_beyond",
    "second_difference_4",
    "block_mean",
]


@functools.lru_cache(maxsize=16)
def fft_ring(n: int, pmin_px: float, pmax_px: float) -> np.ndarray:
    """The (n, n) FFT bins with periods in [pmin, pmax] px and f_u >= 0 (read-only)."""
    f = np.fft.fftfreq(n)  # cycles per pixel
    fy, fx = np.meshgrid(f, f, indexing="ij")
    fr = np.hypot(fx, fy)
    ring = (fr >= 1.0 / pmax_px) & (fr <= 1.0 / pmin_px) & (fx >= -1e-12)
    ring.setflags(write=False)
    return ring


def model_params(pattern, width_mm: float) -> tuple:
    """The pattern model's constants, as plain numbers and arrays for the kernels.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    width_mm : float
        The effective line width, mm.

    Returns
    -------
    tuple
        (cx_mm, cy_mm, phase_rad, a_mm, b, zone_edges_mm (ndarray), arms (ndarray),
        marker_radius_mm, marker_rim_mm, half_width_mm, screen_width_mm,
        screen_height_mm).
    """
    des = pattern.design
    scr = pattern.screen
    cx, cy = des.centre_mm
    edges = np.array([z.r_min_mm for z in des.zones[1:]], dtype=np.float64)
    arms = np.array([z.arms for z in des.zones], dtype=np.float64)
    rm = des.marker_radius_mm + 0.5 * (width_mm - des.line_width_px * scr.pitch_mm)
    return (
        float(cx),
        float(cy),
        float(des.phase_rad),
        float(des.a_mm),
        float(des.b),
        edges,
        arms,
        float(des.marker_radius_mm),
        float(rm),
        0.5 * float(width_mm),
        float(scr.width_mm),
        float(scr.height_mm),
    )


# atan(t) = t P(t^2) for |t| <= tan(pi / 8): a Chebyshev least-squares fit of degree 9 in
# t^2, within 6e-16 of atan on that interval (libm's atan2 cost a third of a residual here)
_TAN_PI_8 = 0.41421356237309503
_A0, _A1, _A2, _A3, _A4 = (
    0.9999999999999988,
    -0.33333333333224807,
    0.19999999978948863,
    -0.14285712695980934,
    0.1111104990625678,
)
_A5, _A6, _A7, _A8, _A9 = (
    -0.09089548053103168,
    0.07673717965638983,
    -0.06507055309362883,
    0.050281578017873155,
    -0.025361268803434044,
)


@njit(cache=True, inline="always")
def _atan2(y, x):
    """atan2(y, x) to ~1e-15 rad for finite (x, y) != (0, 0) (the sign of a zero aside)."""
    ax = abs(x)
    ay = abs(y)
    t = min(ax, ay) / max(ax, ay)
    off = 0.0
    if t > _TAN_PI_8:  # atan t = pi / 4 + atan((t - 1) / (t + 1))
        t = (t - 1.0) / (t + 1.0)
        off = 0.25 * math.pi
    s = t * t
    p = _A9
    p = p * s + _A8
    p = p * s + _A7
    p = p * s + _A6
    p = p * s + _A5
    p = p * s + _A4
    p = p * s + _A3
    p = p * s + _A2
    p = p * s + _A1
    p = p * s + _A0
    a = off + t * p
    if ay > ax:
        a = 0.5 * math.pi - a
    if x < 0.0:
        a = math.pi - a
    return -a if y < 0.0 else a


@njit(cache=True, inline="always")
def _residual(x, y, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm):
    """(e, gx, gy, kind) at one screen point (mm); the branches of model_residuals_numpy."""
    inf = np.inf
    dx = x - cx
    dy = y - cy
    r = math.sqrt(dx * dx + dy * dy)  # libm's hypot is several times slower
    # zone index: number of zone starts <= r (searchsorted side="right"; NaN sorts last)
    zi = 0
    if r != r:
        zi = edges.shape[0]
    else:
        for j in range(edges.shape[0]):
            if edges[j] <= r:
                zi += 1
    period = 2.0 * math.pi / arms[zi]
    kf = math.sqrt(1.0 + b * b)
    if r > 0.0:
        rho = _atan2(dy, dx) - phase - math.log(r / a_mm) / b
        # (rho + period / 2) mod period - period / 2, by floor (cheaper than fmod; the
        # same to ~1e-15 rad)
        t = rho + period / 2.0
        res = t - period * math.floor(t / period) - period / 2.0
        d = r * b * res / kf
        er_x = dx / r
        er_y = dy / r
    else:  # log(0): NumPy's NaN chain
        d = np.nan
        er_x = np.nan
        er_y = np.nan
    nx = (-b * er_y - er_x) / kf
    ny = (b * er_x - er_y) / kf
    sd = 1.0 if d >= 0 else -1.0
    e_line = abs(d) - half
    off = not ((x >= 0) and (x < wmm) and (y >= 0) and (y < hmm))
    if r < marker_r or off:
        e_line = inf
    e_mark = r - rm
    if marker_r <= 0 or off:
        e_mark = inf
    x_near = abs(x) <= abs(wmm - x)
    ex = x if x_near else wmm - x
    y_near = abs(y) <= abs(hmm - y)
    ey = y if y_near else hmm - y
    b_x = abs(ex) <= abs(ey)
    e_b = ex if b_x else ey
    al = abs(e_line)
    am = abs(e_mark)
    ab = abs(e_b)
    if al != al:
        al = inf
    if am != am:
        am = inf
    if ab != ab:
        ab = inf
    if al <= am:
        kind = 0 if al <= ab else 2
    else:
        kind = 1 if am <= ab else 2
    if kind == 0:
        e = e_line
        gx = sd * nx
        gy = sd * ny
    elif kind == 1:
        e = e_mark
        gx = dx / r if r > 0 else np.nan
        gy = dy / r if r > 0 else np.nan
    else:
        e = e_b
        if b_x:
            gx = 1.0 if x_near else -1.0
            gy = 0.0
        else:
            gx = 0.0
            gy = 1.0 if y_near else -1.0
    # np.nan_to_num(e, nan=1e3, posinf=1e3) and np.nan_to_num(g)
    if e != e or e == inf:
        e = 1e3
    elif e == -inf:
        e = -1.7976931348623157e308
    if gx != gx:
        gx = 0.0
    if gy != gy:
        gy = 0.0
    return e, gx, gy, kind


@njit(cache=True)
def residuals(x, y, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm):
    """Residual e (mm), its gradient (gx, gy) and kind (0 line, 1 marker, 2 border) at
    the screen points (x, y) (1-D float64 arrays, mm)."""
    n = x.shape[0]
    e = np.empty(n)
    gx = np.empty(n)
    gy = np.empty(n)
    kind = np.empty(n, np.int64)
    for i in range(n):
        e[i], gx[i], gy[i], kind[i] = _residual(
            x[i], y[i], cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm
        )
    return e, gx, gy, kind


@njit(cache=True, inline="always")
def _robust_term(x, y, tau, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm):
    """min((e / tau)^2, 1) of the model residual e at screen point (x, y) mm: the grid's cost term."""
    e, _, _, _ = _residual(x, y, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm)
    q = (e / tau) ** 2
    return q if q < 1.0 else 1.0


@njit(cache=True)
def grid_costs(cand, dlt, tau, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm):
    """Robust cost sum(min((e / tau)^2, 1)) of the points ``cand[j] + dlt`` for every
    candidate position ``cand[j]`` (mm); no temporaries of size candidates x points."""
    nc = cand.shape[0]
    npt = dlt.shape[0]
    out = np.empty(nc)
    for j in range(nc):
        acc = 0.0
        for i in range(npt):
            acc += _robust_term(
                cand[j, 0] + dlt[i, 0],
                cand[j, 1] + dlt[i, 1],
                tau,
                cx,
                cy,
                phase,
                a_mm,
                b,
                edges,
                arms,
                marker_r,
                rm,
                half,
                wmm,
                hmm,
            )
        out[j] = acc
    return out


@njit(cache=True)
def coherence(q_px, wts, centres_px, scale, a_mm, b, n_arms, r_min_mm):
    """Weighted mean of exp(i N psi), psi = phi - ln(r / a) / b, for each candidate
    centre (rows of centres_px, camera px); returns (``|z|``, Re z, Im z).

    exp(i N phi) is the N-th power of the unit vector (du + i dv) / ``|d|`` (no atan2), and
    exp(-i N ln(r / a) / b) one log and one sine and cosine: float64 throughout.
    """
    nc = centres_px.shape[0]
    npt = q_px.shape[0]
    nn = int(n_arms)
    mag = np.empty(nc)
    zr = np.empty(nc)
    zi = np.empty(nc)
    for j in range(nc):
        sw = 0.0
        sc = 0.0
        ss = 0.0
        for i in range(npt):
            du = q_px[i, 0] - centres_px[j, 0]
            dv = q_px[i, 1] - centres_px[j, 1]
            rp = math.sqrt(du * du + dv * dv)
            rr = rp * scale
            if not rr > r_min_mm:
                continue
            # (cos phi + i sin phi)^N by repeated squaring
            br = du / rp
            bi = dv / rp
            pr = 1.0
            pi_ = 0.0
            e = nn
            while e > 0:
                if e & 1:
                    t = pr * br - pi_ * bi
                    pi_ = pr * bi + pi_ * br
                    pr = t
                t = br * br - bi * bi
                bi = 2.0 * br * bi
                br = t
                e >>= 1
            ang = n_arms * math.log(rr / a_mm) / b
            cr = math.cos(ang)
            ci = -math.sin(ang)
            w = wts[i]
            sw += w
            sc += w * (pr * cr - pi_ * ci)
            ss += w * (pr * ci + pi_ * cr)
        sw = max(sw, 1e-12)
        zr[j] = sc / sw
        zi[j] = ss / sw
        mag[j] = math.hypot(zr[j], zi[j])
    return mag, zr, zi


@njit(cache=True)
def pose_residuals(du, dv, x0, y0, c, s, scale, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm):
    """Residuals of the edge points at camera offsets (du, dv) px from the frame centre
    for the pose (x0, y0) mm, rotation (c, s) = (cos, sin) theta and scale (mm / px).

    Returns (e, gx, gy, kind, ox, oy) with (ox, oy) the screen offsets (mm) of the points
    from (x0, y0), as :func:`residuals` at S = (x0 + ox, y0 + oy).
    """
    n = du.shape[0]
    e = np.empty(n)
    gx = np.empty(n)
    gy = np.empty(n)
    kind = np.empty(n, np.int64)
    ox = np.empty(n)
    oy = np.empty(n)
    for i in range(n):
        ox[i] = scale * (c * du[i] - s * dv[i])
        oy[i] = scale * (s * du[i] + c * dv[i])
        e[i], gx[i], gy[i], kind[i] = _residual(
            x0 + ox[i], y0 + oy[i], cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm
        )
    return e, gx, gy, kind, ox, oy


@njit(cache=True)
def gn_system(e, gx, gy, kind, ox, oy, t, cut, free):
    """Weighted normal equations (J' W J, J' W e) of the robust Gauss-Newton step.

    J's columns are d e / d (x, y, theta, w) = (gx, gy, gy ox - gx oy, -1/2 on lines and
    the marker rim, 0 on the border), of which ``free`` (indices) are used; the Cauchy
    weight is 1 / (1 + (e / 2 t)^2), zero where ``|e|`` > ``cut``.
    """
    nf = free.shape[0]
    a = np.zeros((nf, nf))
    bv = np.zeros(nf)
    row = np.empty(4)
    jr = np.empty(nf)
    for i in range(e.shape[0]):
        ei = e[i]
        if abs(ei) > cut:
            continue
        w = 1.0 / (1.0 + (ei / (2.0 * t)) ** 2)
        row[0] = gx[i]
        row[1] = gy[i]
        row[2] = gx[i] * (-oy[i]) + gy[i] * ox[i]
        row[3] = 0.0 if kind[i] == 2 else -0.5
        for j in range(nf):
            jr[j] = row[free[j]]
        for j in range(nf):
            wj = w * jr[j]
            bv[j] += wj * ei
            for k in range(nf):
                a[j, k] += wj * jr[k]
    return a, bv


@njit(cache=True)
def grid_best(cand, dlt, tau, first, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm):
    """(index, cost) of the candidate with the least :func:`grid_costs` cost, the first
    one on a tie (as np.argmin).  Candidate ``first`` is scored first, and a candidate's
    sum stops as soon as it exceeds the best so far (the terms are >= 0, so it can not
    win): the same answer as the full grid, with a fraction of the evaluations."""
    nc = cand.shape[0]
    order = np.empty(nc, np.int64)
    for jj in range(nc):
        order[jj] = first if jj == 0 else (jj - 1 if jj <= first else jj)
    return grid_best_below(
        cand, dlt, tau, order, np.inf, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm
    )


@njit(cache=True)
def grid_best_below(cand, dlt, tau, order, bound, cx, cy, phase, a_mm, b, edges, arms, marker_r, rm, half, wmm, hmm):
    """:func:`grid_best` among the candidates whose cost is below ``bound`` (a cost sum),
    scored in the given ``order`` (a permutation of the candidates): the same (index,
    cost) as the full grid's argmin (the first index on a tie) whatever the order, when
    the least cost is below the bound; else (-1, bound).

    The order only decides how soon the running best is low (the likeliest candidates
    first: the others then stop after a few points), and a bound from another grid (a
    better branch) stops every candidate of a hopeless grid after a few points, where
    the unbounded search scores its first candidate in full and every other one until
    it exceeds that (bad) cost.
    """
    npt = dlt.shape[0]
    best = bound
    jbest = -1
    for jj in range(order.shape[0]):
        j = order[jj]
        acc = 0.0
        for i in range(npt):
            acc += _robust_term(
                cand[j, 0] + dlt[i, 0],
                cand[j, 1] + dlt[i, 1],
                tau,
                cx,
                cy,
                phase,
                a_mm,
                b,
                edges,
                arms,
                marker_r,
                rm,
                half,
                wmm,
                hmm,
            )
            if acc > best:
                break
        if acc < best or (acc == best and 0 <= j < jbest):
            best = acc
            jbest = j
    return jbest, best


@njit(cache=True)
def _solve_small(a, bv):
    """x with a x = bv (n <= 4) by Gaussian elimination with partial pivoting (LAPACK's
    gesv does the same); ok False when a pivot is exactly zero (singular)."""
    n = bv.shape[0]
    m = a.copy()
    x = bv.copy()
    for k in range(n):
        piv = k
        for i in range(k + 1, n):
            if abs(m[i, k]) > abs(m[piv, k]):
                piv = i
        if m[piv, k] == 0.0:
            return x, False
        if piv != k:
            for j in range(n):
                tmp = m[k, j]
                m[k, j] = m[piv, j]
                m[piv, j] = tmp
            tmp = x[k]
            x[k] = x[piv]
            x[piv] = tmp
        for i in range(k + 1, n):
            f = m[i, k] / m[k, k]
            for j in range(k, n):
                m[i, j] -= f * m[k, j]
            x[i] -= f * x[k]
    for k in range(n - 1, -1, -1):
        s = x[k]
        for j in range(k + 1, n):
            s -= m[k, j] * x[j]
        x[k] = s / m[k, k]
    return x, True


# gauss_newton's outcome (numba returns an int; these are compile-time constants)
GN_DONE = 0
GN_SINGULAR = 1
GN_DIVERGED = 2


@njit(cache=True)
def gauss_newton(
    du,
    dv,
    p,
    scale,
    width_mm,
    line_w_nominal,
    fit_theta,
    iterations,
    tau,
    cx,
    cy,
    phase,
    a_mm,
    b,
    edges,
    arms,
    marker_r,
    wmm,
    hmm,
):
    """The robust Gauss-Newton loop of :func:`spiralpos.locator.spiral_fit.refine`,
    compiled: the same schedule (wide Cauchy scale until the position settles to 2 um,
    then the MAD scale and the free line width, stop once settled to 0.1 um), the same
    clamps.  ``p`` = (x, y, theta, w) is updated in place; ``tau`` <= 0 means the MAD
    scale.  Returns GN_DONE, GN_SINGULAR or GN_DIVERGED."""
    settled = False
    nfree_pose = 3 if fit_theta else 2
    for it in range(iterations + 8):
        rm = marker_r + 0.5 * (p[3] - line_w_nominal)
        e, gx, gy, kind, ox, oy = pose_residuals(
            du,
            dv,
            p[0],
            p[1],
            math.cos(p[2]),
            math.sin(p[2]),
            scale,
            cx,
            cy,
            phase,
            a_mm,
            b,
            edges,
            arms,
            marker_r,
            rm,
            0.5 * p[3],
            wmm,
            hmm,
        )
        mad = 1.4826 * np.median(np.abs(e - np.median(e)))
        t = max(mad, 0.5e-3) if tau <= 0 else tau
        if not settled:
            t = max(t, 0.01)  # wide until the position has settled: robust pull-in
        nf = nfree_pose + (1 if settled else 0)
        free = np.empty(nf, np.int64)
        free[0] = 0
        free[1] = 1
        if fit_theta:
            free[2] = 2
        if settled:
            free[nf - 1] = 3
        a, bv = gn_system(e, gx, gy, kind, ox, oy, t, 0.5 * width_mm + 0.1, free)
        step, ok = _solve_small(a, bv)
        if not ok:
            return GN_SINGULAR
        big = 0.0
        for j in range(nf):
            step[j] = -step[j]
            if not np.isfinite(step[j]):
                return GN_DIVERGED
        big = max(abs(step[0]), abs(step[1]))
        if big > 2.0:
            return GN_DIVERGED
        for j in range(nf):
            p[free[j]] += step[j]
        p[3] = min(max(p[3], 0.6 * width_mm), 1.6 * width_mm)
        small = big < (2e-3 if not settled else 1e-4)
        if small and settled:
            break
        if small:
            settled = True
        if it >= iterations + 6:
            break
    return GN_DONE


@njit(cache=True, inline="always")
def _grad_at(img, r, c):
    """np.gradient(img) (x, y) at pixel (r, c), float32 as NumPy computes it."""
    h, w = img.shape
    c_lo, c_hi = max(c - 1, 0), min(c + 1, w - 1)
    r_lo, r_hi = max(r - 1, 0), min(r + 1, h - 1)
    gx = (img[r, c_hi] - img[r, c_lo]) / np.float32(c_hi - c_lo)
    gy = (img[r_hi, c] - img[r_lo, c]) / np.float32(r_hi - r_lo)
    return gx, gy


def crossings(lp, thr, ok, use_ok, wide_zone, d, stride=1):
    """Threshold crossings of the low-passed frame along rows, then along columns.

    In np.nonzero order, with the arithmetic (float32 where NumPy's is) of the NumPy code
    in :func:`spiralpos.locator.frontend.edge_points` that it replaces.

    Where the sign of lp - thr changes is found by whole-array comparisons (NumPy's SIMD
    loops, ~20 us each); only the few thousand crossings go through the compiled loop.
    The scan of every pixel pair in a compiled loop had cost 10 ns a pixel, more than all
    the crossings' arithmetic.

    Parameters
    ----------
    lp : ndarray (hd, wd) float32
        The low-passed decimated plane, DN.
    thr : float32
        The threshold, DN.
    ok : ndarray (hd, wd) uint8
        Pixels where crossings count (used when ``use_ok``).
    use_ok : bool
        Whether to use ``ok``.
    wide_zone : ndarray (hd, wd) uint8
        Pixels next to ink much wider than a line.
    d : int
        The decimation factor.
    stride : int
        Crossings along every stride-th row (u direction) and every stride-th column
        (v direction) only.

    Returns
    -------
    uv : ndarray (n, 2) float64
        The crossings, full-resolution px.
    normal : ndarray (n, 2) float32
        The unit gradient at each.
    strength : ndarray (n,) float32
        The gradient's magnitude, DN per full-resolution px.
    wide : ndarray (n,) bool
        The crossing borders wide ink.
    """
    neg = lp < thr  # lp - thr < 0 (the sign the loop took of the float32 difference)
    h = neg[::stride, :-1] != neg[::stride, 1:]
    v = neg[:-1, ::stride] != neg[1:, ::stride]
    if use_ok:
        okb = ok != 0
        h &= okb[::stride, :-1] & okb[::stride, 1:]
        v &= okb[:-1, ::stride] & okb[1:, ::stride]
    # flat indices (np.nonzero of a 2-D array cost 0.6 ms here, flatnonzero 0.1)
    return _crossing_points(lp, thr, np.flatnonzero(h), h.shape[1], np.flatnonzero(v), v.shape[1], stride, wide_zone, d)


@njit(cache=True)
def _crossing_points(lp, thr, hi, hw, vi, vw, stride, wide_zone, d):
    """The crossings between (r, c) and (r, c + 1) at the flat indices ``hi`` of the rows'
    comparison array (``hw`` wide, every stride-th row), then between (r, c) and
    (r + 1, c) at ``vi`` of the columns' one (``vw`` wide, every stride-th column)."""
    hd, wd = lp.shape
    one = np.float32(1.0)
    half = np.float32(0.5)
    tiny = np.float32(1e-6)
    nh = hi.shape[0]
    n = nh + vi.shape[0]
    uv = np.empty((n, 2))
    nrm = np.empty((n, 2), np.float32)
    stg = np.empty(n, np.float32)
    wid = np.empty(n, np.bool_)
    k = 0
    for j in range(n):
        row_pair = j < nh
        if row_pair:
            r = (hi[j] // hw) * stride
            c = hi[j] % hw
            r2 = r
            c2 = c + 1
        else:
            r = vi[j - nh] // vw
            c = (vi[j - nh] % vw) * stride
            r2 = r + 1
            c2 = c
        va = lp[r, c] - thr
        vb = lp[r2, c2] - thr
        frac = va / (va - vb)
        if row_pair:
            uu = c + np.float64(frac)
            vv = np.float64(r)
        else:
            uu = np.float64(c)
            vv = r + np.float64(frac)
        gx1, gy1 = _grad_at(lp, r, c)
        gx2, gy2 = _grad_at(lp, r2, c2)
        gxa = gx1 * (one - frac) + gx2 * frac
        gya = gy1 * (one - frac) + gy2 * frac
        g = np.float32(math.hypot(gxa, gya))
        if not g > tiny:
            continue
        along = abs(gxa) if row_pair else abs(gya)
        if not along >= half * g:
            continue
        uv[k, 0] = (uu + 0.5) * d
        uv[k, 1] = (vv + 0.5) * d
        nrm[k, 0] = gxa / g
        nrm[k, 1] = gya / g
        stg[k] = g / np.float32(d)
        ri = min(max(int(np.rint(vv)), 0), hd - 1)
        ci = min(max(int(np.rint(uu)), 0), wd - 1)
        wid[k] = wide_zone[ri, ci] != 0
        k += 1
    return uv[:k], nrm[:k], stg[:k], wid[:k]


@njit(cache=True)
def ray_irls(uv, normal, weight, c, s, iterations):
    """The reweighted least-squares loop of :func:`spiralpos.locator.spiral_fit.ray_centre_px`.

    The rays' directions are the normals turned by (c, s) = (cos, sin) of atan(b) + pi/2,
    m_i; rhs_i = m_i . uv_i.  ``iterations`` times: solve (M' W M + 1e-9 tr I) x = M' W rhs,
    then the Cauchy weights ``weight / (1 + (res / 2 s)^2)``, s = 1.4826 median ``|res|`` + 1e-6,
    res = M x - rhs.  uv, normal (n, 2), weight (n,) float64.

    Returns (x (2,), a (2, 2) = M' W M at the final weights, sum w res^2, sum w, ok): ok
    False when a normal matrix is exactly singular (np.linalg.solve's LinAlgError).  The
    2 x 2 solve is Cramer's rule (LAPACK's pivoted LU differs in the last bits).
    """
    n = uv.shape[0]
    m = np.empty((n, 2))
    rhs = np.empty(n)
    for i in range(n):
        m[i, 0] = c * normal[i, 0] - s * normal[i, 1]
        m[i, 1] = s * normal[i, 0] + c * normal[i, 1]
        rhs[i] = m[i, 0] * uv[i, 0] + m[i, 1] * uv[i, 1]
    w = weight.copy()
    cen = np.zeros(2)
    res = np.empty(n)
    a = np.zeros((2, 2))
    for _ in range(iterations):
        a00 = 0.0
        a01 = 0.0
        a11 = 0.0
        b0 = 0.0
        b1 = 0.0
        for i in range(n):
            m0 = m[i, 0] * w[i]
            m1 = m[i, 1] * w[i]
            a00 += m0 * m[i, 0]
            a01 += m0 * m[i, 1]
            a11 += m1 * m[i, 1]
            b0 += m0 * rhs[i]
            b1 += m1 * rhs[i]
        reg = 1e-9 * (a00 + a11)
        a00 += reg
        a11 += reg
        det = a00 * a11 - a01 * a01
        if det == 0.0:
            return cen, a, 0.0, 0.0, False
        cen[0] = (a11 * b0 - a01 * b1) / det
        cen[1] = (a00 * b1 - a01 * b0) / det
        for i in range(n):
            res[i] = abs(m[i, 0] * cen[0] + m[i, 1] * cen[1] - rhs[i])
        sc = 1.4826 * np.median(res) + 1e-6
        for i in range(n):
            q = res[i] / (2.0 * sc)
            w[i] = weight[i] / (1.0 + q * q)
    # the final statistics: M' W M and the weighted residual sums at the final weights
    swr = 0.0
    sw = 0.0
    for i in range(n):
        r = m[i, 0] * cen[0] + m[i, 1] * cen[1] - rhs[i]
        swr += w[i] * r * r
        sw += w[i]
        a[0, 0] += w[i] * m[i, 0] * m[i, 0]
        a[0, 1] += w[i] * m[i, 0] * m[i, 1]
        a[1, 1] += w[i] * m[i, 1] * m[i, 1]
    a[1, 0] = a[0, 1]
    return cen, a, swr, sw, True


@njit(cache=True)
def sparse_open(mask, ker, ys, xs):
    """The morphological opening of ``mask`` by the symmetric element ``ker`` (odd side),
    given the only pixels (ys, xs) where its erosion can be non-zero (those of the erosion
    by a smaller element inside ``ker``).

    OpenCV's rules: in the erosion, pixels beyond the image do not count (border value
    +inf); the dilation paints ``ker`` around every eroded pixel, clipped to the image.
    Returns the opened mask (uint8, 0 / 1 as the input's non-zero).
    """
    h, w = mask.shape
    c = ker.shape[0] // 2
    dys, dxs = np.nonzero(ker)  # the element's footprint as offsets, once
    out = np.zeros((h, w), np.uint8)
    for t in range(ys.shape[0]):
        y = ys[t]
        x = xs[t]
        inside = True
        for q in range(dys.shape[0]):
            yy = y + dys[q] - c
            xx = x + dxs[q] - c
            if 0 <= yy < h and 0 <= xx < w and mask[yy, xx] == 0:
                inside = False
                break
        if inside:
            for q in range(dys.shape[0]):
                yy = y + dys[q] - c
                xx = x + dxs[q] - c
                if 0 <= yy < h and 0 <= xx < w:
                    out[yy, xx] = 1
    return out


@njit(cache=True)
def label_areas(labels, n):
    """Pixels per label of a label image (int32, labels 0 .. n - 1): OpenCV's CC_STAT_AREA."""
    area = np.zeros(n, np.int64)
    for r in range(labels.shape[0]):
        row = labels[r]
        for c in range(row.shape[0]):
            lab = row[c]
            if lab != 0:  # the background, most pixels, by difference (no serial count)
                area[lab] += 1
    area[0] = labels.size - area[1:].sum()
    return area


@njit(cache=True)
def values_beyond(x, t, below):
    """``x[x < t]`` (``below``) or ``x[x > t]``, in order, for a 1-D array (one pass to
    count, one to copy: NumPy's mask and compress cost ~0.15 ms a call here)."""
    n = 0
    for i in range(x.shape[0]):
        if (x[i] < t) if below else (x[i] > t):
            n += 1
    out = np.empty(n, x.dtype)
    k = 0
    for i in range(x.shape[0]):
        if (x[i] < t) if below else (x[i] > t):
            out[k] = x[i]
            k += 1
    return out


@njit(cache=True)
def second_difference_4(img):
    """The second difference a - b - c + e of :func:`spiralpos.locator.frontend._noise_floor`
    at every 4th row and column, as one contiguous float32 array (the same values)."""
    h, w = img.shape
    nr = (h - 1 + 3) // 4
    nc = (w - 1 + 3) // 4
    out = np.empty(nr * nc, img.dtype)
    k = 0
    for i in range(nr):
        r = 4 * i
        for j in range(nc):
            c = 4 * j
            out[k] = img[r + 1, c + 1] - img[r, c + 1] - img[r + 1, c] + img[r, c]
            k += 1
    return out


@njit(cache=True)
def block_mean(img, d):
    """Means of the whole d x d blocks of an integer image (uint8 / uint16), float32.

    ``cv2.resize(img.astype(np.float32)[:hh, :ww], (ww // d, hh // d), INTER_AREA)`` bit
    for bit, without the float32 copy of the frame: block sums of integers are exact in
    any order, and OpenCV's result is that sum times float32(1 / d^2).  For d <= 8 (what
    the front end uses) a sum is at most 64 x 65535 < 2^24, exact in float32 as well.
    """
    hd = img.shape[0] // d
    wd = img.shape[1] // d
    ww = wd * d
    out = np.empty((hd, wd), np.float32)
    acc = np.empty(ww, np.uint32)  # the block row's column sums
    hs = np.empty(wd, np.uint32)  # ... summed over groups of d columns
    scale = np.float32(1.0 / (d * d))
    for i in range(hd):
        # unit-stride loops only (they vectorise): rows into acc, then d strided passes
        r0 = img[i * d]
        for c in range(ww):
            acc[c] = r0[c]
        for r in range(i * d + 1, i * d + d):
            row = img[r]
            for c in range(ww):
                acc[c] += row[c]
        for j in range(wd):
            hs[j] = acc[j * d]
        for k in range(1, d):
            for j in range(wd):
                hs[j] += acc[j * d + k]
        o = out[i]
        for j in range(wd):
            o[j] = np.float32(hs[j]) * scale
    return out
