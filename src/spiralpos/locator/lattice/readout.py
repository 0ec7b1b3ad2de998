"""The LCD lattice of a frame read out row by row while the view moves (a rolling shutter).

A rolling-shutter camera exposes its rows one after another.  If the view moves by D px
(image axes) during the readout, row v' (px below the frame centre, whose row is the
fix's time) sees the screen shifted by -D v' / H: the lattice of axis a, whose phase at
the centre row is k_a . u, reads k_a . (u + D v' / H) there.  Its wave vector gains
e_v (k_a . D) / H.  So the lattice is

    k_a = kappa e_a + beta_a e_v,    k_b = kappa e_b + beta_b e_v,

the square lattice (kappa, phi) of the centre row's pose plus one v-slope per axis,
beta = kappa (e_a . D, e_b . D) / H.  Four parameters for the four numbers of the two wave
vectors: any affine image of the square lattice is one of these (the map from them is
invertible at every phi), so the lattice's phases at the frame centre are the centre
row's whatever the non-squareness, and kappa, phi are those of the first image column,
which the readout does not shear: the centre row's scale and rotation.

Without this model the square lattice's phase at the frame centre is off by
delta k . (the lit weight's centroid): 0.02 px of motion over the readout, 0.002 px at a
centroid 100 rows off centre, was 3 of 15 fixes 10 nm off at up to 7.7 sigma.

The refinement (:func:`refine`) starts at the square lattice's solution
(``lattice.refine_joint``) and Newton-steps on the same objective, the sum of ``|F(m k)|^2``:
all four parameters on the slopes' harmonics (``SLOPE_HARMONICS``), then (kappa, phi) on
every harmonic with the slopes held.  Moves far below a bin are carried by the sums' Taylor
series, larger ones (beyond ``lattice.EXTRAPOLATE_RAD`` over the window, ~0.1 px of
motion) take a pass over the frame at the new wave vectors.

The lines' edges bend the slopes a little, so still views read a small motion (0.0011 px
RMS per component); :func:`chosen_lattice` keeps the square lattice's fix where the reading
is within that (``READOUT_GATE_PX``) and the corrected one beyond.
"""

from __future__ import annotations

import math

import numpy as np

from .core import (
    EXTRAPOLATE_RAD,
    HALF_WIDTH,
    MAX_RESIDUAL_RAD,
    gk_hk,
    harmonic_sums,
    refinement_window,
    worst_inconsistent,
)

__all__ = [
    "axis_k",
    "objective",
    "extrapolate",
    "slope_pairs",
    "newton_step",
    "square_step",
    "refine",
    "covariance",
    "drop_inconsistent",
    "readout_motion_px",
    "region_kappa",
    "unshear_px",
    "centre_variance_px2",
    "chosen_lattice",
    "with_acceleration",
    "SLOPE_HARMONICS",
    "READOUT_GATE_PX",
    "SLOPE_SYSTEMATIC_PX",
    "READOUT_NOISE_PX",
    "ACCEL_GATE_PX",
    "ACCEL_NOISE_PX",
    "ACCEL_SIGMA_PX",
]


def axis_k(theta) -> tuple[np.ndarray, np.ndarray]:
    """The two axes' wave vectors (rad / px, (u, v)) of theta = (kappa, phi, beta_a, beta_b).

    Parameters
    ----------
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.

    Returns
    -------
    k_a, k_b : ndarray (2,)
        The wave vectors, rad / px.
    """
    kappa, phi, ba, bb = (float(t) for t in theta)
    c, s = math.cos(phi), math.sin(phi)
    return np.array([kappa * c, kappa * s + ba]), np.array([-kappa * s, kappa * c + bb])


