"""What the locator knows about the camera: CameraInfo and camera.json.

The lattice offset.  The fine position comes from the phase of the LCD lattice, which
marks the centroid of each LCD pixel's light *as this camera sees it*.  With RGB stripes
and a sensor that weighs the three primaries unequally (a mono sensor, say 0.9 / 1 / 0.7),
that centroid sits off the pixel centre by a fraction of the pitch (about 2 um): a fixed
property of the screen-camera pair, calibrated once (:func:`calibrate_lattice_offset`, on
frames at known positions) and stored here.  A colour camera's green plane sees the
centred green stripe alone, and its offset is close to zero.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError, SpiralposError

__all__ = ["CameraInfo", "load_camera", "COLOURS", "calibrate_lattice_offset"]

COLOURS = ("auto", "mono", "bgr")
FORMAT_NAME = "spiralpos.camera"


@dataclass(frozen=True)
class CameraInfo:
    """Prior knowledge about the camera.

    Parameters
    ----------
    scale_mm_per_px : float or None
        Nominal object-space pixel size, mm.  Sets the lattice search range and is the
        scale of the spiral-only fallback.  None: search every lattice period from
        ``min_period_px`` to ``max_period_px``.
    scale_tolerance : float
        Relative uncertainty of the nominal scale (1 sigma is a third of it); the
        lattice is searched within it.
    colour : str
        ``"auto"`` (from the frame's shape), ``"mono"`` or ``"bgr"``.
    lattice_offset_mm : (float, float)
        Centroid of an LCD pixel's light, as this camera sees it, minus the pixel centre,
        screen frame, mm.
    lattice_offset_sigma_mm : (float, float)
        Uncertainty of that calibration, mm (added to the fix's covariance).
    min_period_px, max_period_px : float
        Lattice search range without a nominal scale.
    name : str
        Free text.
    """

    scale_mm_per_px: float | None = None
    scale_tolerance: float = 0.15
    colour: str = "auto"
    lattice_offset_mm: tuple[float, float] = (0.0, 0.0)
    lattice_offset_sigma_mm: tuple[float, float] = (0.0, 0.0)
    min_period_px: float = 4.0
    max_period_px: float = 40.0
    name: str = ""

    def __post_init__(self):
        if self.scale_mm_per_px is not None and not (
                isinstance(self.scale_mm_per_px, (int, float)) and math.isfinite(self.scale_mm_per_px)
                and self.scale_mm_per_px > 0):
            raise ConfigError("camera.scale_mm_per_px", self.scale_mm_per_px, "None or a finite number > 0")
        if not (isinstance(self.scale_tolerance, (int, float)) and 0 < self.scale_tolerance < 0.9):
            raise ConfigError("camera.scale_tolerance", self.scale_tolerance, "a number in (0, 0.9)")
        if self.colour not in COLOURS:
            raise ConfigError("camera.colour", self.colour, f"one of {', '.join(COLOURS)}")
        for f in ("lattice_offset_mm", "lattice_offset_sigma_mm"):
            v = getattr(self, f)
            if len(v) != 2 or not all(isinstance(c, (int, float)) and math.isfinite(c) for c in v):
                raise ConfigError(f"camera.{f}", v, "two finite numbers")
            object.__setattr__(self, f, (float(v[0]), float(v[1])))
        if not (0 < self.min_period_px < self.max_period_px):
            raise ConfigError("camera.min_period_px", self.min_period_px, f"> 0 and < max_period_px")

    def period_range_px(self, pitch_mm: float) -> tuple[float, float]:
        """Lattice periods to search, camera px."""
        if self.scale_mm_per_px is None:
            return (self.min_period_px, self.max_period_px)
        nom = pitch_mm / self.scale_mm_per_px
        return (nom / (1.0 + self.scale_tolerance), nom / (1.0 - self.scale_tolerance))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lattice_offset_mm"] = list(self.lattice_offset_mm)
        d["lattice_offset_sigma_mm"] = list(self.lattice_offset_sigma_mm)
        return {"format": FORMAT_NAME, "format_version": 1, "camera": d}

    def save(self, path) -> Path:
        p = Path(path)
        p.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return p

    @classmethod
    def from_dict(cls, d: dict) -> "CameraInfo":
        if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
            raise SpiralposError(f"not a camera.json (format must be {FORMAT_NAME!r})")
        c = d.get("camera")
        if not isinstance(c, dict):
            raise SpiralposError("camera.json: missing the 'camera' object")
        known = set(cls.__dataclass_fields__)
        extra = set(c) - known
        if extra:
            raise ConfigError("camera", sorted(extra)[0], f"one of the fields {', '.join(sorted(known))}")
        kw = dict(c)
        for f in ("lattice_offset_mm", "lattice_offset_sigma_mm"):
            if f in kw:
                kw[f] = tuple(kw[f])
        try:
            return cls(**kw)
        except TypeError as exc:
            raise SpiralposError(f"camera.json: {exc}") from None


def load_camera(path) -> CameraInfo:
    """Read a camera.json written by :meth:`CameraInfo.save`."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
    except OSError as exc:
        raise SpiralposError(f"{p}: can not read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SpiralposError(f"{p}: not a camera.json ({exc})") from None
    return CameraInfo.from_dict(d)


def calibrate_lattice_offset(fixes, true_xy_mm, pitch_mm: float):
    """Lattice offset from fixes at known positions.

    Parameters
    ----------
    fixes : sequence of Fix
        Fixes made with a zero lattice offset.
    true_xy_mm : array (n, 2)
        True positions of those frames (from a reference: a twin, an interferometer).
    pitch_mm : float
        LCD pitch.

    Returns
    -------
    (offset_mm (2,), sigma_mm (2,))
        Mean of true minus measured, wrapped to +-pitch/2, and its standard error.
    """
    ok = [i for i, f in enumerate(fixes) if f.ok]
    if len(ok) < 2:
        raise SpiralposError("calibrate_lattice_offset: need at least two ok fixes")
    meas = np.array([[fixes[i].x_mm, fixes[i].y_mm] for i in ok])
    true = np.asarray(true_xy_mm, float)[ok]
    d = true - meas
    d = (d + pitch_mm / 2) % pitch_mm - pitch_mm / 2
    return d.mean(axis=0), d.std(axis=0, ddof=1) / math.sqrt(len(ok))
