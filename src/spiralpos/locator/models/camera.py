"""What the locator knows about the camera: :class:`CameraInfo` and camera.json.

A model is data: :func:`spiralpos.calibration.calibrate_camera` writes one, the locator
only reads it.  The lattice offset (``lattice_offset_mm``) is the centroid of an LCD
pixel's light as this camera sees it minus the pixel's centre: with RGB stripes and a
sensor that weighs the primaries unequally it sits a few micrometres off (a constant of
the screen-camera pair).  A colour camera's green plane sees the centred green stripe
alone, and its offset is close to zero.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ConfigError, SpiralposError
from ...jsonfile import read_json_object, write_json_atomic
from .lens import check_coefficients
from .screen_response import ScreenResponse

__all__ = [
    "CameraInfo",
    "LatticeOffsets",
    "LensModel",
    "Projection",
    "Readout",
    "RotationPrior",
    "load_camera",
    "COLOURS",
    "FORMAT_VERSION",
]

COLOURS = ("auto", "mono", "bgr")
FORMAT_NAME = "spiralpos.camera"
FORMAT_VERSION = 2  # 1: every field flat (still read); 2: the records nested
UNCALIBRATED_SIGMA_PITCH = 1.0 / 8.0


_NAN2 = (math.nan, math.nan)
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class LatticeOffsets:
    """Where this camera sees each LCD pixel's light, and how deep its lattice is.

    Parameters
    ----------
    offset_mm : (float, float)
        Centroid of an LCD pixel's light, as this camera sees it, minus the pixel centre,
        screen frame, mm (the lattice's fundamental).
    offset_sigma_mm : (float, float)
        Uncertainty of that calibration, mm (added to the fix's covariance).  NaN (the
        default: not calibrated) stands for ``UNCALIBRATED_SIGMA_PITCH`` of the pitch, the
        size of the offset that unequal stripe weights can cause (about 9 um for the
        default twin's mono sensor), so an uncalibrated fix is honest, not precise.
    harmonic_offsets_mm : ((float, float), (float, float))
        The same for the lattice's 2nd and 3rd harmonics ((x2, x3), (y2, y3)), mm; NaN
        (null in camera.json) where not calibrated: then that harmonic is not used and
        the fine position rests on the fundamental alone.
    scatter_mm : ((float, float, float), (float, float, float))
        Pose-to-pose scatter of each harmonic's offset seen in the calibration
        ((x1, x2, x3), (y1, y2, y3)), mm: a harmonic's systematic floor.  A weak
        harmonic made of nearly cancelling sub-pixels (the fundamental across RGB
        stripes) is perturbed by the lines' edges through the optics far more than its
        noise says; the fusion weighs it by this floor.  NaN: a default floor.
    harmonic_offset_sigma_mm : ((float, float, float), (float, float, float))
        Standard errors of every harmonic's offset ((x1, x2, x3), (y1, y2, y3)), mm; NaN
        where not calibrated.
    contrast : ((float, float, float), (float, float, float))
        Each harmonic's modulation depth (amplitude over the lit level) in the
        calibration's frames ((x1, x2, x3), (y1, y2, y3)), their median.  A frame whose
        harmonic has lost much of it (motion blur during the exposure, defocus) has that
        harmonic's ``scatter_mm`` floor raised by (loss / 1.5)^2
        (:func:`~spiralpos.locator.fusion.floor_factors`), and an axis that rests on
        harmonics that lost most of it has no fix
        (:func:`~spiralpos.locator.fusion.lost_share`).  NaN: neither.
    """

    offset_mm: tuple[float, float] = (0.0, 0.0)
    offset_sigma_mm: tuple[float, float] = _NAN2
    harmonic_offsets_mm: tuple[tuple[float, float], tuple[float, float]] = (_NAN2, _NAN2)
    scatter_mm: tuple[tuple[float, float, float], tuple[float, float, float]] = (_NAN3, _NAN3)
    harmonic_offset_sigma_mm: tuple[tuple[float, float, float], tuple[float, float, float]] = (_NAN3, _NAN3)
    contrast: tuple[tuple[float, float, float], tuple[float, float, float]] = (_NAN3, _NAN3)

    def __post_init__(self):
        for f in ("offset_mm", "offset_sigma_mm"):
            v = getattr(self, f)
            v = tuple(math.nan if c is None else c for c in v)
            if len(v) != 2 or not all(
                isinstance(c, (int, float)) and (math.isfinite(c) or f.endswith("sigma_mm")) for c in v
            ):
                raise ConfigError(f"camera.lattice.{f}", v, "two finite numbers")
            object.__setattr__(self, f, (float(v[0]), float(v[1])))
        x3 = "((x1, x2, x3), (y1, y2, y3))"
        for name, shape_text, ncols, valid, valid_text in (
            ("harmonic_offsets_mm", "((x2, x3), (y2, y3))", 2, None, None),
            ("scatter_mm", x3, 3, None, None),
            ("harmonic_offset_sigma_mm", x3, 3, lambda v: not v < 0, "numbers >= 0 or null"),
            ("contrast", x3, 3, lambda v: 0 < v < math.inf, "finite numbers > 0 or null"),
        ):
            object.__setattr__(
                self,
                name,
                _per_axis_table(f"lattice.{name}", getattr(self, name), shape_text, ncols, valid, valid_text),
            )


@dataclass(frozen=True)
class LensModel:
    """The lens's distortion (:mod:`spiralpos.locator.models.lens`: the pixel at offset d from
    the frame centre sees what an ideal lens images at d (1 + k1 rho^2 + k2 rho^4) plus the
    tangential terms, rho = ``|d - c|`` over half the frame's diagonal).

    Parameters
    ----------
    k1, k2 : float
        Radial coefficients (0: none), from
        :func:`~spiralpos.calibration.lens.calibrate_distortion`.
    centre_px : (float, float)
        The distortion's centre from the frame centre (u', v'), px: a lens is rarely
        centred on the sensor.
    centre_sigma_px : float
        Its calibration's uncertainty (the larger axis's), px: the fixes' position variance
        takes it (:data:`~spiralpos.locator.uncertainty.CENTRE_SYSTEMATIC_MM`).
    covariance : ((float, float), (float, float))
        Covariance of the calibration's (k1, k2): the fixes' scale variance takes it
        (:func:`~spiralpos.locator.uncertainty.lens_scale_variance`).
    tangential : (float, float)
        The tangential (decentring) terms (p1, p2), from the same calibration.  0: none.
    tangential_sigma : (float, float)
        Their standard errors: the fixes' position variance takes them
        (:func:`~spiralpos.locator.uncertainty.tangential_variance_mm2`).
    """

    k1: float = 0.0
    k2: float = 0.0
    centre_px: tuple[float, float] = (0.0, 0.0)
    centre_sigma_px: float = 0.0
    covariance: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    tangential: tuple[float, float] = (0.0, 0.0)
    tangential_sigma: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        k1, k2 = check_coefficients(self.k1, self.k2, "camera.lens")
        object.__setattr__(self, "k1", k1)
        object.__setattr__(self, "k2", k2)
        try:
            cen = tuple(float(v) for v in self.centre_px)
        except (TypeError, ValueError):
            cen = ()
        if len(cen) != 2 or not all(math.isfinite(v) and abs(v) <= 20000 for v in cen):
            raise ConfigError("camera.lens.centre_px", self.centre_px, "two finite numbers, px")
        object.__setattr__(self, "centre_px", cen)
        v = self.centre_sigma_px
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0.0 <= v <= 1000.0):
            raise ConfigError("camera.lens.centre_sigma_px", v, "a number in 0 .. 1000 px")
        object.__setattr__(self, "centre_sigma_px", float(v))
        try:
            dc = np.array(self.covariance, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError("camera.lens.covariance", self.covariance, "a 2 x 2 covariance matrix") from None
        if (
            dc.shape != (2, 2)
            or not np.all(np.isfinite(dc))
            or np.any(np.diag(dc) < 0)
            or abs(dc[0, 1] - dc[1, 0]) > 1e-9 * max(float(np.abs(dc).max()), 1e-300)
        ):
            raise ConfigError(
                "camera.lens.covariance",
                self.covariance,
                "a finite, symmetric 2 x 2 matrix with a non-negative diagonal",
            )
        object.__setattr__(self, "covariance", tuple(tuple(float(v) for v in r) for r in dc))
        for f, n, lim, what in (
            ("tangential", 2, 0.05, "two numbers in -0.05 .. 0.05"),
            ("tangential_sigma", 2, math.inf, "two finite numbers >= 0"),
        ):
            object.__setattr__(
                self, f, _numbers(f"lens.{f}", getattr(self, f), n, lim, what, non_negative=f.endswith("sigma"))
            )

    @property
    def distorted(self) -> bool:
        """Whether the lens distorts at all (any coefficient not zero)."""
        return self.k1 != 0.0 or self.k2 != 0.0 or any(v != 0.0 for v in self.tangential)


@dataclass(frozen=True)
class Projection:
    """The view's projection: a camera tilted against the screen sees, in the pose's frame,
    X = (I + N) x / (1 + p . x), N = [[a, s], [s, -a]] (:mod:`spiralpos.locator.models.lens`).

    Parameters
    ----------
    stretch : (float, float)
        (a, s), the view's stretch.  0: square.
    keystone_per_px : (float, float)
        p, per px: the keystone of a lens at a finite distance (tilt over the distance in
        object-space px).  0: none (or a telecentric lens).
    sigma : (float, float, float, float)
        Standard errors of (a, s, p_u, p_v) from their calibration: the fixes' position
        variance takes them (:func:`~spiralpos.locator.uncertainty.projection_variance_mm2`).
    """

    stretch: tuple[float, float] = (0.0, 0.0)
    keystone_per_px: tuple[float, float] = (0.0, 0.0)
    sigma: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        for f, n, lim, what in (
            ("stretch", 2, 0.05, "two numbers in -0.05 .. 0.05"),
            ("keystone_per_px", 2, 1e-3, "two numbers in -1e-3 .. 1e-3 per px"),
            ("sigma", 4, math.inf, "four finite numbers >= 0"),
        ):
            object.__setattr__(
                self, f, _numbers(f"projection.{f}", getattr(self, f), n, lim, what, non_negative=f.endswith("sigma"))
            )

    @property
    def projected(self) -> bool:
        """Whether the view is tilted at all."""
        return any(v != 0.0 for v in self.stretch + self.keystone_per_px)


@dataclass(frozen=True)
class Readout:
    """How the camera reads its rows.

    Parameters
    ----------
    rolling_shutter : bool
        The camera reads its rows out one after another, top row first (most cheap
        cameras): the lattice is then refined as the centre row saw it, whatever the view
        did during the readout (:mod:`spiralpos.locator.lattice.readout`), and each fix says
        how far the image moved during the readout.  False (the default): a global
        shutter, and a lattice that is not square is refused.
    """

    rolling_shutter: bool = False

    def __post_init__(self):
        if not isinstance(self.rolling_shutter, bool):
            raise ConfigError("camera.readout.rolling_shutter", self.rolling_shutter, "true or false")


@dataclass(frozen=True)
class RotationPrior:
    """The camera's rotation on the screen where the rig fixes it, for the spiral-only fallback.

    Without the lattice's direction a view of an N-arm zone looks the same at N rotations
    about the spiral centre, and only a known rotation tells them apart.  Fixes with the
    lattice do not use it.

    Parameters
    ----------
    rotation_rad : float or None
        theta (the pose's rotation, screen frame), rad.  None (the default): not known.
    tolerance_rad : float
        How far the true rotation may be from ``rotation_rad`` (a bound, not a sigma);
        below half the symmetry angle (12 degrees for the default pattern's 15 arms).
    """

    rotation_rad: float | None = None
    tolerance_rad: float = 0.05

    def __post_init__(self):
        if self.rotation_rad is not None and (
            isinstance(self.rotation_rad, bool)
            or not isinstance(self.rotation_rad, (int, float))
            or not math.isfinite(self.rotation_rad)
        ):
            raise ConfigError("camera.rotation.rotation_rad", self.rotation_rad, "None or a finite number, rad")
        v = self.tolerance_rad
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v <= 1.0):
            raise ConfigError("camera.rotation.tolerance_rad", v, "a number in (0, 1] rad")


# camera.json format 1 kept every field flat; format 2 nests them in the records above.
# Format 1's names, record by record, so that old files still load.
_FLAT_V1 = {
    "lattice_offset_mm": ("lattice", "offset_mm"),
    "lattice_offset_sigma_mm": ("lattice", "offset_sigma_mm"),
    "harmonic_offsets_mm": ("lattice", "harmonic_offsets_mm"),
    "lattice_scatter_mm": ("lattice", "scatter_mm"),
    "harmonic_offset_sigma_mm": ("lattice", "harmonic_offset_sigma_mm"),
    "harmonic_contrast": ("lattice", "contrast"),
    "distortion_k1": ("lens", "k1"),
    "distortion_k2": ("lens", "k2"),
    "distortion_centre_px": ("lens", "centre_px"),
    "distortion_centre_sigma_px": ("lens", "centre_sigma_px"),
    "distortion_covariance": ("lens", "covariance"),
    "distortion_tangential": ("lens", "tangential"),
    "distortion_tangential_sigma": ("lens", "tangential_sigma"),
    "projection_stretch": ("projection", "stretch"),
    "projection_keystone_per_px": ("projection", "keystone_per_px"),
    "projection_sigma": ("projection", "sigma"),
    "rolling_shutter": ("readout", "rolling_shutter"),
    "rotation_rad": ("rotation", "rotation_rad"),
    "rotation_tolerance_rad": ("rotation", "tolerance_rad"),
}
_RECORDS = {
    "lattice": LatticeOffsets,
    "lens": LensModel,
    "projection": Projection,
    "readout": Readout,
    "rotation": RotationPrior,
}


@dataclass(frozen=True)
class CameraInfo:
    """Prior knowledge about the camera: a few numbers and five small records.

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
    min_period_px, max_period_px : float
        Lattice search range without a nominal scale, camera px.
    name : str
        Free text.
    screen_response : ScreenResponse or None
        The calibrated image model of this screen and camera (mono sensors): with it the
        locator polishes every lattice fix by a fit of the model to all pixels
        (:mod:`spiralpos.locator.polish`); None (the default): the lattice fix is final.
    lattice : LatticeOffsets
        Where this camera sees each LCD pixel's light, per harmonic, and the lattice's depth.
    lens : LensModel
        The lens's distortion.
    projection : Projection
        The view's projection (a camera tilted against the screen).
    readout : Readout
        Global or rolling shutter.
    rotation : RotationPrior
        The rig's rotation of the camera, where it fixes it (the spiral-only fallback).

    Notes
    -----
    Each record takes a dict of its fields too (as camera.json holds them).
    """

    scale_mm_per_px: float | None = None
    scale_tolerance: float = 0.15
    colour: str = "auto"
    min_period_px: float = 4.0
    max_period_px: float = 40.0
    name: str = ""
    screen_response: ScreenResponse | None = None
    lattice: LatticeOffsets = field(default_factory=LatticeOffsets)
    lens: LensModel = field(default_factory=LensModel)
    projection: Projection = field(default_factory=Projection)
    readout: Readout = field(default_factory=Readout)
    rotation: RotationPrior = field(default_factory=RotationPrior)

    def __post_init__(self):
        for name, cls in _RECORDS.items():
            v = getattr(self, name)
            if isinstance(v, dict):
                unknown = set(v) - {f.name for f in fields(cls)}
                if unknown:
                    raise ConfigError(
                        f"camera.{name}",
                        sorted(unknown)[0],
                        f"one of the fields {', '.join(f.name for f in fields(cls))}",
                    )
                object.__setattr__(self, name, cls(**v))
            elif not isinstance(v, cls):
                raise ConfigError(f"camera.{name}", type(v).__name__, f"a {cls.__name__} or a dict of its fields")
        if self.scale_mm_per_px is not None and not (
            isinstance(self.scale_mm_per_px, (int, float))
            and math.isfinite(self.scale_mm_per_px)
            and self.scale_mm_per_px > 0
        ):
            raise ConfigError("camera.scale_mm_per_px", self.scale_mm_per_px, "None or a finite number > 0")
        if not (isinstance(self.scale_tolerance, (int, float)) and 0 < self.scale_tolerance < 0.9):
            raise ConfigError("camera.scale_tolerance", self.scale_tolerance, "a number in (0, 0.9)")
        if self.colour not in COLOURS:
            raise ConfigError("camera.colour", self.colour, f"one of {', '.join(COLOURS)}")
        response: object = self.screen_response  # camera.json's dict, or a ScreenResponse
        if isinstance(response, dict):
            object.__setattr__(self, "screen_response", ScreenResponse.from_dict(response))
        elif response is not None and not isinstance(response, ScreenResponse):
            raise ConfigError("camera.screen_response", type(self.screen_response).__name__, "None or a ScreenResponse")
        if not (0 < self.min_period_px < self.max_period_px):
            raise ConfigError("camera.min_period_px", self.min_period_px, "> 0 and < max_period_px")

    @property
    def distorted(self) -> bool:
        """camera.json has a lens distortion for the lattice's correction."""
        return self.lens.distorted

    @property
    def projected(self) -> bool:
        """camera.json has a projection (a tilted view) for the lattice's correction."""
        return self.projection.projected

    @property
    def lens_terms(self) -> tuple:
        """(k1, k2, centre u, centre v, a, s, p_u, p_v, p1, p2): the lens's distortion and the
        view's projection as the polish and the model take them."""
        return (
            (self.lens.k1, self.lens.k2)
            + tuple(self.lens.centre_px)
            + tuple(self.projection.stretch)
            + tuple(self.projection.keystone_per_px)
            + tuple(self.lens.tangential)
        )

    def offset_sigma_mm(self, pitch_mm: float) -> tuple[float, float]:
        """Uncertainty of the lattice offset per axis, mm (the uncalibrated default if NaN)."""
        sx, sy = (UNCALIBRATED_SIGMA_PITCH * pitch_mm if math.isnan(v) else v for v in self.lattice.offset_sigma_mm)
        return sx, sy

    def harmonic_offset_sigmas_mm(self):
        """Per axis the standard errors of the offsets of harmonics 1, 2, 3, mm; None for an
        axis whose fundamental's is not calibrated (then ``offset_sigma_mm`` applies)."""
        return tuple(r if math.isfinite(r[0]) else None for r in self.lattice.harmonic_offset_sigma_mm)

    def offsets_mm(self):
        """Per axis the offsets of harmonics 1, 2, 3: ((x1, x2, x3), (y1, y2, y3)), mm."""
        return tuple((self.lattice.offset_mm[i],) + tuple(self.lattice.harmonic_offsets_mm[i]) for i in range(2))

    def period_range_px(self, pitch_mm: float) -> tuple[float, float]:
        """Lattice periods to search, camera px."""
        if self.scale_mm_per_px is None:
            return (self.min_period_px, self.max_period_px)
        nom = pitch_mm / self.scale_mm_per_px
        return (nom / (1.0 + self.scale_tolerance), nom / (1.0 - self.scale_tolerance))

    def to_dict(self) -> dict:
        """camera.json's content (format 2: the records nested; NaN as null)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _RECORDS}
        d["screen_response"] = None if self.screen_response is None else self.screen_response.to_dict()
        for name in _RECORDS:
            d[name] = {f.name: _json_value(getattr(getattr(self, name), f.name)) for f in fields(getattr(self, name))}
        return {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "camera": d}

    def save(self, path: str | os.PathLike) -> Path:
        """Write camera.json (atomically: a reader never sees half a file)."""
        return write_json_atomic(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: dict) -> CameraInfo:
        """A camera.json's content (format 1, flat, or 2, nested) as a CameraInfo."""
        if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
            raise SpiralposError(f"not a camera.json (format must be {FORMAT_NAME!r})")
        version = d.get("format_version", 1)
        if version not in (1, FORMAT_VERSION):
            raise SpiralposError(
                f"camera.json: format_version {version!r} is not one this spiralpos reads (1 or {FORMAT_VERSION})"
            )
        c = d.get("camera")
        if not isinstance(c, dict):
            raise SpiralposError("camera.json: missing the 'camera' object")
        kw = dict(c)
        if version == 1:
            nested: dict[str, dict] = {}
            for old, (rec, new) in _FLAT_V1.items():
                if old in kw:
                    nested.setdefault(rec, {})[new] = kw.pop(old)
            kw.update(nested)
        known = {f.name for f in fields(cls)}
        extra = set(kw) - known
        if extra:
            raise ConfigError("camera", sorted(extra)[0], f"one of the fields {', '.join(sorted(known))}")
        for name in _RECORDS:
            if name in kw:
                if not isinstance(kw[name], dict):
                    raise ConfigError(f"camera.{name}", type(kw[name]).__name__, "an object of its fields")
                kw[name] = {k: _tuples(v) for k, v in kw[name].items()}
        try:
            return cls(**kw)
        except TypeError as exc:
            raise SpiralposError(f"camera.json: {exc}") from None


def _json_value(v):
    """A record's value as JSON holds it: tuples as lists, NaN as null."""
    if isinstance(v, tuple):
        return [_json_value(x) for x in v]
    if isinstance(v, float) and math.isnan(v):
        return None
    return v


def _tuples(v):
    """JSON lists (of lists) back as tuples; null stays None (each record reads it as NaN)."""
    if isinstance(v, list):
        return tuple(_tuples(x) for x in v)
    return v


def _numbers(field: str, value: Any, n: int, limit: float, what: str, *, non_negative: bool = False) -> tuple:
    """``n`` finite floats of magnitude <= ``limit`` (>= 0 with ``non_negative``), or a
    ConfigError with one line."""
    try:
        t = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"camera.{field}", value, what) from None
    if (
        len(t) != n
        or any(isinstance(v, bool) for v in value)
        or not all(math.isfinite(v) and abs(v) <= limit and (v >= 0 or not non_negative) for v in t)
    ):
        raise ConfigError(f"camera.{field}", value, what)
    return t


def _per_axis_table(
    field: str,
    value: Any,
    shape_text: str,
    ncols: int,
    valid: Callable[[float], bool] | None = None,
    valid_text: str | None = None,
) -> tuple:
    """camera.json's per-axis, per-harmonic numbers as a 2 x ncols tuple of floats (null: NaN),
    or a ConfigError with one line; ``valid`` judges each value that is not NaN."""
    try:
        t = tuple(tuple(math.nan if v is None else float(v) for v in row) for row in value)
    except (TypeError, ValueError):
        raise ConfigError(f"camera.{field}", value, f"{shape_text} numbers or null") from None
    if (
        len(t) != 2
        or any(len(r) != ncols for r in t)
        or (valid is not None and any(not valid(v) for r in t for v in r if not math.isnan(v)))
    ):
        raise ConfigError(f"camera.{field}", value, shape_text if valid_text is None else f"{shape_text} {valid_text}")
    return t


def load_camera(path: str | os.PathLike) -> CameraInfo:
    """Read a camera.json written by :meth:`CameraInfo.save`.

    Parameters
    ----------
    path : str or PathLike
        The camera.json.

    Returns
    -------
    CameraInfo
        The camera's calibration.

    Raises
    ------
    SpiralposError
        The file can not be read, is not a camera.json, or a field is wrong (ConfigError).
    """

    return CameraInfo.from_dict(read_json_object(path, "camera.json"))