def _jacobians(kappa: float, phi: float, ax: int, m: int):
    """d(m k_ax) / d theta (2 x 4) and the second derivatives of m k_ax that are not zero:
    d2 / d kappa d phi and d2 / d phi^2 (2-vectors)."""
    c, s = math.cos(phi), math.sin(phi)
    if ax == 0:
        e, e_turned = np.array([c, s]), np.array([-s, c])  # e_a, d e_a / d phi = e_b
    else:
        e, e_turned = np.array([-s, c]), np.array([-c, -s])  # e_b, d e_b / d phi = -e_a
    j = np.zeros((2, 4))
    j[:, 0] = m * e
    j[:, 1] = m * kappa * e_turned
    j[1, 2 + ax] = m
    return j, m * e_turned, -m * kappa * e


def objective(res, used, theta):
    """Gradient (4,) and Hessian (4, 4) in theta of P = sum over ``used`` of ``|F(m k)|^2.``

    From the sums ``res`` at theta (``lattice.refine_joint``'s layout).

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at theta, DN, DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.

    Returns
    -------
    gradient : ndarray (4,)
        dP / d theta, DN^2 per unit of each parameter.
    hessian : ndarray (4, 4)
        d2P / d theta^2.
    """

    kappa, phi = float(theta[0]), float(theta[1])
    grad = np.zeros(4)
    hess = np.zeros((4, 4))
    for ax, m in used:
        gk0, gk1, k00, k01, k10, k11 = gk_hk(*res[(ax, m)])
        gk = np.array([gk0, gk1])
        hk = np.array([[k00, 0.5 * (k01 + k10)], [0.5 * (k01 + k10), k11]])
        j, d_kp, d_pp = _jacobians(kappa, phi, ax, m)
        grad += j.T @ gk
        hess += j.T @ hk @ j
        hess[0, 1] += gk @ d_kp
        hess[1, 0] += gk @ d_kp
        hess[1, 1] += gk @ d_pp
    return grad, hess


def extrapolate(res, theta0, theta1):
    """The sums moved from theta0 to theta1 by their Taylor series.

    As ``lattice.extrapolate_phases``, each axis by its own wave vector's change.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at theta0, DN, DN px, DN px^2.
    theta0, theta1 : array_like (4,)
        From and to: (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px).

    Returns
    -------
    dict
        The sums at theta1, keyed as ``res`` (d2F kept).
    """
    ka0, kb0 = axis_k(theta0)
    ka1, kb1 = axis_k(theta1)
    da, db = ka1 - ka0, kb1 - kb0
    out = {}
    for (ax, m), (f, g, hh) in res.items():
        dk = m * (da if ax == 0 else db)
        out[(ax, m)] = (f + g @ dk + 0.5 * dk @ hh @ dk, g + hh @ dk, hh)
    return out


def _move_rad(step, theta, used, side_px: float) -> float:
    """The phase a step moves the highest used harmonic by over the window's RMS half-width."""

    ka0, kb0 = axis_k(theta)
    ka1, kb1 = axis_k(np.asarray(theta) + step)
    m_max = max(m for _, m in used)
    return float(m_max * max(np.hypot(*(ka1 - ka0)), np.hypot(*(kb1 - kb0))) * HALF_WIDTH * side_px)


def newton_step(res, used, theta):
    """The Newton step in all four parameters, or None where P is not concave.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at theta, DN, DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.

    Returns
    -------
    ndarray (4,) or None
        The step in theta's units.
    """
    return _newton_step(res, used, theta)[0]


def _newton_step(res, used, theta):
    """The Newton step and the Hessian, or (None, hessian) where P is not concave."""
    grad, hess = objective(res, used, theta)
    try:
        if np.any(np.linalg.eigvalsh(hess) >= 0.0):
            return None, hess
        step = -np.linalg.solve(hess, grad)
    except np.linalg.LinAlgError:
        return None, hess
    return (step if np.all(np.isfinite(step)) else None), hess


# The slopes rest on harmonics 2 and 3: the fundamentals' own slopes are bent by the lines'
# edges (the optics turn an amplitude step into a phase excursion; docs/locator.md, section
# 2).  On 119 still benchmark views, slopes from every harmonic read the readout motion at
# 0.0017 px RMS and moved y to 1.62 nm RMS (1.06 without the model), from harmonics 2 and 3
# 0.0015 px and 1.26 nm, from the 3rd alone (noisier) 0.0024 px and 1.65 nm.
SLOPE_HARMONICS = (2, 3)


