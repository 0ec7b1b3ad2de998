"""Integrity: when a fix must not be reported as ok.

A wrong fix reported with a confident sigma is the worst failure of a positioning
system, so every check here errs on the side of ``no_fix``.  Each returns an empty string
when the check passes, else the reason.
"""

from __future__ import annotations

import math

from ..pose import Pose, camera_to_screen_mm, screen_to_camera_px
from ..raster import line_distance_mm
from .lattice.readout import unshear_px
from .limits import DEFAULT_LIMITS, Limits

__all__ = [
    "check_coarse",
    "check_agreement",
    "check_keystone",
    "check_lattice_bend",
    "check_lattice_consistency",
    "check_mask",
    "check_coarse_precision",
    "check_depth_loss",
    "check_saturation",
    "check_square",
    "check_quarter_turn_copies",
    "check_symmetry",
    "check_readout_motion",
    "mask_agreement",
    "quarter_turn_separation_mm",
    "symmetric_views",
    "zone_arms_in_view",
]


def zone_arms_in_view(pattern, pose, shape_hw, *, margin_mm: float = 0.0) -> list[int]:
    """Arm counts of the pattern's zones that the view at ``pose`` reaches, inner first.

    From the view's range of distances to the spiral centre (the nearest point of the
    frame rectangle to its farthest corner), widened by ``margin_mm`` on both sides; the
    marker alone gives an empty list.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The camera's pose: position of the frame centre on the screen (mm), rotation (rad)
        and scale (mm per px).
    shape_hw : (int, int)
        The frame's (H, W), px.
    margin_mm : float
        Widening of the range of distances on both sides, mm.

    Returns
    -------
    list of int
        The zones' arm counts, inner first.
    """
    import numpy as np

    h, w = shape_hw
    des = pattern.design
    cx, cy = des.centre_mm
    corners = camera_to_screen_mm(pose, np.array([[0, 0], [w, 0], [0, h], [w, h]], float), (h, w))
    u, v = screen_to_camera_px(pose, np.array([cx, cy], float), (h, w))
    r_min = pose.scale_mm_per_px * math.hypot(max(0.0, -u, u - w), max(0.0, -v, v - h))
    r_max = float(np.max(np.hypot(corners[:, 0] - cx, corners[:, 1] - cy)))
    zones = des.zones
    out = []
    for i, z in enumerate(zones):
        hi = zones[i + 1].r_min_mm if i + 1 < len(zones) else math.inf
        if r_max + margin_mm > z.r_min_mm and r_min - margin_mm < hi:
            out.append(int(z.arms))
    return out


def symmetric_views(
    pattern,
    pose,
    shape_hw,
    *,
    rotation_rad: float | None = None,
    rotation_slack_rad: float = math.inf,
    limits: Limits = DEFAULT_LIMITS,
) -> tuple[int, int]:
    """How many other poses on the screen see the same image of the spiral as ``pose``.

    An N-arm spiral is symmetric under rotation by 2 pi / N about its centre: a view that
    sees only arms of zones whose arm counts share a divisor g > 1, and no edge of the
    screen, looks exactly like its copies turned by 2 pi k / g (camera turned with it) for
    k = 1 .. g - 1.  The marker and the zone boundaries are circles (symmetric too); the
    single-arm zone and the screen's edges are not.  Only the LCD lattice's direction (or
    the camera's rotation, when the rig knows it) tells such copies
    apart; the spiral fit can not, however good it is.  With ``rotation_rad`` (what the
    rig says theta is) a copy counts only if its theta, ``pose.theta_rad`` + 2 pi k / g, is
    within ``rotation_slack_rad`` of it.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The camera's pose: position of the frame centre on the screen (mm), rotation (rad)
        and scale (mm per px).
    shape_hw : (int, int)
        The frame's (H, W), px.
    rotation_rad : float, optional
        The rotation the rig says the camera has, rad.
    rotation_slack_rad : float
        How far a copy's rotation may be from ``rotation_rad`` and still count, rad.
    limits : Limits
        The thresholds.

    Returns
    -------
    (copies, g) : (int, int)
        The number of rotated copies whose views lie on the screen as well (bezel over
        less than ``limits.min_edge_fraction`` of a view's area counts as on the
        screen, both ways: the conservative side), and the view's symmetry order g (1:
        none).
    """
    import numpy as np

    h, w = shape_hw
    des, scr = pattern.design, pattern.screen
    cx, cy = des.centre_mm
    g = 0
    for n in zone_arms_in_view(pattern, pose, shape_hw, margin_mm=des.line_width_px * scr.pitch_mm):
        g = math.gcd(g, n)
    if g <= 1:
        return 0, max(g, 1)
    # the view's area as a grid of points (the off-screen fraction to ~1 %)
    gu, gv = np.meshgrid((np.arange(32) + 0.5) * w / 32, (np.arange(26) + 0.5) * h / 26)
    pts = camera_to_screen_mm(pose, np.stack([gu.ravel(), gv.ravel()], axis=1), (h, w))
    max_off = limits.min_edge_fraction

    def on_screen(q):
        return float(np.mean(~scr.contains_mm(q[:, 0], q[:, 1]))) < max_off

    if not on_screen(pts):
        return 0, g  # the screen's edge in view: no rotated copy shows it in the same place
    copies = 0
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    for k in range(1, g):
        a = 2.0 * math.pi * k / g
        if (
            rotation_rad is not None
            and abs(math.remainder(pose.theta_rad + a - rotation_rad, 2.0 * math.pi)) > rotation_slack_rad
        ):
            continue  # the camera's known rotation excludes this copy
        ca, sa = math.cos(a), math.sin(a)
        copies += on_screen(np.stack([cx + ca * dx - sa * dy, cy + sa * dx + ca * dy], axis=1))
    return copies, g


