"""How this camera sees the screen: the image model of the polish, and its calibration.

The lattice estimator (:mod:`.lattice`) reads the position from the phases of a few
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
  (:func:`~spiralpos.locator.kernels_model.rounding_bias`), and the model says so.

The blur of a box by a Gaussian is a difference of two normal CDFs, so the profiles along
x and y are exact and separable; they are tabulated per scale (:func:`profile_tables`).
Everything but g and o is a property of the screen-camera pair, calibrated once from frames
at known poses (:func:`calibrate_screen_response`) and kept in camera.json.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import numpy as np

from ..errors import ConfigError, SpiralposError
from .kernels_model import NODES, field_sampled, rounding_bias_array

__all__ = ["ScreenResponse", "ResponseCalibration", "calibrate_screen_response", "profile_tables",
           "linear_light", "LIGHT_BORDER_PX"]

LIGHT_BORDER_PX = 8   # dark LCD cells around the screen (the bezel emits nothing)
_TAIL_Z = 5.3         # Gaussian tails beyond this many sigma are left out of a profile (< 1e-7)


def _finite(name, v, lo=-math.inf, hi=math.inf, *, lo_open=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v > hi \
            or v < lo or (lo_open and v == lo):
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
            raise ConfigError("screen_response.stripes_pitch", self.stripes_pitch,
                              "((centre, width, weight), ...) and y_opening_pitch (centre, height)") from None
        if not 1 <= len(st) <= 6 or len(yo) != 2:
            raise ConfigError("screen_response.stripes_pitch", self.stripes_pitch, "1 to 6 (centre, width, weight) triples")
        for c, w, a in st:
            _finite("stripe centre", c, -0.5, 1.5)
            _finite("stripe width", w, 0.0, 1.0, lo_open=True)
            _finite("stripe weight", a, 0.0, 100.0)
        _finite("y_opening_pitch centre", yo[0], -0.5, 1.5)
        _finite("y_opening_pitch height", yo[1], 0.0, 1.0, lo_open=True)
        object.__setattr__(self, "stripes_pitch", st)
        object.__setattr__(self, "y_opening_pitch", yo)
        for name, lo, hi, lo_open in (("blur_sigma_px", 0.05, 50.0, False), ("black_level", 0.0, 0.5, False),
                                      ("gamma", 0.1, 10.0, False), ("noise_gain_dn", 0.0, 1e6, False),
                                      ("noise_floor_dn2", 0.0, 1e12, False), ("brightness_dn", 0.0, 1e9, True),
                                      ("offset_dn", -1e9, 1e9, False), ("saturation_dn", 0.0, 1e9, True),
                                      ("vignetting_rho2", -1.0, 1.0, False), ("vignetting_rho4", -1.0, 1.0, False)):
            # plain floats (numpy scalars from a fit would print as np.float64 in reprs)
            object.__setattr__(self, name, _finite(name, getattr(self, name), lo, hi, lo_open=lo_open))

    def profiles(self, scale_mm_per_px: float, pitch_mm: float):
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
    def from_dict(cls, d) -> "ScreenResponse":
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
def profile_tables(openings: tuple, sig: float):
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
    """The linear light of every LCD pixel with a dark border of ``LIGHT_BORDER_PX`` cells
    (float64, read-only; the last few are kept, the framebuffer is never copied)."""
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


LENS_FORMS = ("(k1, k2), (k1, k2, centre u px, centre v px), those and the projection's (a, s, p_u, p_v), "
              "or all those and the tangential (p1, p2)")


def lens_tuple(distortion) -> tuple:
    """(k1, k2, centre u, centre v, a, s, p_u, p_v, p1, p2) from (k1, k2), (k1, k2, u, v),
    the first eight or all ten: the lens's radial distortion, the view's projection and the
    lens's tangential terms (:mod:`.distortion`)."""
    d = tuple(float(c) for c in distortion)
    if len(d) not in (2, 4, 8, 10):
        raise ConfigError("distortion", distortion, LENS_FORMS)
    return d + (0.0,) * (10 - len(d))