def slope_pairs(used) -> list:
    """The harmonics the slopes rest on.

    ``SLOPE_HARMONICS`` of each axis, or every used one where an axis has none of those.

    Parameters
    ----------
    used : list of (int, int)
        The (axis, m) harmonics in the objective.

    Returns
    -------
    list of (int, int)
        The (axis, m) harmonics for the slopes.
    """
    sp = [pm for pm in used if pm[1] in SLOPE_HARMONICS]
    return sp if {ax for ax, _ in sp} == {0, 1} else list(used)


def square_step(res, used, theta):
    """Newton step in (kappa, phi) with the slopes held (4-vector, zeros for them), or None.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at theta, DN, DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.

    Returns
    -------
    ndarray (4,) or None
        The step in theta's units; None where P is not concave in (kappa, phi).
    """
    grad, hess = objective(res, used, theta)
    h2 = hess[:2, :2]
    try:
        if np.any(np.linalg.eigvalsh(h2) >= 0.0):
            return None
        st = -np.linalg.solve(h2, grad[:2])
    except np.linalg.LinAlgError:
        return None
    return np.array([st[0], st[1], 0.0, 0.0]) if np.all(np.isfinite(st)) else None


def refine(image, res, used, kappa: float, phi: float, *, last_pass: dict, iterations: int = 4):
    """(theta, sums) of the rolling-shutter lattice, from the square one's solution.

    ``image`` is the array the square refinement read (W (I - c)); ``res`` its sums at
    (kappa, phi).  First all four parameters on the slopes' harmonics (:func:`slope_pairs`),
    then (kappa, phi) on every used harmonic with the slopes held.  ``last_pass`` holds the
    last pass over the frame's parameters under ``"theta"`` (set here when a step takes a
    pass).  None where the objective is not concave (a lattice axis without a usable
    harmonic) or the steps do not converge.

    Parameters
    ----------
    image : ndarray (H, W) float32
        The weighted, mean-removed plane the square refinement read, DN.
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at (kappa, phi), DN, DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    kappa : float
        The square lattice's ``|k|``, rad / px.
    phi : float
        The square lattice's rotation, rad.
    last_pass : dict
        Gets the parameters of the last pass over the frame under ``"theta"``.
    iterations : int
        At most this many Newton steps per stage.

    Returns
    -------
    (ndarray (4,), dict) or None
        theta (kappa rad / px, phi rad, beta_a, beta_b rad / px) and the sums there.
    """
    theta = np.array([kappa, phi, 0.0, 0.0])
    # each attempt records its own passes: the sums at the end are carried from its last one
    attempt = dict(last_pass)
    found = _steps(image, res, slope_pairs(used), theta, iterations, "slopes", attempt)
    if found is None or not found[2]:
        # a fast move: from ~2 px during the readout the 3rd harmonics' phases wind by ~3 rad
        # over the frame, and from the square solution their sums' Newton steps are no
        # longer quadratic (2 px: still 0.5 rad a step after 4, the motion read 10 % short;
        # 3 and 4 px: no concave peak, 12 of 12 twin views).  The fundamentals' slopes
        # first, whose phases wind a third as much; from there the slopes' harmonics
        attempt = dict(last_pass)
        first = _steps(image, res, [pm for pm in used if pm[1] == 1], theta, iterations, "slopes", attempt)
        if first is None or not first[2]:
            return None
        found = _steps(image, first[1], slope_pairs(used), first[0], iterations, "slopes", attempt)
        if found is None or not found[2]:
            return None
    found = _steps(image, found[1], used, found[0], 3, "square", attempt)
    if found is None or not found[2]:
        return None
    last_pass.update(attempt)
    return found[:2]


