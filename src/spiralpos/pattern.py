"""The screen and the pattern shown on it: descriptions, validation and pattern.json.

Coordinates are the screen frame of the design notes: millimetres, origin at the
top-left corner of the top-left LCD pixel, x right along columns, y down along rows;
LCD pixel (row i, column j) has its centre at ((j + 0.5) p, (i + 0.5) p).

The spiral is drawn in zones of increasing radius, each with its own number of arms, so
that arms stay drawable near the centre (where one arm's windings are already close) and
dense enough far out (where they would drift further apart than the camera's view):
see :mod:`spiralpos.presets` for the default design and docs/pattern.md for the reasons.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .errors import ConfigError, PatternFileError
from .geometry import MAX_B, LogSpiral
from .jsonfile import read_json_object

__all__ = [
    "Screen",
    "ArmZone",
    "PatternDesign",
    "Pattern",
    "load_pattern",
    "FORMAT_VERSION",
    "PRIMARIES",
    "SUBPIXEL_LAYOUTS",
]

FORMAT_NAME = "spiralpos.pattern"
FORMAT_VERSION = 1
POLARITIES = ("dark-on-light", "light-on-dark")
# what the framebuffer drives: all three primaries (white), or one alone
PRIMARIES = ("white", "red", "green", "blue")
# the primary's channel in an RGB triple (0 R, 1 G, 2 B); white drives all three
PRIMARY_CHANNEL = {"red": 0, "green": 1, "blue": 2}
# where each primary's sub-pixel sits in an LCD pixel, relative to the pixel's centre, in
# pitches (x, y), by the panel's sub-pixel layout.  rgb-stripe: three vertical stripes
# R, G, B from left to right, each a third of the pixel wide (phones' IPS panels, most
# monitors).  White has no fixed centroid: its light's centroid depends on how the camera
# weighs the primaries.
SUBPIXEL_LAYOUTS = {
    "rgb-stripe": {"red": (-1.0 / 3.0, 0.0), "green": (0.0, 0.0), "blue": (1.0 / 3.0, 0.0)},
}


def _finite_positive(field_name: str, value) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(field_name, value, "a finite number > 0")


@dataclass(frozen=True)
class Screen:
    """An LCD panel: its pixel grid, pitch and display gamma.

    Parameters
    ----------
    width_px, height_px : int
        Native resolution (columns, rows).
    pitch_mm : float
        Centre-to-centre distance of LCD pixels, mm (square pixels).
    gamma : float
        Display gamma: emitted light is proportional to (framebuffer / 255) ** gamma.
    name : str
        Free text for reports.
    subpixel_layout : str
        The panel's sub-pixel layout, a key of ``SUBPIXEL_LAYOUTS``: ``"rgb-stripe"``
        (vertical R, G, B stripes left to right).  It says where a single-primary
        pattern's light sits in each pixel (:meth:`subpixel_centre`).
    """

    width_px: int = 1136
    height_px: int = 640
    pitch_mm: float = 25.4 / 326.0
    gamma: float = 2.2
    name: str = "phone LCD 1136 x 640, 326 ppi"
    subpixel_layout: str = "rgb-stripe"

    def __post_init__(self):
        for f in ("width_px", "height_px"):
            v = getattr(self, f)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 1 <= v <= 100_000:
                raise ConfigError(f"screen.{f}", v, "an integer in 1 .. 100000")
        _finite_positive("screen.pitch_mm", self.pitch_mm)
        _finite_positive("screen.gamma", self.gamma)
        if self.subpixel_layout not in SUBPIXEL_LAYOUTS:
            raise ConfigError("screen.subpixel_layout", self.subpixel_layout, f"one of {', '.join(SUBPIXEL_LAYOUTS)}")

    def subpixel_centre(self, primary: str) -> tuple[float, float] | None:
        """Centre of ``primary``'s sub-pixel relative to the pixel's centre, in pitches
        (x, y), by the panel's layout; None for white (no fixed centroid)."""
        if primary not in PRIMARIES:
            raise ConfigError("pattern.primary", primary, f"one of {', '.join(PRIMARIES)}")
        return SUBPIXEL_LAYOUTS[self.subpixel_layout].get(primary)

    @property
    def width_mm(self) -> float:
        return self.width_px * self.pitch_mm

    @property
    def height_mm(self) -> float:
        return self.height_px * self.pitch_mm

    def pixel_centre_mm(self, row, col) -> np.ndarray:
        """Screen coordinates (x, y) in mm of the centre of LCD pixel (row, col)."""
        return np.stack(
            [(np.asarray(col, float) + 0.5) * self.pitch_mm, (np.asarray(row, float) + 0.5) * self.pitch_mm], axis=-1
        )

    def contains_mm(self, x_mm, y_mm):
        """True where the screen point lies on the active area."""
        x = np.asarray(x_mm, float)
        y = np.asarray(y_mm, float)
        return (x >= 0) & (x < self.width_mm) & (y >= 0) & (y < self.height_mm)

    @classmethod
    def from_ppi(cls, width_px: int, height_px: int, ppi: float, **kw) -> Screen:
        _finite_positive("screen.ppi", ppi)
        return cls(width_px=width_px, height_px=height_px, pitch_mm=25.4 / ppi, **kw)