def model_field(response: ScreenResponse, light: np.ndarray, pitch_mm: float, shape_hw, pose, step: int,
                distortion=(0.0, 0.0)):
    """F (the model without g and o) at every ``step``-th pixel of a frame at ``pose``,
    through a lens of radial distortion ``distortion`` = (k1, k2[, centre u, v px[, a, s, p_u,
    p_v]]) (:mod:`.distortion`: with the view's projection)."""
    (sa, at), (sb, bt) = response.profiles(pose.scale_mm_per_px, pitch_mm)
    h, w = shape_hw
    return field_sampled(h, w, step, light, LIGHT_BORDER_PX, at, sa, bt, sb,
                         pose.x_mm / pitch_mm, pose.y_mm / pitch_mm, pose.theta_rad, pose.scale_mm_per_px / pitch_mm,
                         response.vignetting_rho2, response.vignetting_rho4, *lens_tuple(distortion))


# -- calibration --------------------------------------------------------------------------------
# The fitted parameters.  The stripes are taken as equally spaced (a third of the pitch
# apart, as a stripe panel's mask draws them), with one common position: free centres
# would each carry the calibration's noise into the harmonics' phases differently, a
# pose-dependent bias of ~1 nm from 12 frames.
_NAMES = ("stripe position", "stripe 1 width", "stripe 1 weight", "stripe 2 width", "stripe 3 width",
          "stripe 3 weight", "y centre", "y height", "blur_sigma_px", "black_level", "gamma")
_VIGNETTING_NAMES = ("vignetting_rho2", "vignetting_rho4")   # appended when fitted


def _unpack(v, template: ScreenResponse) -> ScreenResponse:
    """The response of parameter vector ``v`` (11 shape parameters, then the two of the
    vignetting when it is fitted)."""
    from dataclasses import replace

    c = v[0]
    stripes = ((c - 1 / 3, v[1], v[2]), (c, v[3], 1.0), (c + 1 / 3, v[4], v[5]))
    vig = dict(zip(_VIGNETTING_NAMES, (float(v[11]), float(v[12])))) if len(v) > len(_NAMES) else {}
    return replace(template, stripes_pitch=stripes, y_opening_pitch=(v[6], v[7]), blur_sigma_px=v[8], black_level=v[9],
                   gamma=v[10], **vig)


def _pack(r: ScreenResponse, vignetting: bool) -> np.ndarray:
    if len(r.stripes_pitch) != 3:
        raise ConfigError("start.stripes_pitch", r.stripes_pitch, "three stripes (the calibration fits an RGB stripe panel)")
    (c0, w0, a0), (c1, w1, a1), (c2, w2, a2) = r.stripes_pitch
    v = [c1, w0, a0 / a1, w1, w2, a2 / a1, r.y_opening_pitch[0], r.y_opening_pitch[1], r.blur_sigma_px, r.black_level,
         r.gamma]
    return np.array(v + ([r.vignetting_rho2, r.vignetting_rho4] if vignetting else []))