def _steps(image, res, pairs, theta, n: int, stage: str, last_pass: dict):
    """Up to ``n`` Newton steps from theta: all four parameters (``stage`` "slopes") or
    (kappa, phi) with the slopes held ("square").  Moves far below a bin are carried by the
    sums' Taylor series, larger ones take a pass over ``image``.  (theta, sums, converged:
    the last step moved the phases by less than ``lattice.MAX_RESIDUAL_RAD``), or None where
    the objective is not concave."""

    h, w = image.shape
    side = max(h, w)
    move = math.inf
    for _ in range(n):
        step = _newton_step(res, pairs, theta)[0] if stage == "slopes" else square_step(res, pairs, theta)
        if step is None:
            return None
        move = _move_rad(step, theta, pairs, side)
        new = theta + step
        if move < EXTRAPOLATE_RAD:
            res = extrapolate(res, theta, new)
        else:
            res = _sums_at(
                image, list(res), new, refinement_window(w).astype(np.float64), refinement_window(h).astype(np.float64)
            )
            last_pass["theta"] = new.copy()
        theta = new
        if move < 1e-6:
            break
    return theta, res, move < MAX_RESIDUAL_RAD


def _sums_at(image, keys, theta, hw_u, hw_v) -> dict:
    """One pass over ``image``: the sums of the harmonics ``keys`` ((axis, m)) at theta."""

    ka, kb = axis_k(theta)
    kvec = np.array([m * (ka if ax == 0 else kb) for ax, m in keys])
    return dict(zip(keys, harmonic_sums(image, kvec, hw_u, hw_v)))


def region_kappa(region, lat, height_px: int, *, iterations: int = 2) -> float:
    """The scale kappa (rad / px) of a corrected rolling-shutter lattice read on a region alone.

    The slopes are held at the frame's: (kappa, phi) Newton-stepped from the frame's
    solution.  A straight view reads the frame's kappa there, whatever the readout did; a
    lens stretches the centre less than the frame.

    Parameters
    ----------
    region : ndarray (h, w) float32
        An array of W (I - c) centred on the frame's centre (as the frame's central
        quarter), DN.
    lat : LatticeFine
        The corrected rolling-shutter lattice of the frame.
    height_px : int
        The frame's height H, px.
    iterations : int
        At most this many Newton steps.

    Returns
    -------
    float
        kappa, rad / px (NaN where not concave).
    """

    kappa, phi = float(lat.kappa_rad_per_px), float(lat.phi_rad)
    c, s = math.cos(phi), math.sin(phi)
    shift = np.asarray(lat.readout_motion_px, np.float64)
    # readout_motion_px's inverse: beta = -kappa (e_a . M, e_b . M) / H
    beta = -(kappa / height_px) * np.array([c * shift[0] + s * shift[1], -s * shift[0] + c * shift[1]])
    theta = np.array([kappa, phi, beta[0], beta[1]])
    rh, rw = region.shape
    pairs = [tuple(pm) for pm in lat.fit_pairs]
    res = _sums_at(
        region, pairs, theta, refinement_window(rw).astype(np.float64), refinement_window(rh).astype(np.float64)
    )
    found = _steps(region, res, pairs, theta, iterations, "square", {})
    return float(found[0][0]) if found is not None else math.nan


def covariance(res, used, slopes_used, theta, noise_f2: float):
    """Covariances of (kappa, phi) and of the slopes (2 x 2 each), or None where not concave.

    The slopes' from the four-parameter objective of their harmonics (those of
    ``slopes_used`` that :func:`slope_pairs` takes, as :func:`refine` did); (kappa, phi)'s
    from every ``used`` harmonic's with the slopes held, plus what the slopes' error moves
    them by (-H_kk^-1 H_kb per unit slope).

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at theta, DN, DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    slopes_used : list of (int, int)
        The harmonics the slopes were fitted to (before :func:`slope_pairs`).
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.
    noise_f2 : float
        E|F_noise|^2, DN^2.

    Returns
    -------
    (ndarray (2, 2), ndarray (2, 2)) or None
        The covariance of (kappa, phi), (rad / px)^2, rad^2 / px and rad^2, and that of
        (beta_a, beta_b), (rad / px)^2.
    """
    _, hs = objective(res, slope_pairs(slopes_used), theta)
    _, ha = objective(res, used, theta)
    try:
        if np.any(np.linalg.eigvalsh(hs) >= 0.0) or np.any(np.linalg.eigvalsh(ha[:2, :2]) >= 0.0):
            return None
        cov_b = np.linalg.inv(-hs)[2:, 2:] * noise_f2
        hk_inv = np.linalg.inv(ha[:2, :2])
    except np.linalg.LinAlgError:
        return None
    a = -hk_inv @ ha[:2, 2:]
    return -hk_inv * noise_f2 + a @ cov_b @ a.T, cov_b


