"""Integrity: when a fix must not be reported as ok.

A wrong fix reported with a confident sigma is the worst failure of a positioning
system, so every check here errs on the side of ``no_fix``.  Each returns an empty string
when the check passes, else the reason.
"""

from __future__ import annotations

import math

__all__ = ["check_coarse", "check_agreement", "check_lattice_consistency", "LIMITS"]

LIMITS = {
    "max_spiral_rms_um": 12.0,        # robust RMS of the edge residuals of the coarse fit
    "min_inlier_fraction": 0.5,       # edge points the model explains
    "min_arms": 2,                    # distinct arm windings (or the marker) in view
    "min_ambiguity": 2.0,             # rival solution's cost over the chosen one's
    "max_coarse_fine_pitch": 0.3,     # |coarse - fine| per axis, in LCD pitches (p/2 decides)
    "max_birge": 8.0,                 # lattice harmonics' disagreement (chi / sqrt dof)
}


def check_lattice_consistency(birge, *, limits=LIMITS) -> str:
    """The harmonics of each lattice axis must tell the same position."""
    b = max(birge)
    if not b <= limits["max_birge"]:
        return f"lattice harmonics disagree (Birge ratio {b:.1f})"
    return ""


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
