"""The renderer: a camera frame of the screen at a given pose, exact where it matters.

What a camera pixel records is the area integral, over the pixel, of the screen emission
convolved with the optics' point spread function.  The order matters: blurring after
sampling aliases the LCD lattice near axis alignment (design notes, section 4).  Here:

1. The emission is a sum of boxes, one per sub-pixel opening, each separable in the
   screen axes (:mod:`.screen`).  The Gaussian PSF is isotropic, so in screen
   coordinates (sigma_mm = blur_sigma_px * scale) the blurred emission is, exactly,

       F(X, Y) = sum_ij L[i, j] A(X/p - j) B(Y/p - i),

   with A(t) = sum over openings of w (Phi((t - lo)/sig) - Phi((t - hi)/sig)) and
   B likewise along y (Phi the normal CDF, sig = sigma_mm / p).  A and B are tabulated
   once per render on 4096 nodes per pitch and interpolated linearly (error below
   (1/4096)^2 / 8 * max|A''| = 1.8e-9 / sig^2 of the contrast: 2e-7 at the default
   sig = 0.1 pitch, 2e-6 at 0.033, measured in docs/twin.md); the few
   neighbouring LCD pixels whose blurred openings reach a point are summed (Gaussian
   tails beyond 5.3 sigma, below 1e-7, are dropped).
2. The camera pixel's area integral of F, at any rotation (``CameraModel.
   pixel_integration``): by default the pixel box joins the PSF as a Gaussian of equal
   variance (one evaluation of F per pixel) plus the next term of the box's cumulant
   series by a 7-point stencil (:func:`_box_correction`); or by n x n Gauss-Legendre
   nodes.  F is smooth (blurred), so both converge fast: their residuals against an
   8 x 8 reference are stated in docs/twin.md and tested.
3. Lens distortion moves the nodes; defocus (a disk) is then applied to the
   pixel-integrated, already band-limited image; vignetting scales the irradiance.
4. The sensor (:mod:`.sensor`) turns expected photons into a noisy digital frame.

Nothing beyond the screen's edge emits (the framebuffer is padded with zeros).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, FrameError
from ..pattern import PRIMARY_CHANNEL
from ..pose import Pose
from .nuisances import Nuisances
from .optics import CameraModel
from .screen import ScreenModel
from .sensor import BAYER_CODES, SensorModel

__all__ = ["Twin", "Rendered", "FRAME_FORMAT", "FRAME_FORMAT_VERSION"]

FRAME_FORMAT = "spiralpos.frame"
FRAME_FORMAT_VERSION = 1
_LUT_NODES = 4096  # nodes per pitch of the tabulated blurred openings
_TAIL_Z = 5.3  # Gaussian tails beyond this many sigma are dropped (< 1e-7)
_TAP_CUT = 1e-9  # ... and neighbour taps that never reach this fraction of the peak
_CHUNK_SAMPLES = 1 << 16  # samples per vectorised chunk (fits the caches)


@dataclass(frozen=True)
class _Profile:
    """A blurred 1-D aperture profile, tabulated per neighbour tap.

    ``table[k, n]`` is the profile of LCD cell ``floor(t - 1/2) + k0 + k`` at fractional
    phase ``f = n / N`` of ``t - 1/2``; linear interpolation uses ``slope``.
    """

    k0: int
    table: np.ndarray
    slope: np.ndarray
    dropped: float  # largest profile value left out by the tap truncation

    @property
    def taps(self) -> int:
        return self.table.shape[0]


def _profile(openings, sig: float) -> _Profile:
    """Tabulate t -> sum w (Phi((t - lo)/sig) - Phi((t - hi)/sig)) over neighbour cells.

    ``openings``: (lo, hi, weight) in pitch units inside the cell [0, 1); ``sig`` the
    Gaussian sigma in pitch units (0 = sharp boxes, then sampled exactly as boxes).
    """
    from scipy.special import ndtr  # lazy: keeps ``import spiralpos`` light

    lo_min = min(o[0] for o in openings)
    hi_max = max(o[1] for o in openings)
    reach = _TAIL_Z * sig
    # cell j' + k contributes at t - (j' + k) = f + 1/2 - k, f in [0, 1)
    k_lo = math.ceil(0.5 - hi_max - reach - 1e-12)
    k_hi = math.floor(1.5 - lo_min + reach + 1e-12)
    f = np.arange(_LUT_NODES + 1) / _LUT_NODES
    rows = []
    for k in range(k_lo, k_hi + 1):
        t = f + 0.5 - k
        v = np.zeros_like(t)
        for lo, hi, w in openings:
            if sig > 0:
                v += w * (ndtr((t - lo) / sig) - ndtr((t - hi) / sig))
            else:
                v += w * ((t >= lo) & (t < hi))
        rows.append(v)
    table = np.array(rows)
    peak = float(np.abs(table).max()) or 1.0
    # a neighbour cell whose blurred openings never exceed the tail cut is left out
    keep = np.abs(table).max(axis=1) > _TAP_CUT * peak
    first = int(np.argmax(keep))
    last = len(keep) - int(np.argmax(keep[::-1]))
    dropped = float(np.abs(table[~keep]).max()) if (~keep).any() else 0.0
    table = table[first:last]
    slope = np.diff(table, axis=1)
    slope = np.concatenate([slope, slope[:, -1:]], axis=1)
    return _Profile(k_lo + first, np.ascontiguousarray(table), np.ascontiguousarray(slope), dropped)


def _lookup(prof: _Profile, t: np.ndarray):
    """Cell index j' = floor(t - 1/2) and the tap values A_k(t) (list of arrays)."""
    ts = t - 0.5
    jf = np.floor(ts)
    frac = (ts - jf) * _LUT_NODES
    n = frac.astype(np.intp)
    np.minimum(n, _LUT_NODES - 1, out=n)
    frac -= n
    vals = []
    for k in range(prof.taps):
        v = prof.slope[k][n]
        v *= frac
        v += prof.table[k][n]
        vals.append(v)
    return jf.astype(np.intp), vals