def drop_inconsistent(res, used, theta, noise_f2: float, side_px: float):
    """``lattice.drop_inconsistent_harmonics`` for the rolling-shutter lattice.

    The harmonics whose own peak disagrees with it are left out of (kappa, phi) one at a
    time (chi2 above ``lattice.MAX_HARMONIC_CHI2``, at least three kept), the slopes held.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at theta, DN, DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.
    noise_f2 : float
        E|F_noise|^2, DN^2.
    side_px : float
        The refinement window's side, px.

    Returns
    -------
    theta : ndarray (4,)
        The lattice and slopes at the solution, theta's units.
    sums : dict
        The sums there.
    used : list of (int, int)
        The harmonics kept.
    rejected : list of (int, int)
        The harmonics left out.
    """

    keep = list(used)
    bad = []
    for _ in range(3):
        worst = worst_inconsistent(res, keep, noise_f2)
        if worst is None:
            break
        trial = [pm for pm in keep if pm != worst]
        t1, r1, ok = theta, res, True
        for _ in range(2):
            step = square_step(r1, trial, t1)
            if step is None or _move_rad(step, t1, trial, side_px) > 0.05:
                ok = False  # not a small move: keep the joint solution
                break
            r1 = extrapolate(r1, t1, t1 + step)
            t1 = t1 + step
        if not ok:
            break
        theta, res, keep = t1, r1, trial
        bad.append(worst)
    return theta, res, keep, bad


def readout_motion_px(theta, cov_beta, height_px: int):
    """How far the image of the screen moved from the first row's readout to the last's.

    -D with D = H / kappa (beta_a e_a + beta_b e_b).

    Parameters
    ----------
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.
    cov_beta : array_like (2, 2)
        The covariance of (beta_a, beta_b), (rad / px)^2.
    height_px : int
        The frame's height H, px.

    Returns
    -------
    motion : ndarray (2,)
        (u, v), px.
    covariance : ndarray (2, 2)
        Its covariance, px^2.
    """
    kappa, phi = float(theta[0]), float(theta[1])
    c, s = math.cos(phi), math.sin(phi)
    jac = -(height_px / kappa) * np.array([[c, -s], [s, c]])  # columns e_a, e_b
    shift = jac @ np.asarray(theta[2:4], np.float64)
    return shift, jac @ np.asarray(cov_beta, np.float64) @ jac.T


def unshear_px(uv_px, motion_px, height_px: int) -> np.ndarray:
    """Image points (n, 2), px, where the centre row's readout saw them.

    The row at v was read (v - H / 2) / H of the readout after the centre row, when the image
    had moved on by that fraction of ``motion_px``.

    Parameters
    ----------
    uv_px : array_like (n, 2)
        The points (u, v), px.
    motion_px : array_like (2,)
        The image's motion from the first row's readout to the last's
        (:func:`readout_motion_px`), px.
    height_px : int
        The frame's height H, px.

    Returns
    -------
    ndarray (n, 2)
        The points, px.
    """
    uv = np.asarray(uv_px, np.float64)
    t = (uv[:, 1] - 0.5 * height_px) / height_px
    return uv - t[:, None] * np.asarray(motion_px, np.float64)[None, :]