def check_symmetry(
    pattern,
    pose,
    shape_hw,
    *,
    rotation_rad: float | None = None,
    rotation_slack_rad: float = math.inf,
    limits: Limits = DEFAULT_LIMITS,
) -> str:
    """A fix from the spiral alone must not be one of several views that look the same.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The camera's pose: position of the frame centre on the screen (mm), rotation (rad)
        and scale (mm per px).
    shape_hw : (int, int)
        The frame's (H, W), px.
    rotation_rad : float, optional
        The rotation the rig says the camera has, rad (see :func:`symmetric_views`).
    rotation_slack_rad : float
        How far a copy's rotation may be from ``rotation_rad`` and still count, rad.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    copies, g = symmetric_views(
        pattern, pose, shape_hw, rotation_rad=rotation_rad, rotation_slack_rad=rotation_slack_rad, limits=limits
    )
    if not copies:
        return ""
    return (
        f"spiral-only fix ambiguous: the view is {g}-fold symmetric about the spiral centre and {copies} "
        f"other pose(s) on the screen see the same image (no single-arm zone or screen edge in view); "
        "a resolved LCD lattice or the camera's rotation (camera.json rotation_rad) tells them apart"
    )


def mask_agreement(
    pattern, fit, edges, shape_hw, *, n_target: int = 3000, margin: float = 0.35, readout_motion_px=None
) -> float:
    """Fraction of decisive sample points where the fitted model predicts the observed ink.

    An independent test of the coarse fit: at a grid of pixels the pose maps to screen
    points; where the model says clearly ink (inside a line or the marker by more than
    ``margin`` line widths, or off the screen) or clearly lit, the observed ink mask must
    agree.  A wrong solution that happens to fit the edge points it explains (another
    arm, a mirror-like branch) predicts lines where there are none.  ``readout_motion_px``:
    the image moved so far during a rolling shutter's readout (the fit is the centre row's
    pose; each sample row is mapped at its own time).

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    fit : SpiralFit
        The coarse fit (pose in mm, rad, mm / px; line width in mm).
    edges : EdgePoints
        The front end's result (its decimated ink mask).
    shape_hw : (int, int)
        The frame's (H, W), px.
    n_target : int
        About how many grid points to sample.
    margin : float
        How far inside ink or lit a point must be to be decisive, line widths.
    readout_motion_px : (float, float), optional
        The image's motion (u, v) during a rolling shutter's readout, px.

    Returns
    -------
    float
        The share of the decisive points that agree, 0 .. 1 (1 without an ink mask, NaN
        with too few decisive points).
    """
    import numpy as np

    mask = edges.ink_mask
    if mask is None:
        return 1.0
    d = edges.decimation
    hd, wd = mask.shape
    stride = max(1, int(math.sqrt(hd * wd / n_target)))
    rr, cc = np.mgrid[0:hd:stride, 0:wd:stride]
    uv = np.stack([(cc.ravel() + 0.5) * d, (rr.ravel() + 0.5) * d], axis=1)
    obs = mask[rr.ravel(), cc.ravel()] > 0
    if readout_motion_px is not None:
        uv = unshear_px(uv, readout_motion_px, shape_hw[0])
    pose = Pose(fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px)
    s = camera_to_screen_mm(pose, uv, shape_hw)
    des, scr = pattern.design, pattern.screen
    w = fit.line_width_mm
    dist, _, _, r = line_distance_mm(pattern, s[:, 0], s[:, 1])
    on = scr.contains_mm(s[:, 0], s[:, 1])
    border = np.minimum.reduce([s[:, 0], scr.width_mm - s[:, 0], s[:, 1], scr.height_mm - s[:, 1]])
    rm = des.marker_radius_mm
    ink = (
        (~on & (np.abs(border) > margin * w))
        | (on & (r < rm - margin * w))
        | (on & (r >= rm) & (np.abs(dist) < 0.5 * w - margin * w))
    )
    lit = on & (border > margin * w) & (r > rm + margin * w) & (np.abs(dist) > 0.5 * w + margin * w)
    # near zone starts the new arms begin with square ends: not decisive
    for rb in des.boundary_radii_mm:
        near = np.abs(r - rb) < 2 * w
        ink &= ~near
        lit &= ~near
    decisive = ink | lit
    if decisive.sum() < MIN_DECISIVE_POINTS:
        # too little of the view lies clearly inside a line or a lit area to test the fit:
        # no agreement to claim (this had passed as 1.0, and a uniform frame with 14 dark
        # pixels in its top rows, 136 x 104 px, became a spiral-only fix by the marker)
        return math.nan
    agree = np.where(ink, obs, ~obs)[decisive]
    return float(agree.mean())


# the fewest decisive sample points on which the mask agreement can stand (a full frame of
# the paper rig has a few thousand)
MIN_DECISIVE_POINTS = 50


def check_mask(agreement: float, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """The fitted pattern must match the image's ink mask (:func:`mask_agreement`).

    Parameters
    ----------
    agreement : float
        The share of the decisive points that agree, 0 .. 1 (NaN: too few decisive points,
        fails).
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    if math.isnan(agreement):
        return (
            f"too little of the view lies clearly in a line or a lit area to check the spiral fit (fewer than "
            f"{MIN_DECISIVE_POINTS} decisive points of the ink mask)"
        )
    if not agreement >= limits.min_mask_agreement:
        return f"fitted pattern does not match the image ({100 * agreement:.1f} % of the ink mask agrees)"
    return ""