@dataclass(frozen=True)
class Rendered:
    """One rendered frame with its ground truth.

    Attributes
    ----------
    image : ndarray
        What a camera driver delivers: (H, W) uint8/uint16 mono, or (H, W, 3) BGR
        (demosaiced with OpenCV) for a Bayer sensor.
    raw : ndarray
        The raw sensor array (the Bayer mosaic for colour), uint8/uint16.
    clean : ndarray
        Noise-free expectation of ``raw`` in DN, float64 (H, W).
    pose : Pose
        The true pose (its ``scale_mm_per_px`` is the true scale).
    params : dict
        Every model parameter (see :meth:`to_dict`).
    """

    image: np.ndarray
    raw: np.ndarray
    clean: np.ndarray
    pose: Pose
    params: dict = field(repr=False)

    def to_dict(self) -> dict:
        """The content of frame.json: format, pose and every model parameter."""
        return {
            "format": FRAME_FORMAT,
            "format_version": FRAME_FORMAT_VERSION,
            "pose": self.pose.to_dict(),
            **self.params,
        }

    def save(self, png_path, *, extra: dict | None = None) -> Path:
        """Write ``image`` as a PNG (16-bit for deeper sensors) and its frame.json beside it.

        The json goes to the PNG's path with the suffix ``.json``; ``extra`` (for example
        the seed) is added to it.  Returns the json path.
        """
        import json

        import cv2

        png = Path(png_path)
        if png.suffix.lower() != ".png":
            raise ConfigError("out", str(png_path), "a path ending in .png")
        png.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(png), self.image):
            raise FrameError(f"{png}: could not write the PNG")
        d = self.to_dict()
        d["image"] = {
            "file": png.name,
            "shape": list(self.image.shape),
            "dtype": str(self.image.dtype),
            "layout": "BGR" if self.image.ndim == 3 else "mono",
        }
        if extra:
            d.update(extra)
        js = png.with_suffix(".json")
        js.write_text(json.dumps(d, indent=2) + "\n")
        return js