def centre_variance_px2(theta, cov_beta, centroid_px, height_px: int) -> float:
    """The variance the slopes add to the lattice's position at the frame centre, px^2.

    The larger axis's.  The phases are read at the lit weight's centroid (u-bar, v-bar) and
    carried to the centre by the lattice's four parameters: the slopes' noise adds v-bar^2
    var(beta) / kappa^2, and their systematic (``SLOPE_SYSTEMATIC_PX`` of readout motion, as
    a strain of that over H, which bends kappa and phi too) ``|centroid|^2`` / H^2 times its
    square.

    Parameters
    ----------
    theta : array_like (4,)
        (kappa rad / px, phi rad, beta_a rad / px, beta_b rad / px): the lattice and the
        slopes of its axes' wave vectors along v.
    cov_beta : array_like (2, 2)
        The covariance of (beta_a, beta_b), (rad / px)^2.
    centroid_px : (float, float)
        The lit weight's centroid (u, v) from the frame centre, px (NaN: 0).
    height_px : int
        The frame's height H, px.

    Returns
    -------
    float
        The variance, px^2.
    """
    u, v = (float(c) if math.isfinite(c) else 0.0 for c in centroid_px)
    var = max(float(cov_beta[0][0]), float(cov_beta[1][1]))
    return v * v * var / float(theta[0]) ** 2 + (u * u + v * v) * (SLOPE_SYSTEMATIC_PX / height_px) ** 2


# The lines' edges bend the harmonics' phase slopes a little, and the slopes read a motion
# during the readout where there was none: on the 10,008-pose twin benchmark's still views
# (19,960 fixes) 0.0011 px RMS per component, 99.9 % of the norms within 0.0060 px, at most
# 0.013 px; applied, those readings had moved fixes by up to 14 nm (x) and 12.5 nm (y), also
# through kappa and phi (the first column's, read with the slopes), so with the centroid's
# whole offset as lever, not its v alone (a view 20 rows off centre moved 4.7 nm).  So
# the readout is corrected only where its reading stands out of that (``READOUT_GATE_PX``,
# on the norm, after the lens's share is out); below, the fix is the square lattice's, with
# what a real motion of the reading's size would do in its sigma.  The corrected fix's
# sigma takes the slopes' systematic as ``SLOPE_SYSTEMATIC_PX`` per component (the still
# views' RMS times 1.8, for their long tail).
READOUT_GATE_PX = 0.006
SLOPE_SYSTEMATIC_PX = 0.002
# ... and below the gate, the reading's part beyond what still views read (99 % of their
# norms within 0.0041 px) is taken as a motion that may be there: taken whole, the still
# views' own readings had made the y sigmas a tenth too large (normalised error RMS 0.66;
# beyond their RMS norm, 0.0016 px, 0.70 against 0.74 without the model)
READOUT_NOISE_PX = 0.004


def chosen_lattice(lat, shape_hw):
    """The lattice a rolling-shutter camera's fix rests on.

    ``lat`` (the readout corrected) where its motion reading exceeds ``READOUT_GATE_PX``,
    else its ``square_fit`` with the reading kept and (``|centroid|`` / H)^2 (``|D|^2`` -
    ``READOUT_NOISE_PX``^2, at least 0) as ``readout_centre_var_px2`` (what an uncorrected
    motion of the reading's size beyond the still views' can move the centre by: the square
    fit's phases are read at the lit weight's centroid).  Any other lattice as it is.

    Parameters
    ----------
    lat : LatticeFine
        The lattice stage's result.
    shape_hw : (int, int)
        The frame's (H, W), px.

    Returns
    -------
    LatticeFine
        The lattice to use.
    """
    from dataclasses import replace

    if not (lat.success and lat.rolling_shutter and lat.readout_corrected) or lat.square_fit is None:
        return lat
    d = math.hypot(*lat.readout_motion_px)
    if not d <= READOUT_GATE_PX:
        return replace(lat, square_fit=None)
    lever = math.hypot(*(float(c) if math.isfinite(c) else 0.0 for c in lat.weight_moments_px[:2]))
    return replace(
        lat.square_fit,
        rolling_shutter=True,
        readout_corrected=False,
        readout_motion_px=tuple(lat.readout_motion_px),
        readout_motion_cov_px2=lat.readout_motion_cov_px2,
        readout_centre_var_px2=(lever / shape_hw[0]) ** 2 * max(0.0, d * d - READOUT_NOISE_PX**2),
        square_fit=None,
    )


