"""How the LCD lattice's scale changes across the frame, read from the curvature of its
phase in the sums the lattice stage already has (no pass over the frame).

A keystone the calibration did not see (the camera tilted, knocked or remounted since)
makes the lattice finer on one side of the frame than on the other.  To first order the
lattice's phase then carries a quadratic term: for harmonic m of axis a,
psi(x) = psi0 + b . y + y' G y / 2 (y: the position from the weight's centroid), and its
local wave vector is m k_a + b + G y.  The relative change of ``|k|`` per pixel is
g = G e_a / (m kappa); a keystone p gives g = -(p + (p . e_a) e_a), -1.5 p averaged over
the two axes.

The lattice stage's sums at its last pass over the frame are, per harmonic, the complex
moments of the measure w(x) e^{i psi(x)} up to the second order (F, dF / dk, d2F / dk2): their means
m_i = z_i / z and covariances C_ij = z_ij / z - m_i m_j.  To first order in psi their
imaginary parts are covariances of psi under the real weight w:

    Im m_i  = Cov(y_i, psi)        Im C_ij = Cov(y_i y_j, psi)

five linear equations in (b, G) whose coefficients are the weight's central moments up
to the fourth order.  Those come from the lit weight times the refinement's window on the
decimated grid (the amplitude the lattice stage sees follows the lit weight, as in
:class:`~spiralpos.locator.lattice.lens._Replay`), so the estimate is exact for a quadratic
phase whatever the lines in view do to the weight, which the halves of the frame (the
test this replaced) were not: on twin frames the replayed model of a calibrated 1 degree
tilt and the measurement agreed to a few ppm where the halves' scales differed by up to
40 ppm (in their units, half of these).

Coordinates are those of :mod:`spiralpos.locator.lattice`: u' and v' from the frame centre, camera pixels.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "block_grid",
    "grid_step",
    "weight_moments",
    "raw_moments",
    "scale_gradient_per_px",
    "keystone_and_acceleration",
    "curvatures",
    "regression_lever_px2",
    "KEYSTONE_NOISE",
]

# what the keystone reading shows on views without one: 300 benchmark frames wholly on the
# screen, cold and tracked, 99 % within 14-18 ppm, at most 20 (across the frame, the larger
# axis); beyond this, a reading is taken as a keystone that is there
# (unexplained_keystone_variance_mm2)
KEYSTONE_NOISE = 20e-6


def block_grid(shape_hw, small_shape, decimation: int, window_u, window_v):
    """Full-frame offsets (u', v') of the decimated weight's samples, and the windows there.

    The samples are the block centres, as the bilinear upsampling places them.

    Parameters
    ----------
    shape_hw : (int, int)
        The full frame's (H, W), px.
    small_shape : (int, int)
        The decimated weight's (rows, cols).
    decimation : int
        The decimation factor.
    window_u : array_like (W,)
        The full-frame window along u, relative.
    window_v : array_like (H,)
        The full-frame window along v, relative.

    Returns
    -------
    uu : ndarray (cols,)
        The samples' u' from the frame centre, px.
    vv : ndarray (rows,)
        The samples' v' from the frame centre, px.
    hu : ndarray (cols,)
        ``window_u`` at the samples, relative.
    hv : ndarray (rows,)
        ``window_v`` at the samples, relative.
    """
    h, w = shape_hw
    hs, ws = small_shape
    d = int(decimation)
    us = (np.arange(ws) + 0.5) * d
    vs = (np.arange(hs) + 0.5) * d
    hu = np.interp(us, np.arange(w) + 0.5, np.asarray(window_u, np.float64))
    hv = np.interp(vs, np.arange(h) + 0.5, np.asarray(window_v, np.float64))
    return us - w / 2.0, vs - h / 2.0, hu, hv


def grid_step(period_px: float, decimation: int) -> int:
    """Every how many samples of the decimated lit weight its sums need.

    The weight is a mask blurred by half a lattice period (frontend.lit_weight), so sums over
    every step-th sample are its sums over all (the first spectral alias is below
    exp(-2 pi^2 0.8^2) = 3e-6).

    Parameters
    ----------
    period_px : float
        The lattice period, camera px.
    decimation : int
        The weight's decimation factor.

    Returns
    -------
    int
        The step, decimated samples (>= 1).
    """
    return max(1, int(max(0.5 * period_px / decimation, 0.7) / 0.8))


def weight_moments(weight: np.ndarray, uu: np.ndarray, vv: np.ndarray, *, centroid: bool = False):
    """Central moments of a weight on a grid: M[q, p] = E[y_u^p y_v^q] for p, q <= 4.

    The weight normalised and y measured from its centroid (None for a weight without mass);
    with ``centroid``, (M, (u, v) of the centroid, px).

    Parameters
    ----------
    weight : ndarray (rows, cols)
        Non-negative weight; rows along v', columns along u'.
    uu, vv : ndarray (cols,), (rows,)
        The samples' u' and v', px.
    centroid : bool
        Return the centroid too.

    Returns
    -------
    ndarray (5, 5) or None
        M, px^(p + q); None for a weight without mass.
    (ndarray (5, 5) or None, (float, float))
        With ``centroid``: (M, (u, v) of the centroid, px; NaN without mass).
    """
    w = np.asarray(weight, np.float64)
    s = float(w.sum())
    if not s > 0.0:
        return (None, (math.nan, math.nan)) if centroid else None
    cu = float(w.sum(axis=0) @ uu) / s
    cv = float(w.sum(axis=1) @ vv) / s
    yu, yv = uu - cu, vv - cv
    pu = np.stack([np.ones_like(yu), yu, yu * yu, yu**3, yu**4])  # (5, cols)
    pv = np.stack([np.ones_like(yv), yv, yv * yv, yv**3, yv**4])  # (5, rows)
    mom = pv @ w @ pu.T / s
    return (mom, (cu, cv)) if centroid else mom


def raw_moments(mom, centroid) -> tuple:
    """The weight's centroid and its second moments about the frame centre.

    Parameters
    ----------
    mom : ndarray (5, 5) or None
        :func:`weight_moments` (central moments, px^(p + q)).
    centroid : (float, float)
        The weight's centroid (u, v), px.

    Returns
    -------
    tuple of float
        (u, v) px and (uu, uv, vv) px^2; NaN without a weight.
    """
    if mom is None:
        return (math.nan,) * 5
    cu, cv = centroid
    return (float(cu), float(cv), float(mom[0, 2] + cu * cu), float(mom[1, 1] + cu * cv), float(mom[2, 0] + cv * cv))


def _design(mom: np.ndarray) -> np.ndarray:
    """The 5 x 5 matrix of Cov(y^e, psi) for e = u, v, uu, uv, vv (rows) and psi's basis
    y_u, y_v, y_u^2 / 2, y_u y_v, y_v^2 / 2 (columns)."""

    def e(p, q):
        return mom[q, p]

    rows = []
    for p, q in ((1, 0), (0, 1), (2, 0), (1, 1), (0, 2)):
        base = e(p, q)
        rows.append(
            [
                e(p + 1, q) - base * e(1, 0),
                e(p, q + 1) - base * e(0, 1),
                0.5 * (e(p + 2, q) - base * e(2, 0)),
                e(p + 1, q + 1) - base * e(1, 1),
                0.5 * (e(p, q + 2) - base * e(0, 2)),
            ]
        )
    return np.array(rows)


def scale_gradient_per_px(res, pairs, kappa: float, phi: float, mom, *, solved=None) -> tuple[float, float]:
    """The keystone the lattice's phase curvature shows, (g_u, g_v) = -1.5 p.

    As the relative change of the lattice's ``|k|`` per pixel along u' and v' that it makes.

    Each harmonic's quadratic phase G gives the keystone on its own: a keystone p makes
    G = -m kappa (e_a p' + p e_a'), so with S = -G / (m kappa), p = S e_a - (e_a' S e_a) e_a / 2,
    the same for both axes.  The harmonics' estimates are combined by their median per
    component: their scatter is not the pixel noise but the lines' edges, which perturb the
    strongest harmonics, the fundamentals, most (twin views: a fundamental's reading 23 ppm
    RMS across the frame, the others' 5-18; the median 5 ppm, a mean weighted by
    m^2 ``|F|^2`` 9).  (NaN, NaN) where no harmonic is read or the weight does not pin the
    curvature.

    Parameters
    ----------
    res : dict
        The lattice stage's sums at one pass: (axis, m) -> (F, dF (2,), d2F (2, 2)).
    pairs : list of (axis, m)
        The harmonics to read.
    kappa, phi : float
        The lattice at that pass (axis a along (cos phi, sin phi), b turned by +90 deg).
    mom : ndarray (5, 5) or None
        :func:`weight_moments` of the weight the sums were taken under.
    solved : optional
        :func:`curvatures` of the same arguments, where the caller has them already.

    Returns
    -------
    (float, float)
        (g_u, g_v), relative change of ``|k|`` per px.
    """
    nan = (math.nan, math.nan)
    solved = curvatures(res, pairs, kappa, phi, mom) if solved is None else solved
    if solved is None:
        return nan
    keys, sol = solved
    c, s = math.cos(phi), math.sin(phi)
    pu, pv = [], []
    for j, (ax, m) in enumerate(keys):
        f = -1.0 / (m * kappa)
        suu, suv, svv = f * sol[2, j], f * sol[3, j], f * sol[4, j]
        eu, ev = (c, s) if ax == 0 else (-s, c)
        se_u, se_v = suu * eu + suv * ev, suv * eu + svv * ev  # S e_a
        half = 0.5 * (eu * se_u + ev * se_v)  # e_a' S e_a / 2
        pu.append(se_u - half * eu)
        pv.append(se_v - half * ev)
    return (float(-1.5 * np.median(pu)), float(-1.5 * np.median(pv)))


def keystone_and_acceleration(res, pairs, kappa: float, phi: float, mom, *, solved=None):
    """For a rolling shutter's frame: the keystone, and how the image's speed changed during the readout.

    The keystone as :func:`scale_gradient_per_px` gives it, the acceleration from the same
    curvatures: ((g_u, g_v), (A_u, A_v)), A in px per px^2 of row, the second derivative in v' of the
    image's displacement (``A H^2``: how much farther the image would have moved over the
    readout at its last row's speed than at its first's, px).

    A displacement d(v') = A v'^2 / 2 of the rows adds to harmonic m of axis a the phase
    curvature S_vv = (e_a . A) (S = -G / (m kappa), as in :func:`scale_gradient_per_px`) on
    top of a keystone's S = e_a p' + p e_a'.  Per harmonic order read on both axes, the six
    components of S fix (p_u, p_v, A_u, A_v) by least squares; the orders' estimates are
    combined by their median (the keystone as g = -1.5 p).  NaNs where no order is read on
    both axes.

    Parameters
    ----------
    res : dict
        The lattice stage's sums at one pass: (axis, m) -> (F, dF (2,), d2F (2, 2)), DN,
        DN px, DN px^2.
    pairs : list of (axis, m)
        The harmonics to read.
    kappa : float
        ``|k|`` of the lattice at that pass, rad / px.
    phi : float
        The lattice's rotation at that pass, rad (axis a along (cos phi, sin phi)).
    mom : ndarray (5, 5) or None
        :func:`weight_moments` of the weight the sums were taken under (px^p+q).
    solved : optional
        :func:`curvatures` of the same arguments, where the caller has them already.

    Returns
    -------
    keystone : (float, float)
        (g_u, g_v), relative change of ``|k|`` per px.
    acceleration : (float, float)
        (A_u, A_v), px per px^2 of row.
    """
    nan = ((math.nan, math.nan), (math.nan, math.nan))
    solved = curvatures(res, pairs, kappa, phi, mom) if solved is None else solved
    if solved is None:
        return nan
    keys, sol = solved
    c, s = math.cos(phi), math.sin(phi)
    est = []
    for m in sorted({m for _, m in keys}):
        rows, rhs = [], []
        for ax in (0, 1):
            if (ax, m) not in keys:
                break
            j = keys.index((ax, m))
            f = -1.0 / (m * kappa)
            eu, ev = (c, s) if ax == 0 else (-s, c)
            # unknowns (p_u, p_v, A_u, A_v): S_uu = 2 e_u p_u, S_uv = e_u p_v + e_v p_u,
            # S_vv = 2 e_v p_v + e_u A_u + e_v A_v
            rows += [[2 * eu, 0.0, 0.0, 0.0], [ev, eu, 0.0, 0.0], [0.0, 2 * ev, eu, ev]]
            rhs += [f * sol[2, j], f * sol[3, j], f * sol[4, j]]
        else:
            x, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
            est.append(x)
    if not est:
        return nan
    x = np.median(np.array(est), axis=0)
    return (float(-1.5 * x[0]), float(-1.5 * x[1])), (float(x[2]), float(x[3]))


def regression_lever_px2(mom, centroid) -> float:
    """Where a plane fitted under the weight puts v'^2 at the frame centre, px^2.

    The value at (0, 0) of the weighted least-squares plane through v'^2 (about the frame
    centre).  A phase quadratic in v' reads at the centre by this times its curvature over 2
    (uniform weight over H rows: H^2 / 12).

    Parameters
    ----------
    mom : ndarray (5, 5) or None
        :func:`weight_moments` (central moments, px^(p + q)).
    centroid : (float, float)
        The weight's centroid (u, v), px.

    Returns
    -------
    float
        The lever, px^2 (NaN without a weight).
    """
    if mom is None:
        return math.nan
    ub, vb = (float(v) for v in centroid)
    m_uu, m_uv, m_vv = float(mom[0, 2]), float(mom[1, 1]), float(mom[2, 0])
    # cov(y, v'^2) with y = w + centroid, v'^2 = (w_v + vb)^2
    cov = np.array([float(mom[2, 1]) + 2 * vb * m_uv, float(mom[3, 0]) + 2 * vb * m_vv])
    try:
        beta = np.linalg.solve(np.array([[m_uu, m_uv], [m_uv, m_vv]]), cov)
    except np.linalg.LinAlgError:
        return math.nan
    return float(m_vv + vb * vb - beta[0] * ub - beta[1] * vb)


def curvatures(res, pairs, kappa: float, phi: float, mom):
    """Per harmonic of ``pairs`` read, the phase's slope and curvature under the weight.

    The solution (b_u, b_v, G_uu, G_uv, G_vv) of the five equations Cov(y^e, psi) = Im of
    the sums' moments.

    Parameters
    ----------
    res : dict
        The lattice stage's sums at one pass: (axis, m) -> (F, dF (2,), d2F (2, 2)), DN,
        DN px, DN px^2.
    pairs : list of (axis, m)
        The harmonics to read.
    kappa : float
        ``|k|`` of the lattice at that pass, rad / px.
    phi : float
        The lattice's rotation at that pass, rad (axis a along (cos phi, sin phi)).
    mom : ndarray (5, 5) or None
        :func:`weight_moments` of the weight the sums were taken under (px^p+q).

    Returns
    -------
    (list of (int, int), ndarray (5, n)) or None
        The harmonics read and per harmonic (b_u, b_v, G_uu, G_uv, G_vv): rad / px and
        rad / px^2; None without a weight, a lattice or a harmonic read.
    """
    if mom is None or not (math.isfinite(kappa) and kappa > 0 and math.isfinite(phi)) or not pairs:
        return None
    a = _design(mom)
    rhs, keys = [], []
    for pm in pairs:
        f, g, hh = res[pm]
        z = complex(f)
        if z == 0:
            continue
        # z_i = sum w y_i e^{-i k.x} I = i dF/dk_i, z_ij = -d2F/dk_i dk_j
        mu, mv = 1j * complex(g[0]) / z, 1j * complex(g[1]) / z
        cuu = -complex(hh[0, 0]) / z - mu * mu
        cuv = -complex(hh[0, 1]) / z - mu * mv
        cvv = -complex(hh[1, 1]) / z - mv * mv
        rhs.append((mu.imag, mv.imag, cuu.imag, cuv.imag, cvv.imag))
        keys.append(pm)
    if not rhs:
        return None
    try:
        sol = np.linalg.solve(a, np.array(rhs).T)  # (5, pairs): b_u, b_v, G_uu, G_uv, G_vv
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(sol)):
        return None
    return keys, sol
