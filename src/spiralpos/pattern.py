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

__all__ = ["Screen", "ArmZone", "PatternDesign", "Pattern", "load_pattern", "FORMAT_VERSION"]

FORMAT_NAME = "spiralpos.pattern"
FORMAT_VERSION = 1
POLARITIES = ("dark-on-light", "light-on-dark")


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
    """

    width_px: int = 1136
    height_px: int = 640
    pitch_mm: float = 25.4 / 326.0
    gamma: float = 2.2
    name: str = "phone LCD 1136 x 640, 326 ppi"

    def __post_init__(self):
        for f in ("width_px", "height_px"):
            v = getattr(self, f)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 1 <= v <= 100_000:
                raise ConfigError(f"screen.{f}", v, "an integer in 1 .. 100000")
        _finite_positive("screen.pitch_mm", self.pitch_mm)
        _finite_positive("screen.gamma", self.gamma)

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
    """A design drawn on a screen: everything needed to render it and to locate against it."""

    screen: Screen = field(default_factory=Screen)
    design: PatternDesign = field(default_factory=PatternDesign)
    png_path: Path | None = field(default=None, compare=False)

    def __post_init__(self):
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
        """The exact 8-bit framebuffer (rows, cols) at the screen's native resolution."""
        if self.png_path is not None:
            return _read_png(self.png_path, self.screen)
        from .raster import render_framebuffer

        return render_framebuffer(self)

    # -- persistence -----------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self.design)
        d["zones"] = [asdict(z) for z in self.design.zones]
        d["centre_mm"] = list(self.design.centre_mm)
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "screen": asdict(self.screen),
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
        fb = self.framebuffer
        png = out / "pattern.png"
        if not cv2.imwrite(str(png), fb):
            raise PatternFileError(f"{png}: could not write the PNG")
        d = self.to_dict()
        d["png"] = png.name
        d["png_sha256"] = hashlib.sha256(fb.tobytes()).hexdigest()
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
            design = PatternDesign(**p)
        except (KeyError, TypeError) as exc:
            raise PatternFileError(f"pattern.json is missing or has a malformed field: {exc}") from None
        return cls(screen, design, png_path)


def load_pattern(path) -> Pattern:
    """Load a pattern.json (or the directory holding it)."""
    p = Path(path)
    if p.is_dir():
        p = p / "pattern.json"
    d = read_json_object(p, "pattern.json", PatternFileError)
    png = p.parent / d["png"] if isinstance(d.get("png"), str) else None
    pat = Pattern.from_dict(d, png if png is not None and png.exists() else None)
    if pat.png_path is not None and "png_sha256" in d:
        got = hashlib.sha256(pat.framebuffer.tobytes()).hexdigest()
        if got != d["png_sha256"]:
            raise PatternFileError(f"{png}: does not match pattern.json (sha256 differs); re-render it")
    return pat


def _read_png(path: Path, screen: Screen) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise PatternFileError(f"{path}: can not read the PNG")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.shape != (screen.height_px, screen.width_px) or img.dtype != np.uint8:
        raise PatternFileError(
            f"{path}: is {img.shape} {img.dtype}, expected ({screen.height_px}, {screen.width_px}) uint8"
        )
    return img
