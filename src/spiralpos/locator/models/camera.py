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
from .screen_response import ScreenResponse

__all__ = ["CameraInfo", "load_camera", "COLOURS", "calibrate_lattice_offset"]

COLOURS = ("auto", "mono", "bgr")
FORMAT_NAME = "spiralpos.camera"
UNCALIBRATED_SIGMA_PITCH = 1.0 / 8.0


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
        Uncertainty of that calibration, mm (added to the fix's covariance).  NaN (the
        default: not calibrated) stands for ``UNCALIBRATED_SIGMA_PITCH`` of the pitch, the
        size of the offset that unequal stripe weights can cause (about 9 um for the
        default twin's mono sensor), so an uncalibrated fix is honest, not precise.
    harmonic_offsets_mm : ((float, float), (float, float))
        The same for the lattice's 2nd and 3rd harmonics ((x2, x3), (y2, y3)), mm; NaN
        (null in camera.json) where not calibrated: then that harmonic is not used and
        the fine position rests on the fundamental alone.
    lattice_scatter_mm : ((float, float, float), (float, float, float))
        Pose-to-pose scatter of each harmonic's offset seen in the calibration
        ((x1, x2, x3), (y1, y2, y3)), mm: a harmonic's systematic floor.  A weak
        harmonic made of nearly cancelling sub-pixels (the fundamental across RGB
        stripes) is perturbed by the lines' edges through the optics far more than its
        noise says; the fusion weighs it by this floor.  NaN: a default floor.
    min_period_px, max_period_px : float
        Lattice search range without a nominal scale.
    name : str
        Free text.
    screen_response : ScreenResponse or None
        The calibrated image model of this screen and camera (mono sensors): with it the
        locator polishes every lattice fix by a fit of the model to all pixels
        (:mod:`spiralpos.locator.polish`); None (the default): the lattice fix is final.
    distortion_k1, distortion_k2 : float
        The lens's radial distortion (:mod:`spiralpos.locator.distortion`: the pixel at
        offset d from the frame centre sees what an ideal lens images at
        d (1 + k1 rho^2 + k2 rho^4), rho = |d| over half the frame's diagonal), from
        :func:`~spiralpos.locator.lens_calibration.calibrate_distortion`.  0: none.
    distortion_centre_px : (float, float)
        The distortion's centre from the frame centre (u', v'), px: a lens is rarely
        centred on the sensor.
    distortion_centre_sigma_px : float
        Its calibration's uncertainty (the larger axis's), px: the fixes' position variance
        takes it (:data:`~spiralpos.locator.distortion.CENTRE_SYSTEMATIC_MM`).
    distortion_covariance : ((float, float), (float, float))
        Covariance of that calibration's (k1, k2): the fixes' scale variance takes it
        (:func:`~spiralpos.locator.distortion.lens_scale_variance`).
    distortion_tangential : (float, float)
        The lens's tangential (decentring) terms (p1, p2) (:mod:`spiralpos.locator.distortion`),
        from the same calibration.  0: none.
    distortion_tangential_sigma : (float, float)
        Their standard errors: the fixes' position variance takes them
        (:func:`~spiralpos.locator.distortion.tangential_variance_mm2`).
    projection_stretch : (float, float)
        The view's stretch (a, s) of a camera tilted against the screen: the pixel sees,
        in the pose's frame, X = (I + N) x / (1 + p . x), N = [[a, s], [s, -a]]
        (:mod:`spiralpos.locator.distortion`); from
        :func:`~spiralpos.locator.lens_calibration.calibrate_distortion`.  0: square.
    projection_keystone_per_px : (float, float)
        p of that projection, per px: the keystone of a lens at a finite distance (tilt over
        the distance in object-space px).  0: none (or a telecentric lens).
    projection_sigma : (float, float, float, float)
        Standard errors of (a, s, p_u, p_v) from their calibration: the fixes' position
        variance takes them (:func:`~spiralpos.locator.distortion.projection_variance_mm2`).
    rotation_rad : float or None
        The camera's rotation on the screen (theta, design notes section 2) where the rig
        fixes it, for the spiral-only fallback: without the lattice's direction a view of
        an N-arm zone looks the same at N rotations about the spiral centre, and only a
        known rotation tells them apart.  None (the default): not known.  Fixes with the
        lattice do not use it.
    rotation_tolerance_rad : float
        How far the true rotation may be from ``rotation_rad`` (a bound, not a sigma);
        below half the symmetry angle (12 degrees for the default pattern's 15 arms).
    rolling_shutter : bool
        The camera reads its rows out one after another, top row first (most cheap
        cameras): the lattice is then refined as the centre row saw it, whatever the view
        did during the readout (:mod:`spiralpos.locator.rolling_shutter`), and each fix says
        how far the image moved during the readout (through the lens and the projection
        in camera.json too).  False (the default): a global shutter, and a lattice that is
        not square is refused.
    harmonic_contrast : ((float, float, float), (float, float, float))
        Each harmonic's modulation depth (amplitude over the lit level) in the
        calibration's frames ((x1, x2, x3), (y1, y2, y3)), their median.  A frame whose
        harmonic has lost much of it (motion blur during the exposure, defocus) has that
        harmonic's ``lattice_scatter_mm`` floor raised by (loss / 1.5)^2
        (:func:`~spiralpos.locator.fusion.floor_factors`: the lines' edges perturb a
        weakened harmonic's phase by as much |F| as before), and an axis that rests on
        harmonics that lost most of it has no fix (:func:`~spiralpos.locator.fusion.lost_share`).
        NaN (null; camera.json files written before it): neither.
    """

    scale_mm_per_px: float | None = None
    scale_tolerance: float = 0.15
    colour: str = "auto"
    lattice_offset_mm: tuple[float, float] = (0.0, 0.0)
    lattice_offset_sigma_mm: tuple[float, float] = (math.nan, math.nan)
    harmonic_offsets_mm: tuple[tuple[float, float], tuple[float, float]] = ((math.nan, math.nan),
                                                                           (math.nan, math.nan))
    lattice_scatter_mm: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (math.nan, math.nan, math.nan), (math.nan, math.nan, math.nan))
    harmonic_offset_sigma_mm: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (math.nan, math.nan, math.nan), (math.nan, math.nan, math.nan))
    min_period_px: float = 4.0
    max_period_px: float = 40.0
    name: str = ""
    screen_response: ScreenResponse | None = None
    distortion_k1: float = 0.0
    distortion_k2: float = 0.0
    distortion_centre_px: tuple[float, float] = (0.0, 0.0)
    distortion_centre_sigma_px: float = 0.0
    distortion_covariance: tuple[tuple[float, float], tuple[float, float]] = ((0.0, 0.0), (0.0, 0.0))
    distortion_tangential: tuple[float, float] = (0.0, 0.0)
    distortion_tangential_sigma: tuple[float, float] = (0.0, 0.0)
    projection_stretch: tuple[float, float] = (0.0, 0.0)
    projection_keystone_per_px: tuple[float, float] = (0.0, 0.0)
    projection_sigma: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    rotation_rad: float | None = None
    rotation_tolerance_rad: float = 0.05
    rolling_shutter: bool = False
    harmonic_contrast: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (math.nan, math.nan, math.nan), (math.nan, math.nan, math.nan))

    def __post_init__(self):
        from .distortion import check_coefficients

        k1, k2 = check_coefficients(self.distortion_k1, self.distortion_k2)
        object.__setattr__(self, "distortion_k1", k1)
        object.__setattr__(self, "distortion_k2", k2)
        try:
            cen = tuple(float(v) for v in self.distortion_centre_px)
        except (TypeError, ValueError):
            cen = ()
        if len(cen) != 2 or not all(math.isfinite(v) and abs(v) <= 20000 for v in cen):
            raise ConfigError("camera.distortion_centre_px", self.distortion_centre_px, "two finite numbers, px")
        object.__setattr__(self, "distortion_centre_px", cen)
        v = self.distortion_centre_sigma_px
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0.0 <= v <= 1000.0):
            raise ConfigError("camera.distortion_centre_sigma_px", v, "a number in 0 .. 1000 px")
        object.__setattr__(self, "distortion_centre_sigma_px", float(v))
        try:
            dc = np.array(self.distortion_covariance, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError("camera.distortion_covariance", self.distortion_covariance,
                              "a 2 x 2 covariance matrix") from None
        if dc.shape != (2, 2) or not np.all(np.isfinite(dc)) or np.any(np.diag(dc) < 0) \
                or abs(dc[0, 1] - dc[1, 0]) > 1e-9 * max(float(np.abs(dc).max()), 1e-300):
            raise ConfigError("camera.distortion_covariance", self.distortion_covariance,
                              "a finite, symmetric 2 x 2 matrix with a non-negative diagonal")
        object.__setattr__(self, "distortion_covariance", tuple(tuple(float(v) for v in r) for r in dc))
        for f, n, lim, what in (("distortion_tangential", 2, 0.05, "two numbers in -0.05 .. 0.05"),
                                ("distortion_tangential_sigma", 2, math.inf, "two finite numbers >= 0"),
                                ("projection_stretch", 2, 0.05, "two numbers in -0.05 .. 0.05"),
                                ("projection_keystone_per_px", 2, 1e-3, "two numbers in -1e-3 .. 1e-3 per px"),
                                ("projection_sigma", 4, math.inf, "four finite numbers >= 0")):
            object.__setattr__(self, f, _numbers(f, getattr(self, f), n, lim, what, non_negative=f.endswith("sigma")))
        if self.scale_mm_per_px is not None and not (
                isinstance(self.scale_mm_per_px, (int, float)) and math.isfinite(self.scale_mm_per_px)
                and self.scale_mm_per_px > 0):
            raise ConfigError("camera.scale_mm_per_px", self.scale_mm_per_px, "None or a finite number > 0")
        if not (isinstance(self.scale_tolerance, (int, float)) and 0 < self.scale_tolerance < 0.9):
            raise ConfigError("camera.scale_tolerance", self.scale_tolerance, "a number in (0, 0.9)")
        if self.rotation_rad is not None and (isinstance(self.rotation_rad, bool) or not isinstance(
                self.rotation_rad, (int, float)) or not math.isfinite(self.rotation_rad)):
            raise ConfigError("camera.rotation_rad", self.rotation_rad, "None or a finite number, rad")
        v = self.rotation_tolerance_rad
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v <= 1.0):
            raise ConfigError("camera.rotation_tolerance_rad", v, "a number in (0, 1] rad")
        if not isinstance(self.rolling_shutter, bool):
            raise ConfigError("camera.rolling_shutter", self.rolling_shutter, "true or false")
        if self.colour not in COLOURS:
            raise ConfigError("camera.colour", self.colour, f"one of {', '.join(COLOURS)}")
        for f in ("lattice_offset_mm", "lattice_offset_sigma_mm"):
            v = getattr(self, f)
            v = tuple(math.nan if c is None else c for c in v)
            if len(v) != 2 or not all(isinstance(c, (int, float)) and (math.isfinite(c) or f.endswith("sigma_mm"))
                                      for c in v):
                raise ConfigError(f"camera.{f}", v, "two finite numbers")
            object.__setattr__(self, f, (float(v[0]), float(v[1])))
        x3 = "((x1, x2, x3), (y1, y2, y3))"
        for field, shape_text, ncols, valid, valid_text in (
                ("harmonic_offsets_mm", "((x2, x3), (y2, y3))", 2, None, None),
                ("lattice_scatter_mm", x3, 3, None, None),
                ("harmonic_offset_sigma_mm", x3, 3, lambda v: not v < 0, "numbers >= 0 or null"),
                ("harmonic_contrast", x3, 3, lambda v: 0 < v < math.inf, "finite numbers > 0 or null")):
            object.__setattr__(self, field, _per_axis_table(field, getattr(self, field), shape_text, ncols, valid,
                                                            valid_text))
        if isinstance(self.screen_response, dict):
            object.__setattr__(self, "screen_response", ScreenResponse.from_dict(self.screen_response))
        elif self.screen_response is not None and not isinstance(self.screen_response, ScreenResponse):
            raise ConfigError("camera.screen_response", type(self.screen_response).__name__,
                              "None or a ScreenResponse")
        if not (0 < self.min_period_px < self.max_period_px):
            raise ConfigError("camera.min_period_px", self.min_period_px, f"> 0 and < max_period_px")

    @property
    def distorted(self) -> bool:
        return self.distortion_k1 != 0.0 or self.distortion_k2 != 0.0 or any(v != 0.0 for v in
                                                                              self.distortion_tangential)

    @property
    def projected(self) -> bool:
        """camera.json has a projection (a tilted view) for the lattice's correction."""
        return any(v != 0.0 for v in self.projection_stretch + self.projection_keystone_per_px)

    @property
    def lens(self) -> tuple:
        """(k1, k2, centre u, centre v, a, s, p_u, p_v, p1, p2): the lens's distortion and the
        view's projection as the polish and the model take them."""
        return ((self.distortion_k1, self.distortion_k2) + tuple(self.distortion_centre_px)
                + tuple(self.projection_stretch) + tuple(self.projection_keystone_per_px)
                + tuple(self.distortion_tangential))

    def offset_sigma_mm(self, pitch_mm: float) -> tuple[float, float]:
        """Uncertainty of the lattice offset per axis (the uncalibrated default if NaN)."""
        return tuple(UNCALIBRATED_SIGMA_PITCH * pitch_mm if math.isnan(v) else v
                     for v in self.lattice_offset_sigma_mm)

    def harmonic_offset_sigmas_mm(self):
        """Per axis the standard errors of the offsets of harmonics 1, 2, 3, mm; None for an
        axis whose fundamental's is not calibrated (then ``offset_sigma_mm`` applies)."""
        return tuple(r if math.isfinite(r[0]) else None for r in self.harmonic_offset_sigma_mm)

    def offsets_mm(self):
        """Per axis the offsets of harmonics 1, 2, 3: ((x1, x2, x3), (y1, y2, y3))."""
        return tuple((self.lattice_offset_mm[i],) + tuple(self.harmonic_offsets_mm[i]) for i in range(2))

    def period_range_px(self, pitch_mm: float) -> tuple[float, float]:
        """Lattice periods to search, camera px."""
        if self.scale_mm_per_px is None:
            return (self.min_period_px, self.max_period_px)
        nom = pitch_mm / self.scale_mm_per_px
        return (nom / (1.0 + self.scale_tolerance), nom / (1.0 - self.scale_tolerance))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lattice_offset_mm"] = list(self.lattice_offset_mm)
        d["lattice_offset_sigma_mm"] = [None if math.isnan(v) else v for v in self.lattice_offset_sigma_mm]
        d["harmonic_offsets_mm"] = [[None if math.isnan(v) else v for v in r] for r in self.harmonic_offsets_mm]
        d["lattice_scatter_mm"] = [[None if math.isnan(v) else v for v in r] for r in self.lattice_scatter_mm]
        d["harmonic_offset_sigma_mm"] = [[None if math.isnan(v) else v for v in r]
                                         for r in self.harmonic_offset_sigma_mm]
        d["harmonic_contrast"] = [[None if math.isnan(v) else v for v in r] for r in self.harmonic_contrast]
        d["screen_response"] = None if self.screen_response is None else self.screen_response.to_dict()
        d["distortion_covariance"] = [list(r) for r in self.distortion_covariance]
        d["distortion_centre_px"] = list(self.distortion_centre_px)
        for f in ("projection_stretch", "projection_keystone_per_px", "projection_sigma", "distortion_tangential",
                  "distortion_tangential_sigma"):
            d[f] = list(getattr(self, f))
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
        for f in ("lattice_offset_mm", "lattice_offset_sigma_mm", "distortion_centre_px", "projection_stretch",
                  "projection_keystone_per_px", "projection_sigma", "distortion_tangential",
                  "distortion_tangential_sigma"):
            if f in kw and isinstance(kw[f], list):
                kw[f] = tuple(kw[f])
        for f in ("harmonic_offsets_mm", "lattice_scatter_mm", "harmonic_offset_sigma_mm", "distortion_covariance",
                  "harmonic_contrast"):
            if f in kw and isinstance(kw[f], list):
                kw[f] = tuple(tuple(r) if isinstance(r, list) else r for r in kw[f])
        try:
            return cls(**kw)
        except TypeError as exc:
            raise SpiralposError(f"camera.json: {exc}") from None


def _numbers(field: str, value, n: int, limit: float, what: str, *, non_negative: bool = False) -> tuple:
    """``n`` finite floats of magnitude <= ``limit`` (>= 0 with ``non_negative``), or a
    ConfigError with one line."""
    try:
        t = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"camera.{field}", value, what) from None
    if len(t) != n or any(isinstance(v, bool) for v in value) or \
            not all(math.isfinite(v) and abs(v) <= limit and (v >= 0 or not non_negative) for v in t):
        raise ConfigError(f"camera.{field}", value, what)
    return t


def _per_axis_table(field: str, value, shape_text: str, ncols: int, valid=None, valid_text=None) -> tuple:
    """camera.json's per-axis, per-harmonic numbers as a 2 x ncols tuple of floats (null: NaN),
    or a ConfigError with one line; ``valid`` judges each value that is not NaN."""
    try:
        t = tuple(tuple(math.nan if v is None else float(v) for v in row) for row in value)
    except (TypeError, ValueError):
        raise ConfigError(f"camera.{field}", value, f"{shape_text} numbers or null") from None
    if len(t) != 2 or any(len(r) != ncols for r in t) or \
            (valid is not None and any(not valid(v) for r in t for v in r if not math.isnan(v))):
        raise ConfigError(f"camera.{field}", value, shape_text if valid_text is None else f"{shape_text} {valid_text}")
    return t


def load_camera(path) -> CameraInfo:
    """Read a camera.json written by :meth:`CameraInfo.save`."""
    from ..jsonfile import read_json_object

    return CameraInfo.from_dict(read_json_object(path, "camera.json"))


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


def _covariance(c):
    """A fitted 2 x 2 covariance as camera.json keeps it (symmetrised; NaN -> 0)."""
    c = np.nan_to_num(np.asarray(c, float))
    c = 0.5 * (c + c.T)
    return tuple(tuple(float(v) for v in r) for r in c)


def calibrate_camera(frames, poses, pattern, camera: CameraInfo | None = None, *,
                     screen_response: bool = False, response_step: int = 3, vignetting: bool = True,
                     distortion: bool = True) -> CameraInfo:
    """Calibrate the lens's distortion and the lattice offsets (all harmonics) from frames at
    known poses.

    Parameters
    ----------
    frames : sequence of ndarray
        Camera frames of lit, lattice-resolved views.
    poses : sequence of Pose
        Their true poses (a reference measurement, or the twin's truth).
    pattern : Pattern
    camera : CameraInfo, optional
        The camera's other settings (kept).
    screen_response : bool
        Also fit the screen response (the polish's image model) to the frames (mono
        frames only; keyword only).  A poor fit raises: the caller asked for it.
    response_step : int
        That fit reads every ``response_step``-th row and column of each frame (keyword
        only; 3: about 80 s for 12 frames of 1.3 MP on one core).
    vignetting : bool
        That fit also takes the lens's vignetting (keyword only, default True; see
        :func:`~spiralpos.locator.screen_response.calibrate_screen_response`).
    distortion : bool
        First fit the lens's radial distortion to the frames' lattice
        (:func:`~spiralpos.locator.lens_calibration.calibrate_distortion`; keyword only, default
        True): kept where the frames show it (beyond chance), else zero; the offsets and the
        screen response are then calibrated through it.  The same fit gives the view's
        projection (a camera tilted against the screen: stretch and keystone), kept where
        significant, from 6 frames on.  False: ``camera``'s own lens and projection are kept.
        The frames are still: for a camera with ``rolling_shutter`` this fit reads their
        lattice as a global shutter's (the readout's two slopes would take up the
        projection's stretch).

    Returns
    -------
    CameraInfo
        ``camera`` with ``distortion_k1`` / ``_k2``, ``lattice_offset_mm``,
        ``lattice_offset_sigma_mm`` and ``harmonic_offsets_mm`` set: for every axis and
        harmonic m the circular mean (period p / m) of the true position minus what the
        lattice phase alone says.
    """
    from dataclasses import replace

    from .distortion import correct_lattice
    from .frontend import extract_plane
    from .fusion import axis_amplitudes, axis_phases
    from .lattice import HARMONICS
    from .lens_calibration import frame_lattice

    cam = camera or CameraInfo()
    if distortion:
        from .lens_calibration import calibrate_distortion

        fit = calibrate_distortion(frames, pattern, replace(cam, rolling_shutter=False))
        if fit.success:
            seen = fit.significant
            c_sig = max(fit.sigma_centre_px) if seen and all(math.isfinite(v) for v in fit.sigma_centre_px) else 0.0
            cam = replace(cam, distortion_k1=fit.k1 if seen else 0.0, distortion_k2=fit.k2 if seen else 0.0,
                          distortion_centre_px=fit.centre_px if seen else (0.0, 0.0), distortion_centre_sigma_px=c_sig,
                          distortion_covariance=_covariance(fit.covariance) if seen else ((0.0, 0.0), (0.0, 0.0)),
                          # (the fit keeps them only where they stand out)
                          distortion_tangential=fit.tangential, distortion_tangential_sigma=fit.tangential_sigma)
            # the view's projection (a tilted camera), each part where the frames show it
            st, ks = fit.stretch_significant, fit.keystone_significant
            sg = fit.projection_sigma
            cam = replace(cam, projection_stretch=fit.stretch if st else (0.0, 0.0),
                          projection_keystone_per_px=fit.keystone_per_px if ks else (0.0, 0.0),
                          projection_sigma=(sg[0] if st else 0.0, sg[1] if st else 0.0,
                                            sg[2] if ks else 0.0, sg[3] if ks else 0.0))
    response = cam.screen_response
    if screen_response:
        # before the offsets: with a distortion seen, the pixels at known poses refine it
        # (the model the polish uses is then consistent with it), and the offsets are
        # measured through the refined lens
        from .lens_calibration import significant
        from .screen_response import calibrate_screen_response

        refine = distortion and cam.distorted
        cal = calibrate_screen_response([np.asarray(f) for f in frames], poses, pattern, step=response_step,
                                        vignetting=vignetting, distortion=cam.lens, fit_distortion=refine)
        if not cal.success:
            raise SpiralposError(f"calibrate_camera: screen response: {cal.message}")
        response = cal.response
        if refine:
            seen = significant(cal.distortion, cal.distortion_covariance)
            k = cal.distortion if seen else (0.0, 0.0)
            cam = replace(cam, distortion_k1=k[0], distortion_k2=k[1],
                          distortion_centre_px=cam.distortion_centre_px if seen else (0.0, 0.0),
                          distortion_centre_sigma_px=cam.distortion_centre_sigma_px if seen else 0.0,
                          distortion_covariance=_covariance(cal.distortion_covariance) if seen
                          else ((0.0, 0.0), (0.0, 0.0)))
            if np.all(np.isfinite(cal.tangential_covariance)):
                # the tangential terms refined on the pixels too (the tiles found them)
                cam = replace(cam, distortion_tangential=tuple(cal.tangential),
                              distortion_tangential_sigma=tuple(float(math.sqrt(max(v, 0.0)))
                                                                for v in np.diag(cal.tangential_covariance)))
    p = pattern.screen.pitch_mm
    rows, noise_var, depth = [], [], []
    for frame, pose in zip(frames, poses):
        plane = extract_plane(np.asarray(frame), cam.colour)
        found = frame_lattice(plane, pattern, cam)
        if found is None or not found[0].success:
            continue
        lat, e, _ = found
        if cam.distorted or cam.projected:
            lat = correct_lattice(lat, e.lit_weight, e.decimation, plane.shape, cam.distortion_k1, cam.distortion_k2,
                                  centre=cam.distortion_centre_px, stretch=cam.projection_stretch,
                                  keystone_per_px=cam.projection_keystone_per_px,
                                  tangential=cam.distortion_tangential)
        if cam.rolling_shutter:
            # the lattice the fixes will rest on: for these still frames mostly the square one
            from .rolling_shutter import chosen_lattice

            lat = chosen_lattice(lat, plane.shape)
        phx, vx, phy, vy, _ = axis_phases(lat, pose.theta_rad)
        depth.append(np.array(axis_amplitudes(lat, pose.theta_rad)) / lat.lit_level_dn)
        row, nv = [], []
        for ph, var, true in ((phx, vx, pose.x_mm), (phy, vy, pose.y_mm)):
            for j, m in enumerate(HARMONICS):
                per_m = p / m
                xm = p * (ph[j] / (2 * math.pi) + m / 2.0) / m
                row.append(((true - xm) % per_m) * 2 * math.pi / per_m)  # angle on the circle
                nv.append((per_m / (2 * math.pi)) ** 2 * var[j])        # its noise variance, mm^2
        rows.append(row)
        noise_var.append(nv)
    if len(rows) < 2:
        raise SpiralposError("calibrate_camera: fewer than two frames with a resolved lattice")
    a = np.array(rows)
    nh = len(HARMONICS)
    off = np.zeros((2, nh))
    sig = np.zeros((2, nh))
    scat = np.zeros((2, nh))
    for ax in range(2):
        for j, m in enumerate(HARMONICS):
            ang = a[:, ax * nh + j]
            per_m = p / m
            if not np.all(np.isfinite(ang)):
                # a frame without this harmonic (beyond the Nyquist limit at its scale, as
                # the low-magnification rig's 2nd and 3rd): not calibrated, not used
                off[ax, j], sig[ax, j], scat[ax, j] = math.nan, math.inf, math.inf
                continue
            keep = np.ones(len(ang), bool)
            for _ in range(3):  # circular mean with outliers (a failed frame) left out
                z = np.mean(np.exp(1j * ang[keep]))
                dev = np.angle(np.exp(1j * (ang - np.angle(z))))
                mad = 1.4826 * np.median(np.abs(dev[keep])) + 1e-12
                keep = np.abs(dev) <= 5.0 * mad
            mean = float(np.angle(z)) % (2 * math.pi) * per_m / (2 * math.pi)
            mean = (mean + per_m / 2) % per_m - per_m / 2
            dev = dev[keep] * per_m / (2 * math.pi)
            sig[ax, j] = float(np.std(dev, ddof=1) / math.sqrt(len(dev))) if len(dev) > 1 else math.inf
            # the systematic part of the scatter: what the noise of each frame does not explain
            nvar = np.array(noise_var)[:, ax * nh + j][keep]
            nvar = nvar[np.isfinite(nvar)]
            tot = float(np.var(dev, ddof=1)) if len(dev) > 1 else math.inf
            scat[ax, j] = math.sqrt(max(tot - (float(nvar.mean()) if len(nvar) else 0.0), 0.0)) \
                if math.isfinite(tot) else math.inf
            off[ax, j] = mean
    # lattice_offset_sigma_mm (for readers of the per-harmonic field's absence): the
    # highest harmonic's; the fusion uses every harmonic's own (harmonic_offset_sigma_mm)
    # with the weight it gives that harmonic
    return replace(cam, lattice_offset_mm=(float(off[0, 0]), float(off[1, 0])),
                   lattice_offset_sigma_mm=(float(sig[0, -1]), float(sig[1, -1])),
                   harmonic_offset_sigma_mm=tuple(tuple(float(v) for v in sig[i]) for i in range(2)),
                   harmonic_offsets_mm=((float(off[0, 1]), float(off[0, 2])), (float(off[1, 1]), float(off[1, 2]))),
                   lattice_scatter_mm=tuple(tuple(float(v) for v in scat[i]) for i in range(2)),
                   harmonic_contrast=tuple(tuple(float(v) if v > 0 else math.nan for v in row)
                                           for row in np.median(np.array(depth), axis=0)),
                   screen_response=response)