@dataclass(frozen=True)
class ArmZone:
    """From radius ``r_min_mm`` outwards (to the next zone) the spiral has ``arms`` arms."""

    r_min_mm: float
    arms: int


@dataclass(frozen=True)
class PatternDesign:
    """A multi-zone logarithmic spiral drawn as lines of constant width.

    Parameters
    ----------
    a_mm, b, phase_rad : float
        Spiral r = a e^(b t); arm k of a zone with N arms is at polar angle
        t + phase + 2 pi k / N (angles measured from +x towards +y, i.e. clockwise on the
        screen since y points down).
    zones : tuple of ArmZone
        Increasing ``r_min_mm``; the first starts at the marker's edge.  When each zone's
        arm count divides the next one, arms run on continuously across zone boundaries.
    line_width_px : float
        Width of the drawn lines, perpendicular to the arm, in LCD pixels.
    centre_mm : (float, float)
        Spiral centre in screen coordinates, mm.
    polarity : str
        ``"dark-on-light"`` (dark lines on a lit screen: the LCD lattice stays visible in
        most of a view) or ``"light-on-dark"``.
    marker_radius_mm : float
        Radius of the solid central disk, drawn in line colour, where arms would be too
        dense for the LCD; 0 for none.
    """

    a_mm: float = 12.30233577
    b: float = 0.05
    zones: tuple[ArmZone, ...] = (ArmZone(1.0, 1),)
    phase_rad: float = 0.0
    line_width_px: float = 2.0
    centre_mm: tuple[float, float] = (44.2552, 24.9325)
    polarity: str = "dark-on-light"
    marker_radius_mm: float = 1.0

    def __post_init__(self):
        _finite_positive("pattern.a_mm", self.a_mm)
        if not (isinstance(self.b, (int, float)) and math.isfinite(self.b) and 0 < self.b <= MAX_B):
            raise ConfigError("pattern.b", self.b, f"in (0, {MAX_B:g}]")
        _finite_positive("pattern.line_width_px", self.line_width_px)
        if not math.isfinite(self.phase_rad):
            raise ConfigError("pattern.phase_rad", self.phase_rad, "finite")
        if self.polarity not in POLARITIES:
            raise ConfigError("pattern.polarity", self.polarity, f"one of {', '.join(POLARITIES)}")
        if not (math.isfinite(self.marker_radius_mm) and self.marker_radius_mm >= 0):
            raise ConfigError("pattern.marker_radius_mm", self.marker_radius_mm, "a finite number >= 0")
        if len(self.centre_mm) != 2 or not all(math.isfinite(c) for c in self.centre_mm):
            raise ConfigError("pattern.centre_mm", self.centre_mm, "two finite numbers")
        if not self.zones:
            raise ConfigError("pattern.zones", self.zones, "at least one zone")
        last = -1.0
        for i, z in enumerate(self.zones):
            if not isinstance(z.arms, (int, np.integer)) or isinstance(z.arms, bool) or z.arms < 1:
                raise ConfigError(f"pattern.zones[{i}].arms", z.arms, "an integer >= 1")
            if not (math.isfinite(z.r_min_mm) and z.r_min_mm > last):
                raise ConfigError(
                    f"pattern.zones[{i}].r_min_mm",
                    z.r_min_mm,
                    f"finite and > {max(last, 0.0)} (zones in increasing radius)",
                )
            last = z.r_min_mm
        if self.zones[0].r_min_mm < self.marker_radius_mm - 1e-12:
            raise ConfigError(
                "pattern.zones[0].r_min_mm", self.zones[0].r_min_mm, f">= marker_radius_mm = {self.marker_radius_mm}"
            )

    @property
    def arms(self) -> int:
        """Number of arms of the outermost zone."""
        return self.zones[-1].arms

    def spiral(self, zone: int) -> LogSpiral:
        """The :class:`LogSpiral` drawn in zone ``zone``."""
        return LogSpiral(self.a_mm, self.b, self.zones[zone].arms, self.phase_rad, tuple(self.centre_mm))

    def zone_index(self, r_mm) -> np.ndarray:
        """Index of the zone that radius ``r_mm`` falls in (0 also inside the marker)."""
        edges = np.array([z.r_min_mm for z in self.zones[1:]])
        return np.searchsorted(edges, np.asarray(r_mm, float), side="right")

    @property
    def boundary_radii_mm(self) -> tuple[float, ...]:
        """Radii where the drawing changes abruptly: marker edge and zone starts."""
        radii = {z.r_min_mm for z in self.zones}
        if self.marker_radius_mm > 0:
            radii.add(self.marker_radius_mm)
        return tuple(sorted(r for r in radii if r > 0))