class Twin:
    """Digital twin of the rig: pattern on an LCD, camera optics, sensor.

    Parameters
    ----------
    pattern : Pattern
        What the screen shows (anything with ``.screen`` and ``.framebuffer``).
    screen, camera, sensor : ScreenModel, CameraModel, SensorModel
        The models; defaults are the paper's rig (see :func:`spiralpos.presets.rig_preset`).
    threads : int
        Worker threads for rendering (keyword only, default 1); the frame does not depend
        on it.
    """

    def __init__(
        self,
        pattern,
        screen: ScreenModel | None = None,
        camera: CameraModel | None = None,
        sensor: SensorModel | None = None,
        *,
        threads: int = 1,
    ):
        self.pattern = pattern
        self.screen = ScreenModel() if screen is None else screen
        self.camera = CameraModel() if camera is None else camera
        self.sensor = SensorModel() if sensor is None else sensor
        for name, obj, cls in (
            ("screen", self.screen, ScreenModel),
            ("camera", self.camera, CameraModel),
            ("sensor", self.sensor, SensorModel),
        ):
            if not isinstance(obj, cls):
                raise ConfigError(f"twin.{name}", type(obj).__name__, f"a {cls.__name__}")
        if not isinstance(threads, (int, np.integer)) or isinstance(threads, bool) or not 1 <= threads <= 64:
            raise ConfigError("twin.threads", threads, "an integer in 1 .. 64")
        self.threads = int(threads)
        # a single-primary pattern drives one primary's sub-pixels (0 R, 1 G, 2 B); the
        # others stay at the black level.  None: white, all three driven alike
        self._shown = PRIMARY_CHANNEL.get(getattr(pattern, "primary", "white"))
        self._light = self.screen.linear_light(pattern)
        self._dark = None if self._shown is None else self.screen.linear_light(pattern, dark=True)
        self._padded: dict[tuple[int, int], np.ndarray] = {}

    def _padded_light(self, taps: int, layer: int = 0) -> tuple[np.ndarray, int]:
        """The linear light (layer 0; layer 1: the dark sub-pixels' of a single-primary
        pattern) with a zero border wider than ``taps`` (out-of-screen = dark)."""
        pad = max(8, taps + 2)
        if (layer, pad) not in self._padded:
            self._padded[(layer, pad)] = np.pad(self._light if layer == 0 else self._dark, pad)
        return self._padded[(layer, pad)], pad

    # -- geometry -------------------------------------------------------------------------
    @property
    def pitch_mm(self) -> float:
        return float(self.pattern.screen.pitch_mm)

    def _profiles(self, scale_mm_per_px: float, channel: int, layer: int = 0):
        extra_var_px2 = self.camera.quadrature[2]
        sig = math.sqrt(self.camera.blur_sigma_px**2 + extra_var_px2) * scale_mm_per_px / self.pitch_mm
        w = self.sensor.primary_weights(channel)
        if self._shown is None:
            ox = [(lo, hi, self.screen.opening_weight(c, w)) for lo, hi, c in self.screen.x_openings()]
        else:
            ox = [
                (lo, hi, self.screen.opening_weights(c, w, self._shown)[layer])
                for lo, hi, c in self.screen.x_openings()
            ]
        lo_y, hi_y = self.screen.y_opening()
        return _profile(ox, sig), _profile([(lo_y, hi_y, 1.0)], sig)

    def _field(self, pose: Pose, rows: np.ndarray, cols: np.ndarray, channel: int) -> np.ndarray:
        """Pixel-integrated blurred emission (rows x cols) at camera pixels rows, cols: the
        driven sub-pixels' light, plus for a single-primary pattern the black level of the
        sub-pixels it holds dark."""
        out = self._layer_field(pose, rows, cols, channel, 0)
        if self._dark is not None and self.screen.black_level > 0:
            w = self.sensor.primary_weights(channel)
            if any(self.screen.opening_weights(c, w, self._shown)[1] > 0 for _, _, c in self.screen.x_openings()):
                out += self._layer_field(pose, rows, cols, channel, 1)
        return out

    def _layer_field(self, pose: Pose, rows: np.ndarray, cols: np.ndarray, channel: int, layer: int) -> np.ndarray:
        """One layer of :meth:`_field`: 0 the driven light, 1 the dark sub-pixels'."""
        cam = self.camera
        pa, pb = self._profiles(pose.scale_mm_per_px, channel, layer)
        light, pad = self._padded_light(max(pa.taps, pb.taps), layer)
        flat = light.ravel()
        hp, wp = light.shape
        # one shifted view of the light per neighbour tap: gathers need no index arithmetic
        shifted = [[flat[kb * wp + ka :] for ka in range(pa.taps)] for kb in range(pb.taps)]
        p = self.pitch_mm
        k = pose.scale_mm_per_px / p
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        x0, y0 = pose.x_mm / p, pose.y_mm / p
        nodes, weights, _ = cam.quadrature
        out = np.zeros((rows.size, cols.size))
        chunk = max(1, _CHUNK_SAMPLES // max(cols.size, 1))

        def do_chunk(r0: int) -> None:
            rr = rows[r0 : r0 + chunk]
            acc = out[r0 : r0 + chunk]
            for a, wa in zip(nodes, weights):
                du = (cols + a - cam.width_px / 2.0)[None, :]
                for b, wb in zip(nodes, weights):
                    dv = (rr + b - cam.height_px / 2.0)[:, None]
                    if cam.distorted:
                        dud, dvd = cam.ideal_offsets(du, dv)
                    else:
                        dud, dvd = du, dv
                    if cam.tilted:
                        dud, dvd = cam.object_offsets(dud, dvd)
                    tx = x0 + k * (c * dud - s * dvd)
                    ty = y0 + k * (s * dud + c * dvd)
                    j, va = _lookup(pa, tx)
                    i, vb = _lookup(pb, ty)
                    np.clip(j + (pad + pa.k0), 0, wp - pa.taps, out=j)
                    np.clip(i + (pad + pb.k0), 0, hp - pb.taps, out=i)
                    base = i * wp + j
                    tot = None
                    for kb, bv in enumerate(vb):
                        inner = None
                        for ka, av in enumerate(va):
                            term = shifted[kb][ka][base]
                            term *= av
                            inner = term if inner is None else inner + term
                        inner *= bv
                        tot = inner if tot is None else tot + inner
                    acc += (wa * wb) * tot

        starts = range(0, rows.size, chunk)
        if self.threads > 1 and len(starts) > 1:
            # chunks are independent and numpy releases the GIL in its loops and gathers;
            # the result does not depend on the number of threads
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(self.threads) as ex:
                list(ex.map(do_chunk, starts))
        else:
            for r0 in starts:
                do_chunk(r0)
        return out

    def photons(
        self,
        pose: Pose,
        *,
        motion_to: Pose | None = None,
        rolling_shutter: bool = False,
        exposure_fraction: float = 0.0,
        speed_ramp: float = 0.0,
    ) -> np.ndarray:
        """Expected photons per pixel of the raw frame (H, W), float64.

        With ``motion_to``, the camera moves uniformly from ``pose`` to ``motion_to``
        during the exposure (motion blur): the frame is the mean over the path, by
        Gauss-Legendre nodes along it (enough that the image moves at most about half the
        blur sigma between nodes; the integrand is smooth, so the rule converges fast).

        ``rolling_shutter``: instead, the move happens during the readout of a rolling
        shutter with a short exposure: row r is taken at the fraction (r + 1/2) / H of the
        path.  Each row is interpolated linearly between static renders at nodes along the
        path no more than 0.05 px apart (the interpolation's amplitude error is then below
        1e-3 at the lattice's 3rd harmonic).

        ``exposure_fraction`` (with ``rolling_shutter``; in [0, 1)): each row's exposure
        lasts this fraction e of the path, as a real rolling shutter's rows overlap: row r
        is exposed over [c_r - e / 2, c_r + e / 2] with c_r = e / 2 + (1 - e)(r + 1/2) / H,
        so the first row starts at the path's start, the last ends at its end, and the
        centre row is centred on its middle.  The image then moves (1 - e) of the path
        during the readout and smears e of it within each row.  0: the short exposure above.

        ``speed_ramp`` r (with ``rolling_shutter``; in (-1, 1)): the move accelerates
        uniformly, its speed going from (1 - r) to (1 + r) times its mean: at the fraction t
        of the time the view is at the fraction s(t) = t + r (t^2 - t) of the path (r = 1
        starts from rest, r = -1 ends at rest).  With a short exposure row r' is taken at
        t = (r' + 1/2) / H, and the centre row's pose is s(1/2) = 1/2 - r / 4 of the way; with
        ``exposure_fraction`` e each row is the mean over its window of t, and the centre
        row's mean pose, 1/2 - r / 4 + r e^2 / 12 of the way, is the frame's
        (:meth:`render` reports it).
        """
        if not isinstance(pose, Pose):
            raise ConfigError("pose", type(pose).__name__, "a spiralpos.pose.Pose")
        if not (isinstance(exposure_fraction, (int, float)) and 0.0 <= exposure_fraction < 1.0):
            raise ConfigError("exposure_fraction", exposure_fraction, "a number in [0, 1)")
        if exposure_fraction and not rolling_shutter:
            raise ConfigError(
                "exposure_fraction",
                exposure_fraction,
                "0 without rolling_shutter (a global shutter's exposure is the whole path)",
            )
        if not (isinstance(speed_ramp, (int, float)) and -1.0 < speed_ramp < 1.0):
            raise ConfigError("speed_ramp", speed_ramp, "a number in (-1, 1)")
        if speed_ramp and not rolling_shutter:
            raise ConfigError("speed_ramp", speed_ramp, "0 without rolling_shutter")
        if motion_to is None or motion_to == pose:
            return self._photons_static(pose)
        if not isinstance(motion_to, Pose):
            raise ConfigError("motion_to", type(motion_to).__name__, "a spiralpos.pose.Pose or None")
        if rolling_shutter:
            return self._photons_rolling(pose, motion_to, float(exposure_fraction), float(speed_ramp))
        nodes, weights = np.polynomial.legendre.leggauss(self._motion_nodes(pose, motion_to))
        acc = None
        for t, w in zip((nodes + 1) / 2, weights / 2):
            ph = self._photons_static(_interpolate(pose, motion_to, float(t)))
            acc = w * ph if acc is None else acc + w * ph
        return acc

    def _photons_rolling(self, a: Pose, b: Pose, exposure_fraction: float = 0.0, ramp: float = 0.0) -> np.ndarray:
        h = self.camera.height_px
        k = int(min(256, math.ceil(self._image_motion_px(a, b) / 0.05) + 2))
        if exposure_fraction > 0.0:
            return self._photons_rolling_exposed(a, b, exposure_fraction, k, ramp)
        t = (np.arange(h) + 0.5) / h
        t_row = (t + ramp * (t * t - t)) * (k - 1)  # each row's place among the nodes
        j = np.minimum(t_row.astype(int), k - 2)
        f = (t_row - j)[:, None]
        out = np.empty((h, self.camera.width_px))
        lo = self._photons_static(_interpolate(a, b, 0.0))
        for n in range(k - 1):
            hi = self._photons_static(_interpolate(a, b, (n + 1) / (k - 1)))
            rows = j == n
            out[rows] = (1.0 - f[rows]) * lo[rows] + f[rows] * hi[rows]
            lo = hi
        return out

    def _photons_rolling_exposed(self, a: Pose, b: Pose, e: float, k: int, ramp: float = 0.0) -> np.ndarray:
        """Each row the mean over its exposure window of the path, the renders at the k nodes
        interpolated linearly in between: exactly, as each node's hat function's integral
        over the row's window (one weight per row and node); with a ramped speed, over the
        window in time (:func:`_ramped_node_weights`)."""
        h = self.camera.height_px
        c = 0.5 * e + (1.0 - e) * (np.arange(h) + 0.5) / h
        if ramp:
            weights = _ramped_node_weights(c, e, k, ramp)
        else:
            lo, hi = (c - 0.5 * e) * (k - 1), (c + 0.5 * e) * (k - 1)  # in node units
            weights = [(_hat_integral(hi - n) - _hat_integral(lo - n)) / (hi - lo) for n in range(k)]
        out = np.zeros((h, self.camera.width_px))
        for n, w in enumerate(weights):
            if np.any(w > 0.0):
                out += w[:, None] * self._photons_static(_interpolate(a, b, n / (k - 1)))
        return out

    def _image_motion_px(self, a: Pose, b: Pose) -> float:
        """How far the image moves between two poses at most (shift, turn, zoom), px."""
        cam = self.camera
        s = min(a.scale_mm_per_px, b.scale_mm_per_px)
        shift_px = math.hypot(b.x_mm - a.x_mm, b.y_mm - a.y_mm) / s
        turn_px = abs(b.theta_rad - a.theta_rad) * cam.half_diagonal_px
        zoom_px = abs(b.scale_mm_per_px / a.scale_mm_per_px - 1.0) * cam.half_diagonal_px
        return shift_px + turn_px + zoom_px

    def _motion_nodes(self, a: Pose, b: Pose) -> int:
        """Nodes along a motion path: the largest image motion over half the blur sigma."""
        cam = self.camera
        sig = math.hypot(max(cam.blur_sigma_px, 0.3), cam.defocus_radius_px / 2.0)
        return int(min(64, math.ceil(self._image_motion_px(a, b) / (0.5 * sig)) + 2))

    def _photons_static(self, pose: Pose) -> np.ndarray:
        cam, sen = self.camera, self.sensor
        kern = cam.defocus_kernel()
        corrected = cam.pixel_integration == "gaussian-corrected"
        md = cam.margin_px  # border the defocus disk needs
        m = md + (_BOX_MARGIN if corrected else 0)  # ... and the box correction's stencil
        h, w = cam.height_px, cam.width_px
        rows = np.arange(-m, h + m, dtype=float)
        cols = np.arange(-m, w + m, dtype=float)

        def plane(channel: int) -> np.ndarray:
            """One channel at every pixel of the frame."""
            f = self._field(pose, rows, cols, channel)
            if corrected:
                f = _box_correction(f)
            if kern is not None:
                f = _convolve(f, kern)[md : md + h, md : md + w]
            return f

        if not sen.is_colour:
            fld = plane(0)
        elif kern is None and not corrected:
            # each mosaic sub-lattice with its own channel: a quarter of the work each
            fld = np.empty((h, w))
            cmap = sen.channel_map()
            for pr in (0, 1):
                for pc in (0, 1):
                    fld[pr::2, pc::2] = self._field(pose, rows[pr::2], cols[pc::2], cmap[pr][pc])
        else:
            # filters need each channel at every pixel: render three full planes, then mosaic
            planes = [plane(ch) for ch in range(3)]
            fld = np.empty((h, w))
            cmap = sen.channel_map()
            for pr in (0, 1):
                for pc in (0, 1):
                    fld[pr::2, pc::2] = planes[cmap[pr][pc]][pr::2, pc::2]
        if self.screen.ambient:
            fld = fld + self.screen.ambient
        vig = cam.vignetting_map()
        if vig is not None:
            fld = fld * vig
        return sen.exposure_photons_per_px * fld

    def expected(self, pose: Pose) -> np.ndarray:
        """Noise-free raw frame (H, W) in DN, float64."""
        return self.sensor.expected_dn(self.photons(pose))

    def render(
        self,
        pose: Pose,
        rng: np.random.Generator,
        *,
        motion_to: Pose | None = None,
        rolling_shutter: bool = False,
        exposure_fraction: float = 0.0,
        speed_ramp: float = 0.0,
        nuisances: Nuisances | None = None,
    ) -> Rendered:
        """Render one noisy frame at ``pose`` (random draws from ``rng``).

        With ``motion_to`` the camera moves from ``pose`` to ``motion_to`` during the
        exposure, or with ``rolling_shutter`` during the readout, each row exposed over
        ``exposure_fraction`` of the path, the speed ramped by ``speed_ramp`` (see :meth:`photons`);
        the result's ``pose`` is then the mid-exposure pose (the centre row's), and
        ``to_dict()`` records both ends.  With ``nuisances`` (:class:`~spiralpos.twin.nuisances.Nuisances`)
        the light meets dust, flicker, a reflection, defocus before the sensor, and the frame
        the camera's own processing after it; frame.json records them.
        """
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("rng", type(rng).__name__, "a numpy.random.Generator")
        if nuisances is not None and not isinstance(nuisances, Nuisances):
            raise ConfigError("nuisances", type(nuisances).__name__, "None or a Nuisances")
        ph = self.photons(
            pose,
            motion_to=motion_to,
            rolling_shutter=rolling_shutter,
            exposure_fraction=exposure_fraction,
            speed_ramp=speed_ramp,
        )
        if nuisances is not None:
            ph = nuisances.optical(ph)
        raw = self.sensor.sample(ph, rng)
        clean = self.sensor.expected_dn(ph)
        params = self.params()
        if nuisances is not None:
            params["nuisances"] = nuisances.to_dict()
        truth = pose
        if motion_to is not None and motion_to != pose:
            # the centre row's pose: the middle of the path, or where a ramped speed has it
            # (its mean over the row's exposure: the image the row saw is centred there)
            r, e = float(speed_ramp), float(exposure_fraction) if rolling_shutter else 0.0
            truth = _interpolate(pose, motion_to, 0.5 - 0.25 * r + r * e * e / 12.0)
            params["motion"] = {
                "from": pose.to_dict(),
                "to": motion_to.to_dict(),
                "during": "readout (rolling shutter)" if rolling_shutter else "exposure",
            }
            if rolling_shutter:
                params["motion"]["exposure_fraction"] = float(exposure_fraction)
                params["motion"]["speed_ramp"] = float(speed_ramp)
        image = self.demosaic(raw)
        if nuisances is not None:
            image = nuisances.in_camera(image, self.sensor.bit_depth)
        return Rendered(image=image, raw=raw, clean=clean, pose=truth, params=params)

    def demosaic(self, raw: np.ndarray) -> np.ndarray:
        """The delivered image for a raw frame: itself (mono) or OpenCV-demosaiced BGR."""
        if not self.sensor.is_colour:
            return raw
        import cv2

        return cv2.cvtColor(raw, getattr(cv2, BAYER_CODES[self.sensor.colour]))

    # -- parameters -----------------------------------------------------------------------
    def emission_centroid_mm(self, channel: int = 0) -> tuple[float, float]:
        """Where the lattice's emission centroid sits relative to each LCD pixel's centre,
        as sensor channel ``channel`` (0 for mono; 0 R, 1 G, 2 B) sees it, mm (x, y)."""
        cx, cy = self.screen.emission_centroid(self.sensor.primary_weights(channel), self._shown)
        return (cx * self.pitch_mm, cy * self.pitch_mm)

    def params(self) -> dict:
        """Every model parameter, JSON-ready (the pattern, screen, camera and sensor), and
        the derived emission centroid offsets (the truth of a lattice-offset calibration)."""
        pat = self.pattern.to_dict() if hasattr(self.pattern, "to_dict") else {"screen": None}
        if self.sensor.is_colour:
            centroid = {name: list(self.emission_centroid_mm(k)) for k, name in enumerate("RGB")}
        else:
            centroid = {"mono": list(self.emission_centroid_mm(0))}
        return {
            "pattern": pat,
            "emission_centroid_offset_mm": centroid,
            "screen_model": {**self.screen.to_dict(), "effective_gamma": self.screen.effective_gamma(self.pattern)},
            "camera": self.camera.to_dict(),
            "sensor": self.sensor.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict, pattern) -> Twin:
        """Rebuild the twin a frame.json describes (the pattern is given separately)."""
        try:
            scr = dict(d["screen_model"])  # derived figures are recomputed, not read
            scr.pop("effective_gamma", None)
            return cls(pattern, ScreenModel(**scr), CameraModel(**d["camera"]), SensorModel.from_dict(d["sensor"]))
        except (KeyError, TypeError) as exc:
            raise FrameError(f"frame.json is missing or has a malformed field: {exc}") from None


def _interpolate(a: Pose, b: Pose, t: float) -> Pose:
    """The pose a fraction t of the way from a to b (uniform motion)."""
    return Pose(
        a.x_mm + t * (b.x_mm - a.x_mm),
        a.y_mm + t * (b.y_mm - a.y_mm),
        a.theta_rad + t * (b.theta_rad - a.theta_rad),
        a.scale_mm_per_px + t * (b.scale_mm_per_px - a.scale_mm_per_px),
    )


def ramp_time(s, ramp: float):
    """The fraction of the time at which a ramped move (s(t) = t + r (t^2 - t)) has come
    the fraction ``s`` of its path; the root of the quadratic in the form without
    cancellation (exact at r = 0 too)."""
    s = np.asarray(s, np.float64)
    return 2.0 * s / ((1.0 - ramp) + np.sqrt((1.0 - ramp) ** 2 + 4.0 * ramp * s))


def _ramped_node_weights(c: np.ndarray, e: float, k: int, ramp: float) -> list[np.ndarray]:
    """Each row's weight of each of the k nodes along the path, its exposure the window
    [c - e/2, c + e/2] of the time and the path s(t) = t + r (t^2 - t).

    Between the times at which s passes two neighbouring nodes, the linear interpolation's
    two hat functions are linear in s, hence quadratic in t: Simpson's rule integrates them
    exactly.  Returns k arrays (one per node) of the rows' weights, each row's summing to 1.
    """
    nodes = np.arange(k) / (k - 1)
    t_node = ramp_time(nodes, ramp)
    t_node[-1] = 1.0
    lo_w, hi_w = c - 0.5 * e, c + 0.5 * e
    w = [np.zeros_like(c) for _ in range(k)]

    def x(t, n):  # the place on the path at time t, in node units from node n
        return (k - 1) * (t + ramp * (t * t - t)) - n

    for n in range(k - 1):
        lo = np.maximum(lo_w, t_node[n])
        hi = np.minimum(hi_w, t_node[n + 1])
        span = np.maximum(hi - lo, 0.0)
        if not np.any(span > 0.0):
            continue
        up = span / 6.0 * (x(lo, n) + 4.0 * x(0.5 * (lo + hi), n) + x(hi, n))  # the hat rising to n + 1
        w[n] += span - up
        w[n + 1] += up
    return [wn / e for wn in w]


def _hat_integral(x: np.ndarray) -> np.ndarray:
    """The integral from -inf to x of the hat function max(0, 1 - ``|t|``)."""
    x = np.clip(np.asarray(x, np.float64), -1.0, 1.0)
    return np.where(x <= 0.0, 0.5 * (x + 1.0) ** 2, 1.0 - 0.5 * (1.0 - x) ** 2)


# 4th derivative on the pixel grid, 7 points, accurate to 4th order
_D4 = np.array([-1.0, 12.0, -39.0, 56.0, -39.0, 12.0, -1.0]) / 6.0
_BOX_MARGIN = len(_D4) // 2


def _box_correction(f: np.ndarray) -> np.ndarray:
    """From a pixel box approximated by a Gaussian of equal variance to the box itself.

    Per axis the box's transfer function is sinc(pi f) = exp(-(pi f)^2 / 6 - (pi f)^4 / 180
    - ...): the Gaussian of variance 1/12 px^2 carries the first term; the second, to
    first order, is -(pi f)^4 / 180 = -(1 / 2880) d^4 / du^4.  Applied to the sampled,
    band-limited field with a 7-point stencil; the frame shrinks by 3 px on each side.
    Where the field is dark (the bezel) the truncated series can undershoot zero by
    ~1e-5 of the contrast; light is not negative, so it is floored at 0 there.
    """
    r = _BOX_MARGIN
    hh, ww = f.shape
    core = f[r : hh - r, r : ww - r]
    d4u = sum(c * f[r : hh - r, i : ww - 2 * r + i] for i, c in enumerate(_D4))
    d4v = sum(c * f[i : hh - 2 * r + i, r : ww - r] for i, c in enumerate(_D4))
    return np.maximum(core - (d4u + d4v) / 2880.0, 0.0)


def _convolve(img: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.filter2D(img, cv2.CV_64F, kernel, borderType=cv2.BORDER_REFLECT)


def load_frame_json(path) -> tuple[Pose, dict]:
    """Read a frame.json: the true pose and the whole dict."""
    from ..jsonfile import read_json_object

    p = Path(path)
    d = read_json_object(p, "frame.json", FrameError)
    if d.get("format") != FRAME_FORMAT:
        raise FrameError(f"{p}: not a frame.json (format must be {FRAME_FORMAT!r})")
    if d.get("format_version") != FRAME_FORMAT_VERSION:
        raise FrameError(
            f"{p}: format_version {d.get('format_version')!r}, this spiralpos reads {FRAME_FORMAT_VERSION}"
        )
    try:
        pose = Pose.from_dict(d["pose"])
    except (KeyError, TypeError, ValueError) as exc:
        raise FrameError(f"{p}: malformed pose ({exc})") from None
    return pose, d
