"""The integrity limits: when a fix must not be reported as ok, as one frozen record.

Every threshold the checks in :mod:`spiralpos.locator.integrity` apply, each with where
its value comes from.  :func:`spiralpos.locate` takes a :class:`Limits` (``limits=``);
the default is :data:`DEFAULT_LIMITS`.  A study that wants a check off passes
``dataclasses.replace(DEFAULT_LIMITS, max_non_square_ppm=math.inf)``; nothing is patched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ..errors import ConfigError

__all__ = ["Limits", "DEFAULT_LIMITS"]


@dataclass(frozen=True)
class Limits:
    """Thresholds of the integrity checks (units in each name; ppm, px, um, mm or a ratio)."""

    max_spiral_rms_um: float = 10.0  # robust RMS of the edge residuals of the coarse fit
    min_inlier_fraction: float = 0.5  # edge points the model explains
    min_arms: int = 2  # distinct arm windings (or the marker) in view
    min_ambiguity: float = 2.0  # rival solution's cost over the chosen one's
    max_coarse_fine_pitch: float = 0.3  # |coarse - fine| per axis, in LCD pitches (p/2 decides)
    # lattice harmonics' disagreement (chi / sqrt dof).  The fix's variance is already
    # inflated by the Birge ratio squared, so a moderate disagreement stays honest; this
    # catches gross failures (a wrong unwrap is p / m ~ 26 um off, a ratio of ~10^4).
    # At 8, views near axis alignment whose stripe-axis fundamental is 150 nm off (a 9-10
    # ratio, the 3rd harmonic and the fix good to a few nm) were refused: a parked stage
    # there could not move again.
    max_birge: float = 30.0
    # pixels at the sensor's top code (frontend.saturated_fraction): at 1-2.5 % the paper
    # rig's fixes were still within their sigma, at 5 % every one's harmonics disagreed
    max_saturated_fraction: float = 0.02
    # the lattice's image must be square (lattice.non_square_ppm, the norm of its anisotropy
    # and shear): still views of the twin, 19,950 benchmark fixes, 99.9 % within 14.5 ppm, at
    # most 17.8; a rolling-shutter readout during a move of 0.2 px makes 100-200 ppm, and
    # fixes 40-130 nm off at up to 130 sigma; a telecentric tilt changed by 0.1 degree,
    # 34-38 ppm and fixes ~18 nm off at 12 sigma, which a limit of 30 on each part had let
    # through
    max_non_square_ppm: float = 22.0
    # a rolling-shutter camera (camera.json): how far the image may move during the readout
    # (lattice.LatticeFine.readout_motion_px).  Without this limit, 12 twin poses each, the
    # spiral's points un-sheared and the slopes from the fundamentals first where needed:
    # 1, 3 and 4 px 12 ok, 2 px 12 (after the slopes' convergence test), never beyond 2
    # sigma; 5 px 3 of 8 ok, 6 and 8 px none (the lattice's refinement no longer converges:
    # the 3rd harmonics' phases wind by a whole turn over the frame).  So up to 4.5 px
    max_readout_motion_px: float = 4.5
    # the change of the lattice's scale across the frame's width and height, less what
    # camera.json's lens and tilt make of it (lattice.LatticeFine.scale_gradient_per_px, from
    # the phase's curvature, phase_curvature): still views of the twin 5 ppm RMS, 99 % within
    # 14-18 ppm, at most 20 (300 benchmark frames wholly on the screen, cold and tracked);
    # through a calibrated 1 degree tilt at 50 mm (the model ~3500 ppm) at most 17, 2 degrees
    # at 100 mm at most 23 (the model's own error grows with the keystone, hence the relative
    # part); a tilt of 0.1 degree at 50 mm not in camera.json makes ~350 ppm, 0.015 degree
    # 50-60, 0.008 degree 20-40
    max_keystone_ppm: float = 40.0
    max_keystone_relative: float = 0.03
    # ... times this with a screen edge in view (the lattice's phase is perturbed along the
    # edge: views across the top or bottom edge, 190 of them, 99 % within 24 ppm, at most 33;
    # across the left or right edge, as views wholly on the screen)
    keystone_border_widening: float = 1.5
    # the share of an axis's still-frame weight that may rest on harmonics that lost their
    # calibrated depth (fusion.lost_share)
    max_lost_share: float = 0.5
    min_mask_agreement: float = 0.97  # predicted vs observed ink, away from edges
    # the lattice's scale in the frame's central quarter against the whole frame's, relative,
    # without a lens in camera.json (distortion.lattice_bend).  The 10,008 straight benchmark
    # views: at most 34.7 ppm (the view centred on the marker, which fills the central
    # quarter), 15.6 ppm at the 99.9th percentile; through k1 = 1e-4: 23-35 ppm, 3e-4: 73-94
    # ppm, so lenses from about k1 = 1.6e-4 (0.13 px in the corners) on are refused
    max_lattice_bend: float = 4.5e-5
    # bezel over less than this fraction of the view's area is not trusted to tell a view
    # from its rotated copies (symmetric_views): the ink-mask test (97 %) would not see it
    # predicted where the frame has none.  (From a view's corner depth instead, a fit 30 mm
    # off on a copy with a corner 0.8 mm off the screen, 2 % of its area, passed.)
    min_edge_fraction: float = 0.1
    # the spiral fit's own sigma (per axis) must leave the LCD pixel's integer index sure:
    # at most half a pitch over this many sigmas (a sanity bound, not a probability: the
    # coarse errors reach ~10 of these sigmas).  The paper rig (half pitch 39 um): cold fits
    # median 1.2 um, at most 4.1 um on 150 random poses, tracking fits (500 points) up to
    # 8.1 um on 30; the 4K monitor's 45-arm zone: 15-67 um, with fixes 1 and 2 pitches off
    coarse_sigmas_per_half_pitch: float = 3.0
    # how far the arms of a lattice quarter turn's near-copy of the view move across it
    # (quarter_turn_separation_mm), at least: 15-arm zone in the paper rig's view 44 um (no
    # wrong fix in 10,008 poses), 45-arm zone in the same camera's view of the 4K monitor
    # 15 um (a fix 194 mm off in 60 poses)
    min_quarter_turn_separation_mm: float = 0.030

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v < 0:
                raise ConfigError(f"limits.{f.name}", v, "a number >= 0 (math.inf turns the check off)")


DEFAULT_LIMITS = Limits()