# The image's speed may change during the readout (a stage accelerating or settling): the
# rows' displacement then has a term A v'^2 / 2 the four-parameter lattice can not follow,
# and its phases at the frame centre are those of the plane fitted through it under the lit
# weight, A times ``LatticeFine.readout_lever_px2`` over 2 from the centre row's (about
# A H^2 / 24: a speed ramped from 0.1 to 1.9 times its mean over a 0.2 px move, A H^2 =
# 0.36 px, had left a fix 63 nm off at 16 sigma).  The lattice's phase curvature reads A
# (phase_curvature.readout_acceleration); on still views of the twin (240 frames, cold and
# tracked) |A| H^2 read 0.012 px median, 0.034 at 90 %, 0.076 at 99 %, at most 0.149 (the
# lines' edges, as for the keystone; 0.016 px RMS per component).  So the readout's
# acceleration is corrected beyond ``ACCEL_GATE_PX`` of |A| H^2, with ``ACCEL_SIGMA_PX``
# per component (about twice the still views' RMS) of noise in the sigma, and below it the
# fix keeps what the reading's part beyond ``ACCEL_NOISE_PX`` (their 99 %) can do, as the
# slopes' gate does.
ACCEL_GATE_PX = 0.15
ACCEL_NOISE_PX = 0.076
ACCEL_SIGMA_PX = 0.03


def with_acceleration(lat, shape_hw):
    """A corrected rolling-shutter lattice with its readout's acceleration taken into account.

    Beyond ``ACCEL_GATE_PX`` of reading, its phases moved to the centre row's (the image of
    the fitted plane moved back by A lever / 2), the keystone the one read jointly with A,
    and the reading's noise in ``readout_centre_var_px2``; within it, the reading's part
    beyond ``ACCEL_NOISE_PX`` as what it can move the centre by.  Any other lattice, or one
    without a reading, as it is.

    Parameters
    ----------
    lat : LatticeFine
        The lattice stage's result.
    shape_hw : (int, int)
        The frame's (H, W), px.

    Returns
    -------
    LatticeFine
        The lattice to use.
    """
    from dataclasses import replace

    if not (lat.success and lat.readout_corrected):
        return lat
    a = np.asarray(lat.readout_acceleration_per_px, np.float64)
    lever = float(lat.readout_lever_px2)
    if not (np.all(np.isfinite(a)) and math.isfinite(lever)):
        return lat
    h2 = float(shape_hw[0]) ** 2
    reading = math.hypot(*a) * h2
    per_px = 0.5 * lever / h2  # px of the centre's image per px of A H^2
    if reading <= ACCEL_GATE_PX:
        var = per_px * per_px * max(0.0, reading * reading - ACCEL_NOISE_PX**2)
        return replace(lat, readout_centre_var_px2=lat.readout_centre_var_px2 + var)
    shift = 0.5 * lever * a  # the phases' image from the centre row's, px
    c, s = math.cos(lat.phi_rad), math.sin(lat.phi_rad)
    ph = np.array(lat.phase_rad, np.float64, copy=True)
    for ax, e in ((0, (c, s)), (1, (-s, c))):
        along = lat.kappa_rad_per_px * (e[0] * shift[0] + e[1] * shift[1])
        for j, m in enumerate(lat.harmonics):
            # the phase of an image moved by d is the centre's - m k . d: moved back by the shift
            ph[ax, j] = math.remainder(ph[ax, j] + m * along, 2 * math.pi)
    # ... and the keystone read jointly with it, which the acceleration does not bend
    return replace(
        lat,
        phase_rad=ph,
        readout_accel_corrected=True,
        scale_gradient_per_px=tuple(lat.scale_gradient_joint_per_px),
        scale_gradient_model_per_px=tuple(lat.scale_gradient_joint_model_per_px),
        readout_centre_var_px2=lat.readout_centre_var_px2 + (per_px * ACCEL_SIGMA_PX) ** 2,
    )