def check_lattice_consistency(birge, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """The harmonics of each lattice axis must tell the same position.

    Parameters
    ----------
    birge : (float, float)
        Per axis the Birge ratio of the harmonics about the fused position, relative.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    b = max(birge)
    if not b <= limits.max_birge:
        return (
            f"lattice harmonics disagree (Birge ratio {b:.1f}): the optics differ from the calibration's "
            f"(defocus, motion blur during the exposure)?"
        )
    return ""


def check_saturation(fraction: float, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """The frame must not be clipped: a saturated lattice is not the calibrated one.

    Parameters
    ----------
    fraction : float
        The share of the pixels at the sensor's top code, 0 .. 1.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    if not fraction > limits.max_saturated_fraction:
        return ""
    return (
        f"frame saturated: {100 * fraction:.1f} % of the pixels at the sensor's top code (a clipped lattice no "
        f"longer matches the calibration): lower the exposure"
    )


def check_square(non_square_ppm, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """The image of the LCD lattice must be square (it is on the screen).

    Parameters
    ----------
    non_square_ppm : (float, float)
        The lattice's anisotropy and shear, ppm (NaN: not measured, passes); their norm is
        the largest stretch of the view times two whichever its direction.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    an, sh = non_square_ppm
    if not math.hypot(an, sh) > limits.max_non_square_ppm:
        return ""
    return (
        f"the LCD lattice is not square in the image (anisotropy {an:+.0f} ppm, shear {sh:+.0f} ppm) beyond what "
        f"camera.json's lens and tilt make of it: the camera moved during a rolling-shutter readout (say "
        f"rolling_shutter in camera.json), or its tilt changed since the calibration (recalibrate)"
    )


def check_readout_motion(motion_px, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """A rolling-shutter camera's image may move by at most ``max_readout_motion_px`` during the readout.

    Parameters
    ----------
    motion_px : (float, float)
        The image's motion (u, v) during the readout, px (``LatticeFine.readout_motion_px``).
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    d = math.hypot(*motion_px)
    if not d > limits.max_readout_motion_px:
        return ""
    return (
        f"the image moved {d:.2f} px during the rolling-shutter readout (at most "
        f"{limits.max_readout_motion_px:g} px): move slower while taking frames"
    )


def check_keystone(keystone, model=(0.0, 0.0), border: bool = False, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """The lattice's scale across the frame must be what camera.json's lens and tilt make of it.

    Parameters
    ----------
    keystone : (float, float)
        The measured change of the scale across the frame's width and height less the
        model's, relative (NaN: not measured, passes).
    model : (float, float)
        The model's own change, relative: widens the limit by its relative part.
    border : bool
        A screen edge is in view: widens the limit by ``limits.keystone_border_widening``.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    worst = 1e6 * max((abs(v) for v in keystone), default=math.nan)
    made = max((abs(v) for v in model if math.isfinite(v)), default=0.0)
    allowed = (
        limits.max_keystone_ppm * (limits.keystone_border_widening if border else 1.0)
        + limits.max_keystone_relative * 1e6 * made
    )
    if not worst > allowed:
        return ""
    gu, gv = 1e6 * keystone[0], 1e6 * keystone[1]
    return (
        f"the LCD lattice's scale changes across the frame by ({gu:+.0f}, {gv:+.0f}) ppm (left to right, top "
        f"to bottom) more than camera.json's lens and tilt explain: the camera was tilted, or its lens "
        f"changed, since its calibration? Recalibrate it (spiralpos locate --calibrate)"
    )


def check_depth_loss(fine, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """Each axis must rest on harmonics that kept their calibrated depth.

    Motion blur during the exposure, or a focus changed since the calibration, takes it.

    Parameters
    ----------
    fine : FineFix
        The fused fix (its ``depth_lost`` and ``most_lost``).
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    share = max(fine.depth_lost)
    if not share > limits.max_lost_share:
        return ""
    ax, m, loss = fine.most_lost
    return (
        f"the lattice's {ax} harmonic {m} kept {100.0 / loss:.0f} % of its calibrated contrast (motion blur "
        f"during the exposure, or focus changed since the calibration): the harmonics left are not calibrated "
        f"to nm"
    )


def check_lattice_bend(bend: float, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """The view must be straight when camera.json has no lens.

    A lens stretches the frame's centre less than its edges.

    Parameters
    ----------
    bend : float
        The lattice's scale in the frame's centre over its scale over the frame, less 1,
        relative (NaN: not measured, passes).
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    if not abs(bend) > limits.max_lattice_bend:
        return ""
    return (
        f"the LCD lattice is {1e6 * bend:+.0f} ppm finer in the frame's centre than over the frame: a lens "
        "distortion not in camera.json? Calibrate the camera (spiralpos locate --calibrate)"
    )


def check_coarse(fit, edges, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """Plausibility of the spiral fit.

    Parameters
    ----------
    fit : SpiralFit
        The coarse fit (its RMS in um, inliers, arms seen and ambiguity).
    edges : EdgePoints
        The edge points it was fitted to (whether the marker is in view).
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    if not fit.success:
        return fit.message or "spiral fit failed"
    if not math.isfinite(fit.rms_um) or fit.rms_um > limits.max_spiral_rms_um:
        return f"spiral fit residuals too large ({fit.rms_um:.1f} um RMS)"
    frac = fit.inliers / max(fit.n_points, 1)
    if frac < limits.min_inlier_fraction:
        return f"spiral model explains only {100 * frac:.0f} % of the edge points"
    if fit.arms_seen < limits.min_arms and not edges.marker_blob:
        return f"only {fit.arms_seen} arm winding(s) in view"
    if fit.ambiguity < limits.min_ambiguity:
        return f"ambiguous spiral fit (rival solution {fit.ambiguity:.2f} x the cost)"
    return ""


def check_agreement(coarse_minus_fine_mm, pitch_mm: float, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """Coarse and fine must agree well inside half a pitch (else the integer is a guess).

    Parameters
    ----------
    coarse_minus_fine_mm : (float, float)
        The coarse fix's position minus the fine one's, mm.
    pitch_mm : float
        The screen's pixel pitch, mm.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    lim = limits.max_coarse_fine_pitch * pitch_mm
    dx, dy = coarse_minus_fine_mm
    if not (abs(dx) <= lim and abs(dy) <= lim):
        return f"coarse and fine fixes disagree ({1e3 * dx:.1f}, {1e3 * dy:.1f}) um, limit {1e3 * lim:.1f} um"
    return ""


def check_coarse_precision(fit, pitch_mm: float, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """The spiral fit must pin the position well inside half an LCD pitch on both axes.

    The integer pixel index comes from it: a fit good to a pitch picks a wrong one.

    Parameters
    ----------
    fit : SpiralFit
        The coarse fit (its covariance, x and y first, mm^2).
    pitch_mm : float
        The screen's pixel pitch, mm.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    import numpy as np

    cov = np.asarray(fit.cov, float)
    sig = float(np.sqrt(max(cov[0, 0], cov[1, 1]))) if cov.shape[0] >= 2 else math.inf
    lim = 0.5 * pitch_mm / limits.coarse_sigmas_per_half_pitch
    if not sig <= lim:
        return (
            f"spiral fit too coarse for the LCD pixel index: {1e3 * sig:.1f} um (1 sigma) against half a "
            f"pitch of {500 * pitch_mm:.1f} um (more arms in view, or a pattern with denser arms, would help)"
        )
    return ""


def quarter_turn_separation_mm(pattern, pose, shape_hw) -> float:
    """How far apart the view and its nearest copy under a quarter turn of the lattice are.

    The LCD lattice tells the camera's rotation modulo 90 degrees.  Turned by 90 j degrees
    about the spiral centre, a zone of N arms lands delta = 90 j mod 360 / N degrees (the
    nearest way) from itself, which the log spiral's self-similarity turns into a scale
    change of b delta: at the lattice's scale the copy differs from the view only by its
    arms moving by about b delta L across it (L the view's diagonal).  Each zone in view
    must be matched by the copy, so the view's separation under turn j is the largest
    over its zones, and the result is the smallest over j = 1, 2, 3 (mm).

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The camera's pose: position of the frame centre on the screen (mm), rotation (rad)
        and scale (mm per px).
    shape_hw : (int, int)
        The frame's (H, W), px.

    Returns
    -------
    float
        The separation, mm (infinite when only the marker is in view).
    """
    h, w = shape_hw
    des = pattern.design
    diag = pose.scale_mm_per_px * math.hypot(h, w)
    arms = zone_arms_in_view(pattern, pose, shape_hw)
    if not arms:
        return math.inf  # the marker alone: nothing periodic to confuse
    best = math.inf
    for j in (1, 2, 3):
        sep = 0.0
        for n in arms:
            period = 2.0 * math.pi / n
            delta = abs(math.remainder(0.5 * math.pi * j, period))
            sep = max(sep, abs(des.b) * delta * diag)
        best = min(best, sep)
    return best


def check_quarter_turn_copies(pattern, pose, shape_hw, *, limits: Limits = DEFAULT_LIMITS) -> str:
    """A lattice fix must not rest on a view that its quarter-turned near-copy matches.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.
    pose : Pose
        The camera's pose: position of the frame centre on the screen (mm), rotation (rad)
        and scale (mm per px).
    shape_hw : (int, int)
        The frame's (H, W), px.
    limits : Limits
        The thresholds.

    Returns
    -------
    str
        Empty when the check passes, else the reason.
    """
    sep = quarter_turn_separation_mm(pattern, pose, shape_hw)
    if sep >= limits.min_quarter_turn_separation_mm:
        return ""
    return (
        f"the view's copy under a quarter turn of the LCD lattice differs from it by only {1e3 * sep:.0f} um "
        f"of arm movement (at least {1e3 * limits.min_quarter_turn_separation_mm:.0f} needed): the spiral "
        "can not tell the two apart here (a zone with too many arms for this field of view)"
    )