@dataclass(frozen=True)
class Pattern:
    """A design drawn on a screen: everything needed to render it and to locate against it.

    Parameters
    ----------
    screen : Screen
        The panel.
    design : PatternDesign
        The spiral.
    png_path : Path or None
        The pattern.png it was read from (None: rendered on demand).
    primary : str
        What the framebuffer drives, one of ``PRIMARIES``: ``"white"`` (all three
        primaries, the default) or ``"red"``, ``"green"``, ``"blue"`` alone, the others
        dark.  A single primary's light sits at its sub-pixel's centre whatever the
        camera's colour response (:meth:`Screen.subpixel_centre`): a reference the
        locator needs no calibration for.
    """

    screen: Screen = field(default_factory=Screen)
    design: PatternDesign = field(default_factory=PatternDesign)
    png_path: Path | None = field(default=None, compare=False)
    primary: str = "white"

    def __post_init__(self):
        if self.primary not in PRIMARIES:
            raise ConfigError("pattern.primary", self.primary, f"one of {', '.join(PRIMARIES)}")
        cx, cy = self.design.centre_mm
        if not (0 <= cx <= self.screen.width_mm and 0 <= cy <= self.screen.height_mm):
            raise ConfigError(
                "pattern.centre_mm",
                tuple(self.design.centre_mm),
                f"on the screen: x in 0 .. {self.screen.width_mm:.4f}, y in 0 .. {self.screen.height_mm:.4f} mm",
            )
        p = self.screen.pitch_mm
        for i, z in enumerate(self.design.zones):
            # drawable: at least two unlit-by-the-line pixels between neighbouring lines
            spacing_px = self.design.spiral(i).radial_spacing_mm(z.r_min_mm) / math.hypot(1, self.design.b) / p
            need = self.design.line_width_px + 2.0
            if spacing_px < need - 1e-9:
                q = self.design.spiral(i).spacing_ratio  # 0 when b underflows (subnormal b)
                r_ok = need * p * math.hypot(1, self.design.b) / q if q > 0 else math.inf
                raise ConfigError(
                    f"pattern.zones[{i}].r_min_mm",
                    z.r_min_mm,
                    f">= {r_ok:.4f} mm so that {z.arms} arm(s) are at least {need:g} LCD px apart (line width + 2 px)",
                )

    @cached_property
    def framebuffer(self) -> np.ndarray:
        """The exact 8-bit framebuffer (rows, cols) at the screen's native resolution: the
        level of every primary the pattern drives (the others are 0)."""
        if self.png_path is not None:
            img = self.display_image
            return img if img.ndim == 2 else np.ascontiguousarray(img[:, :, 2 - PRIMARY_CHANNEL[self.primary]])
        from .raster import render_framebuffer

        return render_framebuffer(self)

    @property
    def single_primary(self) -> bool:
        """Whether the pattern drives one primary alone (not white)."""
        return self.primary != "white"

    @cached_property
    def display_image(self) -> np.ndarray:
        """What pattern.png holds, as OpenCV reads it: the framebuffer itself (rows, cols)
        for white, else (rows, cols, 3) BGR with the framebuffer in the primary's channel
        and 0 in the others: the image a display shows pixel for pixel."""
        if self.png_path is not None:
            return _read_png(self.png_path, self.screen, self.primary)
        fb = self.framebuffer
        if not self.single_primary:
            return fb
        img = np.zeros(fb.shape + (3,), np.uint8)
        img[:, :, 2 - PRIMARY_CHANNEL[self.primary]] = fb
        return img

    @property
    def display_sha256(self) -> str:
        """SHA-256 of :attr:`display_image`'s pixels (pattern.json's ``png_sha256``; for white
        that of the framebuffer, as before single-primary patterns existed)."""
        return hashlib.sha256(self.display_image.tobytes()).hexdigest()

    # -- persistence -----------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self.design)
        d["zones"] = [asdict(z) for z in self.design.zones]
        d["centre_mm"] = list(self.design.centre_mm)
        screen = asdict(self.screen)
        if self.single_primary or self.screen.subpixel_layout != Screen.subpixel_layout:
            d["primary"] = self.primary
        else:
            # a white pattern on the default panel: pattern.json (and frame.json) as before
            # single-primary patterns existed, which every version reads as white
            del screen["subpixel_layout"]
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "screen": screen,
            "pattern": d,
            "conventions": "screen frame: mm, origin top-left corner of pixel (0,0), x right, y down; "
            "pixel (i,j) centre at ((j+0.5)p, (i+0.5)p); framebuffer encodes the "
            "exact covered area in linear light through the screen gamma",
        }

    def save(self, out_dir) -> Path:
        """Write ``pattern.png`` and ``pattern.json`` into ``out_dir``; return the json path."""
        import cv2

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        img = self.display_image
        png = out / "pattern.png"
        if not cv2.imwrite(str(png), img):
            raise PatternFileError(f"{png}: could not write the PNG")
        d = self.to_dict()
        d["png"] = png.name
        d["png_sha256"] = self.display_sha256
        js = out / "pattern.json"
        js.write_text(json.dumps(d, indent=2) + "\n")
        return js

    @classmethod
    def from_dict(cls, d: dict, png_path: Path | None = None) -> Pattern:
        try:
            if d.get("format") != FORMAT_NAME:
                raise PatternFileError(f"format = {d.get('format')!r}: must be {FORMAT_NAME!r}")
            if d.get("format_version") != FORMAT_VERSION:
                raise PatternFileError(
                    f"format_version = {d.get('format_version')!r}: this spiralpos reads version {FORMAT_VERSION}"
                )
            screen = Screen(**d["screen"])
            p = dict(d["pattern"])
            p["zones"] = tuple(ArmZone(float(z["r_min_mm"]), int(z["arms"])) for z in p["zones"])
            p["centre_mm"] = tuple(float(c) for c in p["centre_mm"])
            primary = p.pop("primary", "white")  # written since single-primary patterns exist
            design = PatternDesign(**p)
        except (KeyError, TypeError) as exc:
            raise PatternFileError(f"pattern.json is missing or has a malformed field: {exc}") from None
        return cls(screen, design, png_path, primary)


