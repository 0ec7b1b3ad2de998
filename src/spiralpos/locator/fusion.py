"""Coarse plus fine: the absolute pose from the spiral fit and the lattice.

The lattice gives the square lattice's wave number kappa and direction phi, and for each
of its two axes the phases Phi_m of the harmonics m = 1, 2, 3 at the frame centre.  The
coarse fit chooses the rotation among the four that the lattice allows; that fixes which
lattice axis (and sign) is the screen's x axis and which is y.  For the screen-x wave
vector k_x = (2 pi s / p)(cos theta, -sin theta) the image holds cos(m k_x . u' + Phi_m),
and pixel centres at (j + 1/2) p give

    x = p (Phi_m / (2 pi) + m / 2) / m + delta_m        (mod p / m),

delta_m being the camera's lattice offset for harmonic m (zero for light that is
symmetric about the pixel centre; calibrated per camera otherwise, see camera.py).  The
fundamental's x modulo p gets its integer from the coarse x; each higher harmonic (known
offset only) then refines it, unwrapped against the estimate so far, weighted by its
variance.  Rotation and scale come from (kappa, phi); the covariance is propagated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..geometry import wrap_angle_rad

__all__ = [
    "AxisPhases",
    "FineFix",
    "fuse",
    "lattice_candidates",
    "axis_phases",
    "axis_amplitudes",
    "depth_loss",
    "floor_factors",
    "lost_share",
]


@dataclass(frozen=True)
class FineFix:
    """The absolute pose from the lattice and the coarse fix (:func:`fuse`).

    Attributes
    ----------
    x_mm, y_mm : float
        The frame centre's position on the screen, mm.
    theta_rad : float
        The camera's rotation, rad.
    scale_mm_per_px : float
        The camera's scale, mm per px.
    covariance : ndarray (4, 4)
        Of (x, y, theta, scale): mm^2, rad^2, (mm / px)^2 and their products.
    coarse_minus_fine_mm : (float, float)
        The coarse fit's position minus this one, mm.
    birge : (float, float)
        Per axis the Birge ratio of the harmonics about the result, relative.
    depth_lost : (float, float)
        Per axis the still-frame weight share of harmonics that lost their calibrated depth
        (:func:`lost_share`), 0 .. 1.
    most_lost : (str, int, float)
        The most lost harmonic of the worse axis: (axis, m, loss).
    """

    x_mm: float
    y_mm: float
    theta_rad: float
    scale_mm_per_px: float
    covariance: np.ndarray
    coarse_minus_fine_mm: tuple[float, float]
    birge: tuple[float, float] = (1.0, 1.0)
    # per axis the still-frame weight share of harmonics that lost their calibrated depth
    # (:func:`lost_share`), and the most lost harmonic of the worse axis: (axis, m, loss)
    depth_lost: tuple[float, float] = (0.0, 0.0)
    most_lost: tuple = ("x", 1, 1.0)


def lattice_candidates(lattice, pitch_mm: float):
    """(scale, [the four rotations the lattice allows]).

    Parameters
    ----------
    lattice : LatticeFine
        The lattice stage's result (wave number in rad / px, direction in rad).
    pitch_mm : float
        The screen's pixel pitch, mm.

    Returns
    -------
    scale : float
        The camera's scale, mm per px.
    thetas : list of float
        The four rotations, rad, wrapped to (-pi, pi].
    """
    scale = pitch_mm * lattice.kappa_rad_per_px / (2.0 * math.pi)
    return scale, [float(wrap_angle_rad(-lattice.phi_rad + m * math.pi / 2.0)) for m in range(4)]


class AxisPhases(NamedTuple):
    """The lattice's harmonic phases and their variances along the screen's x and y axes."""

    phase_x_rad: np.ndarray  # (M,), one per harmonic of HARMONICS
    var_x_rad2: np.ndarray
    phase_y_rad: np.ndarray
    var_y_rad2: np.ndarray
    theta_rad: float  # the rotation the lattice's x wave vector says exactly


def axis_phases(lattice, theta_rad: float) -> AxisPhases:
    """Harmonic phases and variances of the screen x and y axes for rotation theta.

    Parameters
    ----------
    lattice : LatticeFine
    theta_rad : float
        The pose's rotation (the coarse fit's), rad: picks which wave vector is x.

    Returns
    -------
    AxisPhases
    """
    k = lattice.k_rad_per_px
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    out = []
    for pred in (np.array([c, -s]), np.array([s, c])):
        dots = k @ pred
        i = int(np.argmax(np.abs(dots)))
        sg = 1.0 if dots[i] > 0 else -1.0
        out.append((sg * lattice.phase_rad[i], lattice.phase_var[i], sg * k[i]))
    kx = out[0][2]
    theta = -math.atan2(kx[1], kx[0])
    return AxisPhases(out[0][0], out[0][1], out[1][0], out[1][1], float(theta))


SYSTEMATIC_FLOOR_MM = 1.0e-6  # per-harmonic bias floor for the strongest harmonic (1 nm)
# smallest floor of a calibrated harmonic: a calibration on a dozen frames can find no
# excess scatter at all (0.0) where a few tenths of a nm remain.  0.5 nm: on 162 seeded
# fixes (flat refinement window) the normalised error RMS was 0.88 / 0.85 with it
# (largest 2.9), 0.73 / 0.73 with 1 nm (sigma over-stated by a third)
MIN_CALIBRATED_FLOOR_MM = 0.5e-6


def axis_amplitudes(lattice, theta_rad: float):
    """Harmonic amplitudes (DN) of the screen x and y axes for rotation theta.

    Parameters
    ----------
    lattice : LatticeFine
        The lattice stage's result.
    theta_rad : float
        The pose's rotation, rad: picks which wave vector is x.

    Returns
    -------
    amp_x, amp_y : ndarray (M,)
        The amplitudes of the x and y axes' harmonics, DN.
    """
    k = lattice.k_rad_per_px
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    ix = int(np.argmax(np.abs(k @ np.array([c, -s]))))
    iy = int(np.argmax(np.abs(k @ np.array([s, c]))))
    return lattice.amplitude_dn[ix], lattice.amplitude_dn[iy]


# a harmonic may lose this much of its calibrated modulation depth (the views' spread of
# optics and sampling: +-10 % scale moves the 3rd harmonic's blur by ~15 %) before its
# calibrated floor is raised
CONTRAST_DEAD_BAND = 1.5
# ... and beyond this loss it no longer counts as calibrated: an axis whose still frames
# rest mostly on such harmonics has no fix (see :func:`lost_share`)
MAX_DEPTH_LOSS = 8.0


def depth_loss(amplitudes_dn, lit_level_dn: float, reference) -> np.ndarray:
    """Per harmonic the calibration's modulation depth over this frame's (>= 0; 1 where
    the reference, camera.json's ``harmonic_contrast``, or the level is not known).

    The depth is the amplitude over the lit level.  During the exposure a move of L
    along an axis multiplies harmonic m by sinc(m L / period): at L = 5 px (a third of
    the default rig's period) the 3rd harmonic is gone, and the 2nd keeps 40 %.

    Parameters
    ----------
    amplitudes_dn : array_like (M,)
        This frame's harmonic amplitudes along one axis, DN.
    lit_level_dn : float
        This frame's lit level, DN.
    reference : array_like (M,) or None
        The calibration's modulation depth per harmonic, relative; None: not known.

    Returns
    -------
    ndarray (M,)
        The depth lost per harmonic, relative (1: as calibrated).
    """
    amp = np.asarray(amplitudes_dn, float)
    if reference is None or not (math.isfinite(lit_level_dn) and lit_level_dn > 0):
        return np.ones(len(amp))
    ref = np.asarray(reference, float)
    depth = amp / lit_level_dn
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.isfinite(ref) & (ref > 0), ref / np.maximum(depth, 1e-12), 1.0)


def floor_factors(loss) -> np.ndarray:
    """The factor (>= 1) on a harmonic's calibrated floor: (loss / dead band)^2.

    The lines' edges perturb a harmonic's phase by about the same |F| however strong it
    is, so by more the weaker it got; the square follows the default floor's
    (:func:`_axis_position`).  Without it, the calibrated floor of a 3rd harmonic that
    motion blur had taken to 1 % still gave it most of the weight: fixes 0.1-1.2 um off
    at up to 17 sigma.

    Parameters
    ----------
    loss : array_like (M,)
        The depth lost per harmonic (:func:`depth_loss`), relative.

    Returns
    -------
    ndarray (M,)
        The factor per harmonic, >= 1, relative.
    """
    return np.maximum(1.0, np.asarray(loss, float) / CONTRAST_DEAD_BAND) ** 2


def lost_share(variances, amplitudes, loss, scatter_mm, harmonics, pitch_mm) -> float:
    """The share of an axis's still-frame weight held by harmonics that lost more than
    ``MAX_DEPTH_LOSS`` of their depth.

    The still-frame weights are the fusion's at the calibration's depths: the calibrated
    floor plus the noise this frame would have at that depth (a harmonic's phase
    variance times its amplitude squared is the same for all of them).  Why it matters:
    the stripe axis of the default twin rests on its 3rd harmonic (95 %); its 1st and
    2nd carry view-dependent, one-signed biases of 10-160 nm (RMS 39 and 15 nm over 60
    still views) that a calibration on a dozen frames puts at 13 and 6 nm.  With the 3rd
    lost to motion blur the fix rested on them: 50-130 nm off at 5-6.4 sigma.

    Parameters
    ----------
    variances : array_like (M,)
        This frame's phase variance per harmonic, rad^2.
    amplitudes : array_like (M,)
        This frame's amplitude per harmonic, DN.
    loss : array_like (M,)
        The depth lost per harmonic (:func:`depth_loss`), relative.
    scatter_mm : sequence of float or None
        The calibrated floor per harmonic, mm; None: no calibration (the share is 0).
    harmonics : sequence of int
        The harmonic orders m.
    pitch_mm : float
        The screen's pixel pitch, mm.

    Returns
    -------
    float
        The share, 0 .. 1.
    """
    if scatter_mm is None:
        return 0.0
    pv = np.asarray(variances, float)
    amp = np.asarray(amplitudes, float)
    loss = np.asarray(loss, float)
    c = [v * a * a for v, a in zip(pv, amp) if math.isfinite(v) and a > 0]
    if not c:
        return 0.0
    c0 = float(np.median(c))
    w = np.zeros(len(harmonics))
    for j, m in enumerate(harmonics):
        if j >= len(scatter_mm) or not math.isfinite(scatter_mm[j]) or not amp[j] * loss[j] > 0:
            continue
        per = pitch_mm / m
        noise = (per / (2 * math.pi)) ** 2 * c0 / (amp[j] * loss[j]) ** 2
        var = noise + max(scatter_mm[j], MIN_CALIBRATED_FLOOR_MM) ** 2
        w[j] = 1.0 / var
    if not w.sum() > 0:
        return 0.0
    return float(w[loss > MAX_DEPTH_LOSS].sum() / w.sum())


def _axis_position(
    phases, variances, amplitudes, coarse_mm, pitch_mm, offsets_mm, harmonics, scatter_mm=None, factors=None, leak=None
):
    """Combine the harmonics of one axis (see the module docstring).

    Each harmonic's variance gets a systematic floor inversely proportional to its
    amplitude: what perturbs the lattice phase (line edges seen through the optics) does
    so by about the same amount of |F| in every harmonic, so a weak harmonic (the stripe
    axis's fundamental) is biased by more.  Harmonics are unwrapped one after another
    against the estimate so far; the spread of the harmonics about the result (Birge
    ratio) inflates the variance when they disagree.  Returns (pos, var, birge, weights):
    ``weights[j]`` is the share of harmonic j in pos (inverse-variance, summing to 1; 0
    for a harmonic left out), for propagating the offsets' calibration uncertainty.
    ``leak`` (None, or (shifts, sigma_mm)): the harmonics share one unknown shift d,
    harmonic j moved by shifts[j] d, with a prior sigma_mm on d (a single-primary
    pattern's dark sub-pixels, :func:`_with_leak`).
    """
    p = pitch_mm
    m1 = harmonics.index(1)
    amax = max(a for a in amplitudes if math.isfinite(a)) or 1.0

    def floor(j):
        if scatter_mm is not None and j < len(scatter_mm) and math.isfinite(scatter_mm[j]):
            # a calibration of a few frames can find no excess scatter at all (0.0): never
            # below the floor of the strongest harmonic
            f = 1.0 if factors is None else float(factors[j])
            return (max(scatter_mm[j], MIN_CALIBRATED_FLOOR_MM) * f) ** 2
        return (SYSTEMATIC_FLOOR_MM * (amax / max(amplitudes[j], 1e-6 * amax)) ** 2) ** 2

    pos = p * (phases[m1] / (2 * math.pi) + 0.5) + offsets_mm[0]
    pos = pos + p * round((coarse_mm - pos) / p)
    var = (p / (2 * math.pi)) ** 2 * variances[m1] + floor(m1)
    est = [(pos, var)]
    used = [m1]
    for j, m in enumerate(harmonics):
        if m == 1 or j >= len(offsets_mm) or not math.isfinite(offsets_mm[j]):
            continue
        if not (math.isfinite(variances[j]) and math.isfinite(phases[j])):
            continue
        per = p / m
        # unwrapping needs the estimate so far well inside a quarter period
        if math.sqrt(var) > per / 8.0:
            continue
        xm = p * (phases[j] / (2 * math.pi) + m / 2.0) / m + offsets_mm[j]
        xm = xm + per * round((pos - xm) / per)
        vm = (per / (2 * math.pi)) ** 2 * variances[j] + floor(j)
        est.append((xm, vm))
        used.append(j)
        w1, w2 = 1.0 / var, 1.0 / vm
        pos = (w1 * pos + w2 * xm) / (w1 + w2)
        var = 1.0 / (w1 + w2)
    if leak is not None:
        return _with_leak(est, used, harmonics, leak)
    birge = 1.0
    if len(est) > 1:
        chi2 = sum((x - pos) ** 2 / v for x, v in est)
        birge = math.sqrt(chi2 / (len(est) - 1))
    weights = np.zeros(len(harmonics))
    for j, (_, v) in zip(used, est):
        weights[j] = var / v  # the sequential combination is inverse-variance weighting
    return pos, var * max(1.0, birge) ** 2, birge, weights


def _with_leak(est, used, harmonics, leak):
    """The axis's position with a shift common to its harmonics as a second unknown.

    Harmonic j says x_j = x + c_j d (variance v_j), d unknown with the prior sigma s: the
    weighted least squares of (x, d) over the harmonics and the prior.  On an RGB-stripe
    panel showing one primary, the dark sub-pixels' black level moves the x fundamental
    by d and the 2nd harmonic by -d / 2 (their phases by +-b (w1 - w2) sin(2 pi / 3) / w,
    b the black level, w the shown primary's weight, w1, w2 the dark ones'), the 3rd not
    at all: (1, -1/2, 0).  Returns (pos, var, birge, weights) as :func:`_axis_position`.
    """
    shifts, sigma = leak
    x0 = est[0][0]
    n = np.zeros((2, 2))
    b = np.zeros(2)
    rows = []
    for j, (x, v) in zip(used, est):
        a = np.array([1.0, float(shifts[j])])
        n += np.outer(a, a) / v
        b += a * (x - x0) / v
        rows.append((a, x - x0, v))
    n[1, 1] += 1.0 / sigma**2
    cov = np.linalg.inv(n)
    sol = cov @ b
    chi2 = sum((r - a @ sol) ** 2 / v for a, r, v in rows) + sol[1] ** 2 / sigma**2
    birge = math.sqrt(chi2 / (len(est) - 1)) if len(est) > 1 else 1.0
    weights = np.zeros(len(harmonics))
    for j, (a, _, v) in zip(used, rows):
        weights[j] = float((cov @ a)[0] / v)
    return x0 + float(sol[0]), float(cov[0, 0]) * max(1.0, birge) ** 2, birge, weights


def offset_variance(weights, offset_sigmas_mm, fallback_sigma_mm: float) -> float:
    """Variance (mm^2) of a fix's position from the calibration error of the offsets.

    The fix is sum_j w_j x_j, so an error d_j in harmonic j's offset moves it by
    sum_j w_j d_j.  The d_j come from the same calibration frames, so they are taken as
    fully correlated (the larger, conservative case): sigma = sum_j w_j sigma_j.  Without
    per-harmonic sigmas (None), or where a used harmonic has none, ``fallback_sigma_mm``.
    """
    if offset_sigmas_mm is None:
        return fallback_sigma_mm**2
    sd = 0.0
    for j, w in enumerate(weights):
        if w <= 0.0:
            continue
        s = offset_sigmas_mm[j] if j < len(offset_sigmas_mm) else math.nan
        if not math.isfinite(s):
            return fallback_sigma_mm**2
        sd += w * s
    return sd**2


def fuse(
    lattice,
    theta_coarse: float,
    xy_coarse_mm,
    pitch_mm: float,
    *,
    offsets_mm=((0.0,), (0.0,)),
    offset_sigma_mm=(0.0, 0.0),
    scatter_mm=(None, None),
    harmonic_offset_sigma_mm=(None, None),
    reference_contrast=(None, None),
    leak=(None, None),
) -> FineFix:
    """Absolute pose from the lattice and the coarse fix (see the module docstring).

    ``offset_sigma_mm`` (per axis, mm): the offsets' calibration uncertainty added to the
    covariance; ``harmonic_offset_sigma_mm`` (per axis, None or one sigma per harmonic):
    instead, each harmonic's own, weighted as the fusion weighs that harmonic.
    ``reference_contrast`` (per axis, None or the calibration's modulation depth per
    harmonic): raises the floors of harmonics that lost depth (:func:`floor_factors`) and
    reports the share of each axis resting on harmonics that lost most of it
    (:func:`lost_share`, in ``FineFix.depth_lost``).

    Parameters
    ----------
    lattice : LatticeFine
        The lattice stage's result (wave vectors in rad / px, harmonic phases in rad).
    theta_coarse : float
        The coarse fit's rotation, rad: picks which lattice axis is the screen's x.
    xy_coarse_mm : (float, float)
        The coarse fit's position on the screen, mm: gives the fundamental its integer.
    pitch_mm : float
        The screen's pixel pitch, mm.
    offsets_mm : (sequence of float, sequence of float)
        Per axis, the camera's lattice offset per harmonic, mm (zero: symmetric light).
    offset_sigma_mm : (float, float)
        Per axis, the offsets' calibration uncertainty, mm.
    scatter_mm : (sequence of float or None, sequence of float or None)
        Per axis, the calibrated floor per harmonic, mm; None: the default floor.
    harmonic_offset_sigma_mm : (sequence of float or None, sequence of float or None)
        Per axis, None or one offset sigma per harmonic, mm.
    reference_contrast : (sequence of float or None, sequence of float or None)
        Per axis, None or the calibration's modulation depth per harmonic, relative.
    leak : (tuple or None, tuple or None)
        Per axis, None or (shifts, sigma_mm): a shift d common to the harmonics, harmonic
        j moved by shifts[j] d, fitted with the position (prior sigma_mm on d, mm; a
        single-primary pattern's dark sub-pixels, :func:`_with_leak`).

    Returns
    -------
    FineFix
        The position (mm), rotation (rad), scale (mm / px) and their covariance.
    """
    phx, vx, phy, vy, theta = axis_phases(lattice, theta_coarse)
    hs = lattice.harmonics
    ax_, ay_ = axis_amplitudes(lattice, theta_coarse)
    lit = float(lattice.lit_level_dn)
    lx = depth_loss(ax_, lit, reference_contrast[0])
    ly = depth_loss(ay_, lit, reference_contrast[1])
    x, var_x, bx, wx = _axis_position(
        phx, vx, ax_, xy_coarse_mm[0], pitch_mm, offsets_mm[0], hs, scatter_mm[0], floor_factors(lx), leak[0]
    )
    y, var_y, by, wy = _axis_position(
        phy, vy, ay_, xy_coarse_mm[1], pitch_mm, offsets_mm[1], hs, scatter_mm[1], floor_factors(ly), leak[1]
    )
    lost = (lost_share(vx, ax_, lx, scatter_mm[0], hs, pitch_mm), lost_share(vy, ay_, ly, scatter_mm[1], hs, pitch_mm))
    worst = (lx, ly)[int(np.argmax(lost))]
    j_worst = int(np.argmax(np.where(np.isfinite(worst), worst, 0.0)))
    scale = pitch_mm * lattice.kappa_rad_per_px / (2 * math.pi)
    cov = np.zeros((4, 4))
    cov[0, 0] = var_x + offset_variance(wx, harmonic_offset_sigma_mm[0], offset_sigma_mm[0])
    cov[1, 1] = var_y + offset_variance(wy, harmonic_offset_sigma_mm[1], offset_sigma_mm[1])
    ck = lattice.cov_kappa_phi
    js = pitch_mm / (2 * math.pi)
    cov[2, 2] = ck[1, 1]
    cov[3, 3] = js**2 * ck[0, 0]
    cov[2, 3] = cov[3, 2] = -js * ck[0, 1]
    return FineFix(
        float(x),
        float(y),
        float(wrap_angle_rad(theta)),
        float(scale),
        cov,
        (float(xy_coarse_mm[0] - x), float(xy_coarse_mm[1] - y)),
        (float(bx), float(by)),
        lost,
        ("xy"[int(np.argmax(lost))], hs[j_worst], float(worst[j_worst])),
    )
