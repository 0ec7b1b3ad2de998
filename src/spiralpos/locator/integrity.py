"""Integrity: when a fix must not be reported as ok.

A wrong fix reported with a confident sigma is the worst failure of a positioning
system, so every check here errs on the side of ``no_fix``.  Each returns an empty string
when the check passes, else the reason.
"""

from __future__ import annotations

import math

__all__ = ["check_coarse", "check_agreement", "check_lattice_bend", "check_lattice_consistency", "check_mask",
           "mask_agreement", "LIMITS"]

LIMITS = {
    "max_spiral_rms_um": 10.0,        # robust RMS of the edge residuals of the coarse fit
    "min_inlier_fraction": 0.5,       # edge points the model explains
    "min_arms": 2,                    # distinct arm windings (or the marker) in view
    "min_ambiguity": 2.0,             # rival solution's cost over the chosen one's
    "max_coarse_fine_pitch": 0.3,     # |coarse - fine| per axis, in LCD pitches (p/2 decides)
    # lattice harmonics' disagreement (chi / sqrt dof).  The fix's variance is already
    # inflated by the Birge ratio squared, so a moderate disagreement stays honest; this
    # catches gross failures (a wrong unwrap is p / m ~ 26 um off, a ratio of ~10^4).
    # At 8, views near axis alignment whose stripe-axis fundamental is 150 nm off (a 9-10
    # ratio, the 3rd harmonic and the fix good to a few nm) were refused: a parked stage
    # there could not move again.
    "max_birge": 30.0,
    "min_mask_agreement": 0.97,       # predicted vs observed ink, away from edges
    # the lattice's scale in the frame's central quarter against the whole frame's, relative,
    # without a lens in camera.json (distortion.lattice_bend).  The 10,008 straight benchmark
    # views: at most 34.7 ppm (the view centred on the marker, which fills the central
    # quarter), 15.6 ppm at the 99.9th percentile; through k1 = 1e-4: 23-35 ppm, 3e-4: 73-94
    # ppm, so lenses from about k1 = 1.6e-4 (0.13 px in the corners) on are refused
    "max_lattice_bend": 4.5e-5,
}


def mask_agreement(pattern, fit, edges, shape_hw, *, n_target: int = 3000, margin: float = 0.35) -> float:
    """Fraction of decisive sample points where the fitted model predicts the observed ink.

    An independent test of the coarse fit: at a grid of pixels the pose maps to screen
    points; where the model says clearly ink (inside a line or the marker by more than
    ``margin`` line widths, or off the screen) or clearly lit, the observed ink mask must
    agree.  A wrong solution that happens to fit the edge points it explains (another
    arm, a mirror-like branch) predicts lines where there are none.
    """
    import numpy as np

    from ..pose import Pose, camera_to_screen_mm
    from ..raster import line_distance_mm

    mask = edges.ink_mask
    if mask is None:
        return 1.0
    d = edges.decimation
    hd, wd = mask.shape
    stride = max(1, int(math.sqrt(hd * wd / n_target)))
    rr, cc = np.mgrid[0:hd:stride, 0:wd:stride]
    uv = np.stack([(cc.ravel() + 0.5) * d, (rr.ravel() + 0.5) * d], axis=1)
    obs = mask[rr.ravel(), cc.ravel()] > 0
    pose = Pose(fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px)
    s = camera_to_screen_mm(pose, uv, shape_hw)
    des, scr = pattern.design, pattern.screen
    w = fit.line_width_mm
    dist, _, _, r = line_distance_mm(pattern, s[:, 0], s[:, 1])
    on = scr.contains_mm(s[:, 0], s[:, 1])
    border = np.minimum.reduce([s[:, 0], scr.width_mm - s[:, 0], s[:, 1], scr.height_mm - s[:, 1]])
    rm = des.marker_radius_mm
    ink = (~on & (np.abs(border) > margin * w)) | (on & (r < rm - margin * w)) | \
          (on & (r >= rm) & (np.abs(dist) < 0.5 * w - margin * w))
    lit = on & (border > margin * w) & (r > rm + margin * w) & (np.abs(dist) > 0.5 * w + margin * w)
    # near zone starts the new arms begin with square ends: not decisive
    for rb in des.boundary_radii_mm:
        near = np.abs(r - rb) < 2 * w
        ink &= ~near
        lit &= ~near
    decisive = ink | lit
    if decisive.sum() < 50:
        return 1.0
    agree = np.where(ink, obs, ~obs)[decisive]
    return float(agree.mean())


def check_mask(agreement: float, *, limits=LIMITS) -> str:
    if not agreement >= limits["min_mask_agreement"]:
        return f"fitted pattern does not match the image ({100 * agreement:.1f} % of the ink mask agrees)"
    return ""


def check_lattice_consistency(birge, *, limits=LIMITS) -> str:
    """The harmonics of each lattice axis must tell the same position."""
    b = max(birge)
    if not b <= limits["max_birge"]:
        return f"lattice harmonics disagree (Birge ratio {b:.1f})"
    return ""


def check_lattice_bend(bend: float, *, limits=LIMITS) -> str:
    """The view must be straight when camera.json has no lens: a lens stretches the frame's
    centre less than its edges (NaN: not measured, passes)."""
    if not abs(bend) > limits["max_lattice_bend"]:
        return ""
    return (f"the LCD lattice is {1e6 * bend:+.0f} ppm finer in the frame's centre than over the frame: a lens "
            "distortion not in camera.json? Calibrate the camera (spiralpos locate --calibrate)")


def check_coarse(fit, edges, *, limits=LIMITS) -> str:
    """Plausibility of the spiral fit."""
    if not fit.success:
        return fit.message or "spiral fit failed"
    if not math.isfinite(fit.rms_um) or fit.rms_um > limits["max_spiral_rms_um"]:
        return f"spiral fit residuals too large ({fit.rms_um:.1f} um RMS)"
    frac = fit.inliers / max(fit.n_points, 1)
    if frac < limits["min_inlier_fraction"]:
        return f"spiral model explains only {100 * frac:.0f} % of the edge points"
    if fit.arms_seen < limits["min_arms"] and not edges.marker_blob:
        return f"only {fit.arms_seen} arm winding(s) in view"
    if fit.ambiguity < limits["min_ambiguity"]:
        return f"ambiguous spiral fit (rival solution {fit.ambiguity:.2f} x the cost)"
    return ""


def check_agreement(coarse_minus_fine_mm, pitch_mm: float, *, limits=LIMITS) -> str:
    """Coarse and fine must agree well inside half a pitch (else the integer is a guess)."""
    lim = limits["max_coarse_fine_pitch"] * pitch_mm
    dx, dy = coarse_minus_fine_mm
    if not (abs(dx) <= lim and abs(dy) <= lim):
        return (f"coarse and fine fixes disagree ({1e3 * dx:.1f}, {1e3 * dy:.1f}) um, "
                f"limit {1e3 * lim:.1f} um")
    return ""
