"""How this camera sees the screen: the image model of the polish, and its calibration.

The lattice estimator (:mod:`spiralpos.locator.lattice`) reads the position from the phases of a few
harmonics of the LCD lattice in the lit areas; the line edges, the taper of its weight and
the harmonics it cannot trust carry information it leaves unused (docs/locator.md: the
fixes were 2.3 / 2.8 times the Cramer-Rao bound).  The polish (:mod:`.polish`) fits a
model of every pixel instead, and an exact model of the image is what an efficient
estimator needs.  The model is the physics of a stripe LCD seen through a lens:

* each LCD pixel (i, j) emits its linear light L[i, j] = black + (1 - black) (v / 255)^gamma
  of its framebuffer value v through three stripe openings along x (centre, width and
  relative weight each, in units of the pitch, as this camera's spectral response weighs
  the primaries) and one opening along y (centre, height);
* the optics blur with a Gaussian, the camera pixel's box folded in as a Gaussian of
  equal variance (``blur_sigma_px``, camera pixels; in screen units it scales with the
  camera's scale);
* the lens's vignetting scales the irradiance by 1 - v2 rho^2 - v4 rho^4 (rho from the
  frame's centre, 1 in its corners);
* a pixel records o + g F, F the blurred emission at its centre, with a noise variance
  ``noise_gain_dn`` (M - o) + ``noise_floor_dn2`` before the ADC rounds it to an integer;
  where that noise is below ~0.7 DN the mean of the rounded value is not o + g F
  (:func:`~spiralpos.locator.kernels.model.rounding_bias`), and the model says so.

The blur of a box by a Gaussian is a difference of two normal CDFs, so the profiles along
x and y are exact and separable; they are tabulated per scale (:func:`profile_tables`).
Everything but g and o is a property of the screen-camera pair, calibrated once from frames
at known poses (:func:`calibrate_screen_response`) and kept in camera.json.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np

from ...errors import ConfigError, SpiralposError
from ...pose import Pose
from ..kernels.model import NODES, field_sampled

__all__ = [
    "ScreenResponse",
    "profile_tables",
    "linear_light",
    "LIGHT_BORDER_PX",
    "PARAMETER_NAMES",
    "VIGNETTING_NAMES",
    "pack_parameters",
    "unpack_parameters",
    "lens_tuple",
    "model_field",
    "LENS_FORMS",
]

LIGHT_BORDER_PX = 8  # dark LCD cells around the screen (the bezel emits nothing)
_TAIL_Z = 5.3  # Gaussian tails beyond this many sigma are left out of a profile (< 1e-7)


def _finite(name, v, lo=-math.inf, hi=math.inf, *, lo_open=False):
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float))
        or not math.isfinite(v)
        or v > hi
        or v < lo
        or (lo_open and v == lo)
    ):
        raise ConfigError(f"screen_response.{name}", v, f"a finite number in {'(' if lo_open else '['}{lo}, {hi}]")
    return float(v)


@dataclass(frozen=True)
class ScreenResponse:
    """The polish's image model of one screen-camera pair (see the module docstring).

    Parameters
    ----------
    stripes_pitch : ((centre, width, weight), ...)
        The openings along the screen's x within one LCD cell, in units of the pitch
        (centre in [0, 1] from the cell's left edge), weight relative (one of them 1).
    y_opening_pitch : (centre, height)
        The opening along y, pitch units.
    blur_sigma_px : float
        Gaussian blur with the pixel box folded in, camera pixels.
    black_level, gamma : float
        Linear light of framebuffer value v: black + (1 - black) (v / 255)^gamma.
    noise_gain_dn, noise_floor_dn2 : float
        Pixel noise variance before the ADC's rounding, DN^2 = noise_gain_dn * (M - o) +
        noise_floor_dn2 (the read noise's square).
    brightness_dn, offset_dn : float
        g and o of the calibration frames (the polish fits both per frame; these are
        only its first guess for the weights).
    saturation_dn : float
        Pixels at or above it are left out.
    vignetting_rho2, vignetting_rho4 : float
        The lens's relative irradiance 1 - vignetting_rho2 rho^2 - vignetting_rho4 rho^4,
        rho the distance from the frame's centre over half its diagonal (0, 0: none; the
        first alone is the relative loss in the corners).
    """

    stripes_pitch: tuple = ((1 / 6, 0.25, 1.0), (0.5, 0.25, 1.0), (5 / 6, 0.25, 1.0))
    y_opening_pitch: tuple = (0.5, 0.8)
    blur_sigma_px: float = 1.5
    black_level: float = 0.0
    gamma: float = 2.2
    noise_gain_dn: float = 0.0255
    noise_floor_dn2: float = 0.04
    brightness_dn: float = 250.0
    offset_dn: float = 0.0
    saturation_dn: float = 255.0
    vignetting_rho2: float = 0.0
    vignetting_rho4: float = 0.0

    def __post_init__(self):
        try:
            st = tuple((float(c), float(w), float(a)) for c, w, a in self.stripes_pitch)
            yo = tuple(float(v) for v in self.y_opening_pitch)
        except (TypeError, ValueError):
            raise ConfigError(
                "screen_response.stripes_pitch",
                self.stripes_pitch,
                "((centre, width, weight), ...) and y_opening_pitch (centre, height)",
            ) from None
        if not 1 <= len(st) <= 6 or len(yo) != 2:
            raise ConfigError(
                "screen_response.stripes_pitch", self.stripes_pitch, "1 to 6 (centre, width, weight) triples"
            )
        for c, w, a in st:
            _finite("stripe centre", c, -0.5, 1.5)
            _finite("stripe width", w, 0.0, 1.0, lo_open=True)
            _finite("stripe weight", a, 0.0, 100.0)
        _finite("y_opening_pitch centre", yo[0], -0.5, 1.5)
        _finite("y_opening_pitch height", yo[1], 0.0, 1.0, lo_open=True)
        object.__setattr__(self, "stripes_pitch", st)
        object.__setattr__(self, "y_opening_pitch", yo)
        for name, lo, hi, lo_open in (
            ("blur_sigma_px", 0.05, 50.0, False),
            ("black_level", 0.0, 0.5, False),
            ("gamma", 0.1, 10.0, False),
            ("noise_gain_dn", 0.0, 1e6, False),
            ("noise_floor_dn2", 0.0, 1e12, False),
            ("brightness_dn", 0.0, 1e9, True),
            ("offset_dn", -1e9, 1e9, False),
            ("saturation_dn", 0.0, 1e9, True),
            ("vignetting_rho2", -1.0, 1.0, False),
            ("vignetting_rho4", -1.0, 1.0, False),
        ):
            # plain floats (numpy scalars from a fit would print as np.float64 in reprs)
            object.__setattr__(self, name, _finite(name, getattr(self, name), lo, hi, lo_open=lo_open))

    def profiles(self, scale_mm_per_px: float, pitch_mm: float) -> tuple:
        """The x and y profile tables at this scale: ((shift, tab), (shift, tab)), see :func:`profile_tables`."""
        sig = self.blur_sigma_px * scale_mm_per_px / pitch_mm
        # the tables move smoothly with the scale: 1e-6 relative is far below what matters
        sig = float(f"{sig:.6e}")
        ox = tuple((c - w / 2, c + w / 2, a) for c, w, a in self.stripes_pitch)
        c, h = self.y_opening_pitch
        return profile_tables(ox, sig), profile_tables(((c - h / 2, c + h / 2, 1.0),), sig)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["stripes_pitch"] = [list(s) for s in self.stripes_pitch]
        d["y_opening_pitch"] = list(self.y_opening_pitch)
        return d

    @classmethod
    def from_dict(cls, d: object) -> ScreenResponse:
        if not isinstance(d, dict):
            raise ConfigError("camera.screen_response", type(d).__name__, "an object")
        known = set(cls.__dataclass_fields__)
        extra = set(d) - known
        if extra:
            raise ConfigError("camera.screen_response", sorted(extra)[0], f"one of {', '.join(sorted(known))}")
        try:
            return cls(**d)
        except TypeError as exc:
            raise SpiralposError(f"camera.json: screen_response: {exc}") from None


@lru_cache(maxsize=32)
def profile_tables(openings: tuple, sig: float) -> tuple:
    """Tabulate t -> sum w (Phi((t - lo)/sig) - Phi((t - hi)/sig)) and its derivative.

    ``openings``: ((lo, hi, weight), ...) in pitch units of the cell; ``sig`` the blur in
    pitch units.  Returns (shift, tab): at a screen coordinate t (pitch units) the taps
    m = 0, 1, ... are the cells floor(t - shift) + m, and ``tab[n, 2 m]`` is tap m's
    profile at t - shift - floor(t - shift) = n / NODES, ``tab[n, 2 m + 1]`` its
    derivative (node-major, as the kernels read it).  Read-only.

    Only the cells whose profile can reach t are taps: a cell's profile is (to below 1e-7
    of its peak) zero outside (a, a + L), a = lo_min - reach, L = hi_max - lo_min + 2 reach,
    so ceil(L) cells cover it (2 or 3 at the default rig, against 4 x 4 for a split at
    the cell's centre: the kernels' inner sum is their product).
    """
    from scipy.special import ndtr  # lazy: keeps ``import spiralpos`` light

    lo_min = min(o[0] for o in openings)
    hi_max = max(o[1] for o in openings)
    reach = _TAIL_Z * sig
    support = hi_max - lo_min + 2.0 * reach
    n_taps = math.ceil(support - 1e-12)
    shift = lo_min - reach + support - 1.0
    # the argument of tap m's profile, t minus its cell: n / NODES + shift - m
    arg = (np.arange(NODES + 1) / NODES)[:, None] + (shift - np.arange(n_taps))[None, :]
    val = np.zeros_like(arg)
    der = np.zeros_like(arg)
    for lo, hi, w in openings:
        zl, zh = (arg - lo) / sig, (arg - hi) / sig
        val += w * (ndtr(zl) - ndtr(zh))
        der += w * (np.exp(-0.5 * zl * zl) - np.exp(-0.5 * zh * zh)) / (sig * math.sqrt(2 * math.pi))
    tab = np.empty((NODES + 1, 2 * n_taps))
    tab[:, 0::2] = val
    tab[:, 1::2] = der
    tab.flags.writeable = False
    return shift, tab


_LIGHT: dict = {}


def linear_light(framebuffer: np.ndarray, black_level: float, gamma: float) -> np.ndarray:
    """The linear light of every LCD pixel with a dark border of ``LIGHT_BORDER_PX`` cells.

    Float64, read-only; the last few are kept, the framebuffer is never copied.

    Parameters
    ----------
    framebuffer : ndarray (rows, cols) uint8
        The pattern's framebuffer, screen px.
    black_level : float
        The linear light of value 0, relative to value 255's.
    gamma : float
        The display's gamma.

    Returns
    -------
    ndarray (rows + 2 b, cols + 2 b) float64
        Linear light per LCD pixel, 0 .. 1, relative (b = ``LIGHT_BORDER_PX``).

    Raises
    ------
    ConfigError
        The framebuffer is not a 2-D uint8 array.
    """
    fb = np.asarray(framebuffer)
    if fb.ndim != 2 or fb.dtype != np.uint8:
        raise ConfigError("pattern.framebuffer", f"{fb.shape} {fb.dtype}", "a 2-D uint8 array")
    key = (id(fb), fb.shape, float(black_level), float(gamma))
    hit = _LIGHT.get(key)
    if hit is not None and hit[0] is fb:
        return hit[1]
    lut = black_level + (1.0 - black_level) * (np.arange(256) / 255.0) ** gamma
    light = np.pad(lut[fb], LIGHT_BORDER_PX)
    light.flags.writeable = False
    if len(_LIGHT) >= 4:
        _LIGHT.pop(next(iter(_LIGHT)))
    _LIGHT[key] = (fb, light)  # the framebuffer is held so that its id is not reused
    return light


LENS_FORMS = (
    "(k1, k2), (k1, k2, centre u px, centre v px), those and the projection's (a, s, p_u, p_v), "
    "or all those and the tangential (p1, p2)"
)


def lens_tuple(distortion: Sequence[float]) -> tuple[float, ...]:
    """(k1, k2, centre u, centre v, a, s, p_u, p_v, p1, p2) from a shorter or full form.

    The lens's radial distortion, the view's projection and the lens's tangential terms
    (:mod:`spiralpos.locator.models.lens`).

    Parameters
    ----------
    distortion : sequence of float
        (k1, k2), (k1, k2, u, v), the first eight or all ten: relative, px, relative, 1 / px,
        relative.

    Returns
    -------
    tuple of float
        The ten, the missing ones zero.

    Raises
    ------
    ConfigError
        Not of 2, 4, 8 or 10 numbers.
    """
    d = tuple(float(c) for c in distortion)
    if len(d) not in (2, 4, 8, 10):
        raise ConfigError("distortion", distortion, LENS_FORMS)
    return d + (0.0,) * (10 - len(d))


def model_field(
    response: ScreenResponse,
    light: np.ndarray,
    pitch_mm: float,
    shape_hw: tuple[int, int],
    pose: Pose,
    step: int,
    distortion: Sequence[float] = (0.0, 0.0),
) -> np.ndarray:
    """F (the model without g and o) at every ``step``-th pixel of a frame at ``pose``.

    Seen through a lens of radial distortion ``distortion`` (:mod:`spiralpos.locator.models.lens`:
    with the view's projection).

    Parameters
    ----------
    response : ScreenResponse
        The image model of the screen-camera pair.
    light : ndarray
        :func:`linear_light` of the pattern's framebuffer.
    pitch_mm : float
        The screen's pixel pitch, mm.
    shape_hw : (int, int)
        The frame's (H, W), px.
    pose : Pose
        The camera's pose (mm, rad, mm / px).
    step : int
        Every how many pixels along both axes, px.
    distortion : sequence of float
        (k1, k2[, centre u, v px[, a, s, p_u, p_v[, p1, p2]]]), as :func:`lens_tuple` reads.

    Returns
    -------
    ndarray (ceil((H - step // 2) / step), ceil((W - step // 2) / step)) float64
        The model's light at the centres of every ``step``-th row and column from
        ``step // 2``, times the vignetting, relative.
    """
    (sa, at), (sb, bt) = response.profiles(pose.scale_mm_per_px, pitch_mm)
    h, w = shape_hw
    return field_sampled(
        h,
        w,
        step,
        light,
        LIGHT_BORDER_PX,
        at,
        sa,
        bt,
        sb,
        pose.x_mm / pitch_mm,
        pose.y_mm / pitch_mm,
        pose.theta_rad,
        pose.scale_mm_per_px / pitch_mm,
        response.vignetting_rho2,
        response.vignetting_rho4,
        *lens_tuple(distortion),
    )


# -- calibration --------------------------------------------------------------------------------
# The fitted parameters.  The stripes are taken as equally spaced (a third of the pitch
# apart, as a stripe panel's mask draws them), with one common position: free centres
# would each carry the calibration's noise into the harmonics' phases differently, a
# pose-dependent bias of ~1 nm from 12 frames.
PARAMETER_NAMES = (
    "stripe position",
    "stripe 1 width",
    "stripe 1 weight",
    "stripe 2 width",
    "stripe 3 width",
    "stripe 3 weight",
    "y centre",
    "y height",
    "blur_sigma_px",
    "black_level",
    "gamma",
)
VIGNETTING_NAMES = ("vignetting_rho2", "vignetting_rho4")  # appended when fitted


def unpack_parameters(v: np.ndarray, template: ScreenResponse) -> ScreenResponse:
    """The response of parameter vector ``v``.

    Parameters
    ----------
    v : ndarray (11,) or (13,)
        11 shape parameters (``PARAMETER_NAMES``), then the two of the vignetting when it
        is fitted.
    template : ScreenResponse
        The response whose other fields are kept.

    Returns
    -------
    ScreenResponse
        ``template`` with the parameters of ``v``.
    """
    from dataclasses import replace

    c = v[0]
    stripes = ((c - 1 / 3, v[1], v[2]), (c, v[3], 1.0), (c + 1 / 3, v[4], v[5]))
    vig = dict(zip(VIGNETTING_NAMES, (float(v[11]), float(v[12])))) if len(v) > len(PARAMETER_NAMES) else {}
    return replace(
        template,
        stripes_pitch=stripes,
        y_opening_pitch=(v[6], v[7]),
        blur_sigma_px=v[8],
        black_level=v[9],
        gamma=v[10],
        **vig,
    )


def pack_parameters(r: ScreenResponse, vignetting: bool) -> np.ndarray:
    """The parameter vector of a response, as :func:`unpack_parameters` reads it.

    Parameters
    ----------
    r : ScreenResponse
        The response (three stripes).
    vignetting : bool
        Append the vignetting's two parameters (when it is fitted).

    Returns
    -------
    ndarray (11,) or (13,)
        The parameters, in the order of ``PARAMETER_NAMES`` (pitch units, relative
        weights, px, relative) and ``VIGNETTING_NAMES``.

    Raises
    ------
    ConfigError
        The response has not three stripes.
    """
    if len(r.stripes_pitch) != 3:
        raise ConfigError(
            "start.stripes_pitch", r.stripes_pitch, "three stripes (the calibration fits an RGB stripe panel)"
        )
    (c0, w0, a0), (c1, w1, a1), (c2, w2, a2) = r.stripes_pitch
    v = [
        c1,
        w0,
        a0 / a1,
        w1,
        w2,
        a2 / a1,
        r.y_opening_pitch[0],
        r.y_opening_pitch[1],
        r.blur_sigma_px,
        r.black_level,
        r.gamma,
    ]
    return np.array(v + ([r.vignetting_rho2, r.vignetting_rho4] if vignetting else []))