@dataclass(frozen=True)
class ResponseCalibration:
    """The result of :func:`calibrate_screen_response`.

    Attributes
    ----------
    success : bool
    message : str
    response : ScreenResponse
    chi2_reduced : float
        Weighted residual per sampled pixel at the solution (1 for a perfect model).
    frame_chi2_reduced : tuple of float
        The same per frame.
    sigma : dict
        Standard error of each fitted parameter (from the Jacobian at the solution).
    pixels : int
        Sampled pixels used.
    distortion : (float, float)
        The lens's (k1, k2) the model was seen through: fitted with ``fit_distortion``,
        else the one given.
    distortion_covariance : ndarray (2, 2)
        Of the fitted (k1, k2) (NaN when not fitted).
    distortion_centre_px : (float, float)
        The distortion's centre the model was seen through (the one given).
    tangential : (float, float)
        The lens's tangential terms (p1, p2) the model was seen through: fitted with
        ``fit_distortion`` where ``distortion`` has them, else the ones given.
    tangential_covariance : ndarray (2, 2)
        Of the fitted (p1, p2) (NaN when not fitted).
    """

    success: bool
    message: str
    response: ScreenResponse
    chi2_reduced: float
    frame_chi2_reduced: tuple
    sigma: dict = field(default_factory=dict)
    pixels: int = 0
    distortion: tuple = (0.0, 0.0)
    distortion_covariance: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan), repr=False)
    distortion_centre_px: tuple = (0.0, 0.0)
    tangential: tuple = (0.0, 0.0)
    tangential_covariance: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan), repr=False)


# function evaluations: the unweighted fit from the default start (the paper rig converges
# in ~30; a 12-bit camera with a 1.8 px blur needed more than 60), then each reweighted one
_MAX_NFEV = (300, 150)


def _line_fit(x, y, wv):
    """(g, o) of the (weighted) least-squares line y = g x + o."""
    wv = np.ones_like(x) if wv is None else wv
    a = np.array([[np.sum(wv * x * x), np.sum(wv * x)], [np.sum(wv * x), np.sum(wv)]])
    b = np.array([np.sum(wv * x * y), np.sum(wv * y)])
    g, o = np.linalg.solve(a, b)
    return float(g), float(o)


