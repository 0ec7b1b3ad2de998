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
from dataclasses import asdict, dataclass

from .errors import ConfigError
from .pattern import ArmZone, Pattern, PatternDesign, Screen

__all__ = [
    "SCREENS",
    "PATTERN_DESIGNS",
    "screen_preset",
    "pattern_preset",
    "MATLAB_UNIT_MM",
    "Rig",
    "RIGS",
    "rig_preset",
]

# The paper's conversion (section 2.6): 640 px = 51.70 mm = 4.202453987724 Matlab units.
MATLAB_UNIT_MM = 12.30233577

SCREENS = {
    "phone": Screen(),
    "monitor-4k-27": Screen(width_px=3840, height_px=2160, pitch_mm=25.4 / 163.18, name="27-inch 4K monitor, 163 ppi"),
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
    return PatternDesign(
        a_mm=MATLAB_UNIT_MM,
        b=b,
        zones=tuple(zones),
        phase_rad=0.0,
        line_width_px=2.0,
        centre_mm=(cx, cy),
        polarity="dark-on-light",
        marker_radius_mm=1.0 * k,
    )


PATTERN_DESIGNS = {
    "default": _default_design,
    # The paper's design (a = 1 Matlab unit, b = 0.05, one arm), with the smallest marker
    # that keeps its windings drawable.
    "paper": lambda scr: PatternDesign(
        a_mm=MATLAB_UNIT_MM,
        b=0.05,
        zones=(ArmZone(1.0, 1),),
        phase_rad=0.0,
        line_width_px=2.0,
        centre_mm=_centre(scr),
        polarity="dark-on-light",
        marker_radius_mm=1.0,
    ),
}


def screen_preset(name: str) -> Screen:
    """The named screen (see ``SCREENS``).

    Parameters
    ----------
    name : str
        A key of ``SCREENS``.

    Returns
    -------
    Screen
        The screen (pixel pitch in mm, size in px).

    Raises
    ------
    ConfigError
        No screen of that name.
    """
    try:
        return SCREENS[name]
    except KeyError:
        raise ConfigError("screen", name, f"one of {', '.join(SCREENS)}") from None


def pattern_preset(name: str = "default", screen: Screen | str = "phone") -> Pattern:
    """The named pattern design drawn on the given screen.

    Parameters
    ----------
    name : str
        A key of ``PATTERN_DESIGNS``.
    screen : Screen or str
        The screen, or its name (:func:`screen_preset`).

    Returns
    -------
    Pattern
        The pattern.

    Raises
    ------
    ConfigError
        No design or screen of that name.
    """
    scr = screen_preset(screen) if isinstance(screen, str) else screen
    try:
        make = PATTERN_DESIGNS[name]
    except KeyError:
        raise ConfigError("pattern preset", name, f"one of {', '.join(PATTERN_DESIGNS)}") from None
    return Pattern(scr, make(scr))


# -- rigs: screen + camera + sensor, for the twin (docs/twin.md) ---------------------------


@dataclass(frozen=True)
class Rig:
    """A complete rig for the digital twin: panel, its emission, camera optics, sensor.

    The pattern a twin renders defines the panel geometry it uses; ``screen`` is the panel
    the rig was specified with (used by :meth:`twin` when no pattern is given).
    """

    name: str
    description: str
    screen: Screen
    screen_model: object
    camera: object
    sensor: object

    def twin(self, pattern: Pattern | None = None):
        """A :class:`spiralpos.twin.Twin` of this rig showing ``pattern`` (default design)."""
        from .twin import Twin

        pat = pattern_preset("default", self.screen) if pattern is None else pattern
        return Twin(pat, screen=self.screen_model, camera=self.camera, sensor=self.sensor)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "screen": asdict(self.screen),
            "screen_model": self.screen_model.to_dict(),
            "camera": self.camera.to_dict(),
            "sensor": self.sensor.to_dict(),
        }


def _make_rigs() -> dict:
    from .twin import CameraModel, ScreenModel, SensorModel

    phone, monitor = SCREENS["phone"], SCREENS["monitor-4k-27"]
    paper_cam = CameraModel(width_px=1280, height_px=1024, nominal_scale_mm_per_px=0.0052, blur_sigma_px=1.5)
    rigs = [
        Rig(
            "paper",
            "the paper's rig: iPhone-5-class LCD, 1.3 MP camera at 1x (5.2 um/px), mono 8-bit sensor",
            phone,
            ScreenModel(),
            paper_cam,
            SensorModel(),
        ),
        Rig(
            "paper-colour",
            "the paper's rig with a colour (Bayer RGGB) sensor, as the paper's colour-plane extraction implies",
            phone,
            ScreenModel(),
            paper_cam,
            SensorModel(colour="bayer-rggb", white_balance=(1.3, 1.0, 1.45), exposure_photons_per_px=17000.0),
        ),
        Rig(
            "monitor-4k-27",
            "27-inch 4K monitor (155.7 um pitch, 30 camera px per LCD pixel), the paper's camera",
            monitor,
            ScreenModel(fill_x=0.7, fill_y=0.85),
            paper_cam,
            SensorModel(exposure_photons_per_px=13000.0),
        ),
        Rig(
            "low-mag",
            "phone LCD seen at 0.27x (19.5 um/px, 4 camera px per LCD pixel): the lattice "
            "is barely resolved, the stripes not at all",
            phone,
            ScreenModel(),
            CameraModel(width_px=1280, height_px=1024, nominal_scale_mm_per_px=0.0195, blur_sigma_px=1.2),
            SensorModel(),
        ),
        Rig(
            "machine-vision-12bit",
            "phone LCD, 5 MP machine-vision camera (2448 x 2048, 3.45 um/px at 1x), mono 12-bit, low read noise",
            phone,
            ScreenModel(),
            CameraModel(width_px=2448, height_px=2048, nominal_scale_mm_per_px=0.00345, blur_sigma_px=1.8),
            SensorModel(
                bit_depth=12,
                full_well_e=10500.0,
                read_noise_e=2.5,
                dark_offset_dn=40.0,
                exposure_photons_per_px=16000.0,
            ),
        ),
    ]
    return {r.name: r for r in rigs}


class _LazyRigs(dict):
    """The RIGS dict, filled on first use (the twin's models are not imported with spiralpos)."""

    def _fill(self):
        if not super().__len__():
            super().update(_make_rigs())

    def __getitem__(self, k):
        self._fill()
        return super().__getitem__(k)

    def __iter__(self):
        self._fill()
        return super().__iter__()

    def __len__(self):
        self._fill()
        return super().__len__()

    def __contains__(self, k):
        self._fill()
        return super().__contains__(k)

    def keys(self):
        self._fill()
        return super().keys()

    def items(self):
        self._fill()
        return super().items()

    def values(self):
        self._fill()
        return super().values()

    def get(self, k, default=None):
        self._fill()
        return super().get(k, default)


RIGS: dict = _LazyRigs()


def rig_preset(name: str = "paper") -> Rig:
    """The named rig (see ``RIGS``).

    Parameters
    ----------
    name : str
        ``paper`` (default), ``paper-colour``, ``monitor-4k-27``, ``low-mag``,
        ``machine-vision-12bit``.

    Returns
    -------
    Rig
        The rig.

    Raises
    ------
    ConfigError
        No rig of that name.
    """
    try:
        return RIGS[name]
    except KeyError:
        raise ConfigError("rig", name, f"one of {', '.join(RIGS)}") from None