def load_pattern(path) -> Pattern:
    """Load a pattern.json (or the directory holding it).

    Parameters
    ----------
    path : str or PathLike
        The pattern.json, or its directory.

    Returns
    -------
    Pattern
        The pattern, its pattern.png (if beside it) checked against the recorded SHA-256.

    Raises
    ------
    PatternFileError
        Another format or version, a malformed field, or a PNG that does not match.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "pattern.json"
    d = read_json_object(p, "pattern.json", PatternFileError)
    png = p.parent / d["png"] if isinstance(d.get("png"), str) else None
    pat = Pattern.from_dict(d, png if png is not None and png.exists() else None)
    if pat.png_path is not None and "png_sha256" in d:
        got = pat.display_sha256
        if got != d["png_sha256"]:
            raise PatternFileError(f"{png}: does not match pattern.json (sha256 differs); re-render it")
    return pat


def _read_png(path: Path, screen: Screen, primary: str = "white") -> np.ndarray:
    """pattern.png as OpenCV reads it: (rows, cols) for white, (rows, cols, 3) BGR with the
    primary's channel alone lit for a single-primary pattern."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise PatternFileError(f"{path}: can not read the PNG")
    if primary != "white":
        rows, cols = screen.height_px, screen.width_px
        if img.shape != (rows, cols, 3) or img.dtype != np.uint8:
            raise PatternFileError(f"{path}: is {img.shape} {img.dtype}, expected ({rows}, {cols}, 3) uint8 RGB")
        others = [c for c in range(3) if c != 2 - PRIMARY_CHANNEL[primary]]
        if img[:, :, others].any():
            raise PatternFileError(f"{path}: lights primaries other than {primary} (pattern.json says {primary} alone)")
        return img
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.shape != (screen.height_px, screen.width_px) or img.dtype != np.uint8:
        raise PatternFileError(
            f"{path}: is {img.shape} {img.dtype}, expected ({screen.height_px}, {screen.width_px}) uint8"
        )
    return img