def calibrate_screen_response(frames, poses, pattern, *, start: ScreenResponse | None = None,
                              step: int = 3, saturation_dn: float | None = None,
                              vignetting: bool = True, distortion=(0.0, 0.0),
                              fit_distortion: bool = False) -> ResponseCalibration:
    """Fit the screen response to mono frames at known poses.

    Parameters
    ----------
    frames : sequence of 2-D uint8 / uint16 arrays
        Mono frames of views on the screen (the lattice resolved); float32 / float64 for
        noise-free model frames (no rounding, no clipping).
    poses : sequence of Pose
        Their true poses (a reference measurement, or the twin's truth).
    pattern : Pattern
        What the screen shows (its framebuffer).
    start : ScreenResponse, optional
        First guess; default an RGB stripe panel with equal stripes, 75 % x fill, 80 % y
        fill, gamma from the pattern's screen.
    step : int
        Every ``step``-th row and column of each frame is used (keyword only).
    saturation_dn : float, optional
        The clip level; default the smallest 2^k - 1 (k = 8, 10, 12, 14, 16) at or above
        every value in the frames.
    vignetting : bool
        Also fit the lens's vignetting (two coefficients, see :class:`ScreenResponse`;
        keyword only, default True); with False the start's are kept (zero by default).
        Left out, a lens that loses 10 % of its light in the corners is not seen in the
        calibration's chi2 (0.69 on twin frames: the noise model takes the misfit) but in
        every fix: sigmas twice the bound (1.2 / 0.8 nm against 0.6 / 0.4 nm fitted).
    distortion : (float, float), (float, float, float, float), 8 or 10 floats
        The lens's radial distortion (k1, k2[, centre u, v px[, the view's projection a, s,
        p_u, p_v[, the lens's tangential p1, p2]]]), known (keyword only; from
        :func:`~spiralpos.locator.lens_calibration.calibrate_distortion`): the model is seen
        through it.
    fit_distortion : bool
        Also fit (k1, k2), and (p1, p2) where ``distortion`` has them, starting from
        ``distortion`` (keyword only; its centre is kept): the model the polish uses is then
        consistent with the lens it is seen through.  On 8 twin frames through five lenses
        both this and the lattice's tiles found k1 and k2 to 1-3e-6 (``benchmarks/lens.py``);
        the tiles' p1, p2 are good to ~4e-7, which through the polish's absolute model (no
        offsets calibrated after it) is ~3 nm: the pixels pin them further.

    Returns
    -------
    ResponseCalibration
        Never raises on a poor fit: ``success`` False with the reason.
    """
    from dataclasses import replace

    from scipy.optimize import least_squares

    if len(frames) != len(poses) or len(frames) < 2:
        raise SpiralposError("calibrate_screen_response: need two or more frames, one pose each")
    planes = [np.asarray(f) for f in frames]
    for f in planes:
        if f.ndim != 2 or f.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
            raise SpiralposError("calibrate_screen_response: frames must be 2-D mono planes (uint8 / uint16, or "
                                 "float for noise-free model frames)")
    quantised = bool(np.issubdtype(planes[0].dtype, np.integer))
    if not isinstance(step, int) or not 1 <= step <= 32:
        raise ConfigError("step", step, "an integer in 1 .. 32")
    if saturation_dn is None:
        # an ADC's full scale, 2^k - 1, the smallest at or above every value seen (a 12-bit
        # camera delivers uint16 frames that clip at 4095, not 65535)
        top = max(int(f.max()) for f in planes) if quantised else 0
        saturation_dn = float(next(2 ** k - 1 for k in (8, 10, 12, 14, 16) if 2 ** k - 1 >= top)) if quantised \
            else 1e9
    sat = float(saturation_dn)
    r0 = start or ScreenResponse(gamma=float(pattern.screen.gamma), saturation_dn=sat)
    p = float(pattern.screen.pitch_mm)
    samples = [f[step // 2::step, step // 2::step].astype(np.float64) for f in planes]
    use = [s < sat for s in samples]
    # the noise before the ADC: variance noise[0] * signal + noise[1]; flat until measured.
    # For a quantised frame the floor (the read noise) also sets how far the mean of a
    # rounded dark pixel is from its value, and it is fitted with the shape in round 2.
    noise = [0.0, 1.0]
    lo = np.array([0.0, 0.01, 0.0, 0.01, 0.01, 0.0, 0.0, 0.01, 0.05, 0.0, 0.2] + ([-0.5, -1.0] if vignetting else []))
    hi = np.array([1.0, 1 / 3, 10.0, 1 / 3, 1 / 3, 10.0, 1.0, 1.0, 20.0, 0.5, 8.0] + ([0.95, 1.0] if vignetting else []))
    n_shape = len(lo)   # the response's own parameters; then (k1, k2) if fitted
    dist0 = lens_tuple(distortion)
    fit_tan = fit_distortion and any(c != 0.0 for c in dist0[8:])
    if fit_distortion:
        lo = np.append(lo, [-0.5, -0.5] + ([-0.05, -0.05] if fit_tan else []))
        hi = np.append(hi, [0.5, 0.5] + ([0.05, 0.05] if fit_tan else []))
    rounding = [False]
    weights = [None] * len(samples)   # per frame, fixed within a round (see below)

    def lens(v):
        # the centre stays the given one: fitted here too, it came out no better than the
        # lattice's tiles place it (0.2-0.3 px: the openings' position takes most of its
        # effect) and the polished fixes were worse (twin, k1 = 1e-3)
        if not fit_distortion:
            return dist0
        tan = (float(v[n_shape + 2]), float(v[n_shape + 3])) if fit_tan else dist0[8:]
        return (float(v[n_shape]), float(v[n_shape + 1])) + dist0[2:8] + tan

    def per_frame(v):
        resp = _unpack(v[:n_shape], r0)
        floor = float(v[len(lo)]) if rounding[0] else noise[1]
        dist = lens(v)
        out, go = [], []
        for fi, (s, u, pose) in enumerate(zip(samples, use, poses)):
            light = linear_light(pattern.framebuffer, resp.black_level, resp.gamma)
            f = model_field(resp, light, p, planes[0].shape, pose, step, dist)
            y, x = s[u], f[u]
            # g, o by linear least squares (variable projection: they are per frame)
            g, o = _line_fit(x, y, weights[fi])
            if rounding[0]:
                # the mean of a rounded value is not the value (kernels_model.rounding_bias):
                # taken off the data, at this frame's g and o, with the fitted read-noise floor
                y = y - rounding_bias_array(g * x + o, noise[0] * np.maximum(g * x, 0.0) + floor)
                g, o = _line_fit(x, y, weights[fi])
            wv = 1.0 if weights[fi] is None else weights[fi]
            out.append((y - g * x - o) * np.sqrt(wv))
            go.append((g, o, x, y))
        return out, go

    def reweight(v):
        """Weights from the model at v, then held fixed: weights that moved with the
        parameters inside the fit would bias it (the cost could fall by shrinking them)."""
        _, go = per_frame(v)
        for fi, (g, o, x, y) in enumerate(go):
            var = np.maximum(noise[0] * np.maximum(g * x, 0.0) + noise[1] + (1.0 / 12.0 if quantised else 0.0), 1e-3)
            wv = 1.0 / var
            # near the clip level the kept values are biased low: out by the model, as in the polish
            wv[sat - o - g * x < 4.0 * np.sqrt(var)] = 0.0
            weights[fi] = wv

    def residual(v):
        return np.concatenate(per_frame(v)[0])

    v0 = np.clip(np.append(_pack(r0, vignetting), (dist0[:2] + (dist0[8:] if fit_tan else ())) if fit_distortion
                           else []), lo, hi)
    try:
        sol = least_squares(residual, v0, bounds=(lo, hi), x_scale="jac", diff_step=1e-6, max_nfev=_MAX_NFEV[0])
        # the noise from this unweighted fit's residuals
        _, go = per_frame(sol.x)
        sig_all = np.concatenate([g * x for g, o, x, y in go])
        r2 = np.concatenate([(y - g * x - o) ** 2 for g, o, x, y in go])
        a = np.vstack([sig_all, np.ones_like(sig_all)]).T
        coef = np.linalg.lstsq(a, r2, rcond=None)[0]
        floor = max(float(coef[1]) - (1.0 / 12.0 if quantised else 0.0), 1e-3)
        noise[:] = [max(float(coef[0]), 0.0), floor]
        v, lo2, hi2 = sol.x, lo, hi
        if quantised:
            rounding[0] = True
            v = np.append(sol.x, floor)
            lo2, hi2 = np.append(lo, 1e-3), np.append(hi, 100.0)
        # then weighted fits, the weights from the previous fit's model (twice: converged)
        for _ in range(2):
            reweight(v)
            sol = least_squares(residual, v, bounds=(lo2, hi2), x_scale="jac", diff_step=1e-6,
                                max_nfev=_MAX_NFEV[1])
            v = sol.x
            if quantised:
                noise[1] = float(v[-1])
    except (np.linalg.LinAlgError, ValueError) as exc:
        return ResponseCalibration(False, f"the fit failed: {exc}", r0, math.nan, (), distortion=dist0[:2],
                                   tangential=dist0[8:])
    res, go = per_frame(sol.x)
    n = sum(len(r) for r in res)
    chi2 = float(sum(np.sum(r * r) for r in res)) / max(n - len(sol.x) - 2 * len(res), 1)
    frame_chi2 = tuple(float(np.mean(r * r)) for r in res)
    try:
        jac = sol.jac
        cov = np.linalg.pinv(jac.T @ jac) * chi2
        names = _NAMES + (_VIGNETTING_NAMES if vignetting else ()) \
            + (("k1", "k2") if fit_distortion else ()) + (("p1", "p2") if fit_tan else ()) \
            + (("noise_floor_dn2",) if quantised else ())
        sig = {k: float(math.sqrt(max(cov[i, i], 0.0))) for i, k in enumerate(names)}
        cov_k = cov[n_shape:n_shape + 2, n_shape:n_shape + 2].copy() if fit_distortion else np.full((2, 2), np.nan)
        cov_t = cov[n_shape + 2:n_shape + 4, n_shape + 2:n_shape + 4].copy() if fit_tan else np.full((2, 2), np.nan)
    except (np.linalg.LinAlgError, ValueError):
        sig = {}
        cov_k = cov_t = np.full((2, 2), np.nan)
    lens_fit = lens(sol.x)
    dist = lens_fit[:2]
    centre = lens_fit[2:4]
    tan_fit = lens_fit[8:]
    resp = replace(_unpack(sol.x[:n_shape], r0), noise_gain_dn=noise[0], noise_floor_dn2=noise[1],
                   brightness_dn=float(np.median([g for g, *_ in go])),
                   offset_dn=float(np.median([o for _, o, *_ in go])), saturation_dn=sat)
    if not sol.success:
        return ResponseCalibration(False, f"the fit did not converge ({sol.message}; reduced chi2 {chi2:.2f})",
                                   resp, chi2, frame_chi2, sig, n, dist, cov_k, centre, tan_fit, cov_t)
    if chi2 >= 4.0:
        return ResponseCalibration(False, f"the model does not describe these frames (reduced chi2 {chi2:.2f})",
                                   resp, chi2, frame_chi2, sig, n, dist, cov_k, centre, tan_fit, cov_t)
    # The absolute reference, from every pixel: the sparse grid pins the openings' common
    # position to about 1 nm (the Cramer-Rao bound of a 16th of each frame); a polish of
    # each whole frame at its known pose measures what is left, and the openings move by it.
    resp, shift, shift_sig = _centre_on_full_frames(resp, planes, poses, pattern, lens_fit)
    if resp is None:
        return ResponseCalibration(False, shift, r0, chi2, frame_chi2, sig, n, dist, cov_k, centre, tan_fit, cov_t)
    sig["x shift mm"], sig["y shift mm"] = shift_sig
    return ResponseCalibration(True, f"fitted to {n} pixels of {len(res)} frames, reduced chi2 {chi2:.3f}; "
                                     f"openings moved by ({1e6 * shift[0]:.2f}, {1e6 * shift[1]:.2f}) nm "
                                     f"+- ({1e6 * shift_sig[0]:.2f}, {1e6 * shift_sig[1]:.2f}) nm on whole frames",
                               resp, chi2, frame_chi2, sig, n, dist, cov_k, centre, tan_fit, cov_t)


def _centre_on_full_frames(resp: ScreenResponse, planes, poses, pattern, distortion=(0.0, 0.0, 0.0, 0.0)):
    """Move the openings by the mean of (true - polished) position over whole frames.

    Returns (response, (dx, dy) mm, (sigma_x, sigma_y) mm), or (None, message, None).
    """
    from dataclasses import replace

    from .polish import polish

    p = float(pattern.screen.pitch_mm)
    d = []
    for plane, pose in zip(planes, poses):
        res = polish(plane, pattern, resp, pose, distortion=distortion)
        if res.success:
            d.append((pose.x_mm - res.pose.x_mm, pose.y_mm - res.pose.y_mm))
    if len(d) < 2:
        return None, "the polish failed on the calibration frames", None
    d = np.array(d)
    shift = d.mean(axis=0)
    sig = d.std(axis=0, ddof=1) / math.sqrt(len(d))
    # a model whose openings sit at +delta (pitch units) reads every position +delta p
    stripes = tuple((c + shift[0] / p, w, a) for c, w, a in resp.stripes_pitch)
    y_opening = (resp.y_opening_pitch[0] + shift[1] / p, resp.y_opening_pitch[1])
    return replace(resp, stripes_pitch=stripes, y_opening_pitch=y_opening), tuple(shift), tuple(sig)
