"""Named screens, patterns (and, from the twin, rigs) in one place.

The default pattern design, and why (figures for the default phone screen, b = 0.05):

* One arm of b = 0.05 has windings q = e^(2 pi b) - 1 = 37 % of the radius apart: beyond
  r = 17 mm the gap exceeds the 5.3 mm short side of the camera's view, and views see no
  arm at all.  Far out we want many arms: 15 arms give q = 2.1 %, 1.0 mm at the screen's
  farthest corner (50.8 mm), so a view wholly on the screen sees at least 3 arms.
* Near the centre 15 arms would be closer than the LCD can draw (5.4 LCD px at 20 mm,
  with 2 px lines).  So the spiral is drawn in zones: 1 arm from 1 mm, 5 arms from 6 mm,
  15 arms from 20 mm.  5 divides 15 and 1 divides 5, so arms run on through the zone
  boundaries; at each zone's start its arms are >= 4.7 LCD px apart.
* Inside 1 mm a solid disk (the marker): its circular edge gives the centre directly.
* No rotation about the centre maps pattern and pixel lattice onto themselves: the
  single-arm core breaks every rotation, and even the 15-arm zone's 24 degree symmetry
  shares no angle but 0 with the lattice's 90 degrees.
* Dark lines on a lit screen keep the LCD lattice (the nanometre scale) visible in most
  of every view.
"""

from __future__ import annotations

import math

from .errors import ConfigError
from .pattern import ArmZone, Pattern, PatternDesign, Screen

__all__ = ["SCREENS", "PATTERN_DESIGNS", "screen_preset", "pattern_preset", "MATLAB_UNIT_MM"]

# The paper's conversion (section 2.6): 640 px = 51.70 mm = 4.202453987724 Matlab units.
MATLAB_UNIT_MM = 12.30233577

SCREENS = {
    "phone": Screen(),
    "monitor-4k-27": Screen(width_px=3840, height_px=2160, pitch_mm=25.4 / 163.18,
                            name="27-inch 4K monitor, 163 ppi"),
}


def _centre(screen: Screen) -> tuple[float, float]:
    return (screen.width_mm / 2.0, screen.height_mm / 2.0)


# The short side of the default camera's view (1024 px at 5.2 um/px), mm; the default design
# keeps arms at most a third of it apart so that every view sees at least three.
VIEW_SHORT_SIDE_MM = 1024 * 0.0052
PHONE_PITCH_MM = 25.4 / 326.0


def _default_design(scr: Screen) -> PatternDesign:
    """The default design, laid out for the phone and rescaled to other pitches.

    Zone radii and marker scale with the LCD pitch (what is drawable is set in pixels);
    on screens larger than the phone, outer zones of three times the arms are added until
    arms at the farthest corner are at most a third of the view's short side apart.
    """
    b = 0.05
    k = scr.pitch_mm / PHONE_PITCH_MM
    zones = [ArmZone(1.0 * k, 1), ArmZone(6.0 * k, 5), ArmZone(20.0 * k, 15)]
    cx, cy = _centre(scr)
    r_far = math.hypot(cx, cy)
    while math.expm1(2 * math.pi * b / zones[-1].arms) * r_far > VIEW_SHORT_SIDE_MM / 3:
        arms = zones[-1].arms * 3
        # start where the new arms are 5.4 LCD px apart, as the 15 arms at 20 mm on the phone
        r_start = 5.4 * scr.pitch_mm * math.hypot(1, b) / math.expm1(2 * math.pi * b / arms)
        if r_start >= r_far:  # the screen is too coarse to draw more arms where needed
            break
        zones.append(ArmZone(max(r_start, zones[-1].r_min_mm + scr.pitch_mm), arms))
    return PatternDesign(a_mm=MATLAB_UNIT_MM, b=b, zones=tuple(zones), phase_rad=0.0,
                         line_width_px=2.0, centre_mm=(cx, cy), polarity="dark-on-light",
                         marker_radius_mm=1.0 * k)


PATTERN_DESIGNS = {
    "default": _default_design,
    # The paper's design (a = 1 Matlab unit, b = 0.05, one arm), with the smallest marker
    # that keeps its windings drawable.
    "paper": lambda scr: PatternDesign(
        a_mm=MATLAB_UNIT_MM, b=0.05, zones=(ArmZone(1.0, 1),), phase_rad=0.0,
        line_width_px=2.0, centre_mm=_centre(scr), polarity="dark-on-light",
        marker_radius_mm=1.0),
}


def screen_preset(name: str) -> Screen:
    try:
        return SCREENS[name]
    except KeyError:
        raise ConfigError("screen", name, f"one of {', '.join(SCREENS)}") from None


def pattern_preset(name: str = "default", screen: Screen | str = "phone") -> Pattern:
    """The named pattern design drawn on the given screen."""
    scr = screen_preset(screen) if isinstance(screen, str) else screen
    try:
        make = PATTERN_DESIGNS[name]
    except KeyError:
        raise ConfigError("pattern preset", name, f"one of {', '.join(PATTERN_DESIGNS)}") from None
    return Pattern(scr, make(scr))
