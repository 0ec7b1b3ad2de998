"""What real cameras and phone screens add to a frame: named, seeded nuisance models.

A real frame is not the twin's clean one.  The light reaching the sensor is dimmed by dust
and hairs on the cover glass, brightened by a lamp's reflection, modulated by the
backlight's PWM flicker (bands through a rolling shutter), and blurred by a focus that
drifted; the camera then processes the digital frame (a tone curve, denoising,
sharpening, JPEG) and may store 12-bit data MSB-aligned in 16 bits.  Each is a field of
:class:`Nuisances`, off by default, with a strength in physical units, applied where it
acts:

* :meth:`Nuisances.optical` on the expected photons per pixel, before the sensor's noise
  (exposure, pillbox defocus, flicker, dust, hairs, reflection);
* :meth:`Nuisances.in_camera` on the digital frame the camera delivers (tone curve,
  denoise, sharpen, JPEG, MSB alignment).

Where a nuisance is placed at random (dust, hairs, the reflection) the places come from
``seed``, not from the render's generator: a frame with nuisances and the same frame
without share their sensor noise, so the two can be compared fix for fix.
:meth:`spiralpos.twin.Twin.render` takes ``nuisances=``; ``spiralpos simulate`` exposes
each field.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from ..errors import ConfigError

__all__ = ["Nuisances"]


def _number(name: str, value, lo: float, hi: float, *, integer: bool = False):
    if value is None:
        return None
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok and integer:
        ok = math.isfinite(float(value)) and float(value) == int(value)
    if not ok or not (math.isfinite(float(value)) and lo <= float(value) <= hi):
        raise ConfigError(f"nuisances.{name}", value, f"{'an integer' if integer else 'a number'} in {lo:g} .. {hi:g}")
    return int(value) if integer else float(value)


@dataclass(frozen=True)
class Nuisances:
    """The nuisances of one frame; None (the default) leaves each off.

    Parameters
    ----------
    exposure : float or None
        The light's multiplier (the exposure time or the screen's brightness against the
        twin's): above 1 the lit pixels approach and reach the full well.
    defocus_pillbox_px : float or None
        Radius of a defocused lens's blur disk, camera px (a uniform disk, which a Gaussian
        of the same width does not describe: its spectrum has zeros).
    flicker_depth : float or None
        Depth of the backlight's PWM modulation seen through a rolling shutter, 0 .. 1: row
        r gets 1 - depth (1 + cos(2 pi r / period + phase)) / 2 of the light.
    flicker_period_rows : float
        The bands' period, rows (the PWM period over the row time).
    flicker_phase_rad : float
        The bands' phase at row 0, rad.
    dust : int or None
        Dust particles' shadows on the cover glass (Gaussian dips at random places).
    dust_radius_px : float
        Their radius (the Gaussian's sigma), camera px.
    dust_depth : float
        The light a particle's centre loses, 0 .. 1.
    hairs : int or None
        Hairs or scratches (dark straight lines across the frame at random places).
    hair_width_px : float
        Their width (the profile's sigma), camera px.
    hair_depth : float
        The light a hair's centre line loses, 0 .. 1.
    reflection_radius_px : float or None
        A lamp's specular reflection (an added Gaussian glow at a random place), sigma,
        camera px.
    reflection_level : float
        Its peak, relative to the frame's brightest expected pixel (>= 1 clips at its core).
    tone_gamma : float or None
        The camera's tone curve: DN -> top (DN / top)^(1 / gamma).
    denoise_px : float or None
        In-camera denoising as a Gaussian of this sigma, camera px.
    sharpen_amount : float or None
        In-camera sharpening (unsharp mask): frame + amount (frame - blurred).
    sharpen_radius_px : float
        The unsharp mask's Gaussian sigma, camera px.
    jpeg_quality : int or None
        The frame JPEG-compressed at this quality, 1 .. 100 (8-bit frames: MJPEG webcams).
    msb_aligned : bool
        A uint16 frame of fewer bits stored MSB-aligned (shifted to the top of 16 bits).
    seed : int
        Where dust, hairs and the reflection lie.
    """

    exposure: float | None = None
    defocus_pillbox_px: float | None = None
    flicker_depth: float | None = None
    flicker_period_rows: float = 100.0
    flicker_phase_rad: float = 0.0
    dust: int | None = None
    dust_radius_px: float = 6.0
    dust_depth: float = 0.3
    hairs: int | None = None
    hair_width_px: float = 1.5
    hair_depth: float = 0.5
    reflection_radius_px: float | None = None
    reflection_level: float = 1.5
    tone_gamma: float | None = None
    denoise_px: float | None = None
    sharpen_amount: float | None = None
    sharpen_radius_px: float = 1.0
    jpeg_quality: int | None = None
    msb_aligned: bool = False
    seed: int = 0

    def __post_init__(self):
        checks = {
            "exposure": (1e-3, 1e3, False),
            "defocus_pillbox_px": (0.0, 100.0, False),
            "flicker_depth": (0.0, 1.0, False),
            "flicker_period_rows": (2.0, 1e6, False),
            "flicker_phase_rad": (-1e3, 1e3, False),
            "dust": (0, 10_000, True),
            "dust_radius_px": (0.3, 1000.0, False),
            "dust_depth": (0.0, 1.0, False),
            "hairs": (0, 1000, True),
            "hair_width_px": (0.3, 100.0, False),
            "hair_depth": (0.0, 1.0, False),
            "reflection_radius_px": (0.5, 10_000.0, False),
            "reflection_level": (0.0, 1e3, False),
            "tone_gamma": (0.1, 10.0, False),
            "denoise_px": (0.0, 50.0, False),
            "sharpen_amount": (0.0, 10.0, False),
            "sharpen_radius_px": (0.3, 50.0, False),
            "jpeg_quality": (1, 100, True),
            "seed": (0, 2**63 - 1, True),
        }
        for name, (lo, hi, integer) in checks.items():
            object.__setattr__(self, name, _number(name, getattr(self, name), lo, hi, integer=integer))
        if not isinstance(self.msb_aligned, bool):
            raise ConfigError("nuisances.msb_aligned", self.msb_aligned, "true or false")

    @property
    def active(self) -> tuple[str, ...]:
        """The nuisances that are on, by their field names."""
        on = [f.name for f in fields(self) if f.name in _SWITCHES and getattr(self, f.name) is not None]
        return tuple(on) + (("msb_aligned",) if self.msb_aligned else ())

    def to_dict(self) -> dict:
        """Every field (frame.json's record of the nuisances)."""
        return asdict(self)

    def optical(self, photons: np.ndarray) -> np.ndarray:
        """The expected photons per pixel as the nuisances before the sensor leave them.

        Parameters
        ----------
        photons : ndarray (H, W) or (H, W, C)
            The clean expected photons per pixel.

        Returns
        -------
        ndarray
            The same shape, float64, photons per pixel.
        """
        import cv2

        ph = np.array(photons, dtype=np.float64, copy=True)
        h, w = ph.shape[:2]
        top = float(ph.max()) if ph.size else 0.0
        rng = np.random.default_rng(self.seed)
        if self.exposure is not None:
            ph *= self.exposure
            top *= self.exposure
        if self.defocus_pillbox_px:
            ph = _per_channel(
                ph, lambda p: cv2.filter2D(p, -1, _pillbox(self.defocus_pillbox_px), borderType=cv2.BORDER_REFLECT)
            )
        transmission = np.ones((h, w))
        if self.flicker_depth:
            r = np.arange(h) + 0.5
            band = 1.0 - self.flicker_depth * 0.5 * (
                1.0 + np.cos(2 * math.pi * r / self.flicker_period_rows + self.flicker_phase_rad)
            )
            transmission *= band[:, None]
        placed = bool(self.dust or self.hairs or self.reflection_radius_px is not None)
        vv, uu = np.mgrid[0:h, 0:w] + 0.5 if placed else (None, None)  # the pixel centres, only where needed
        for _ in range(self.dust or 0):
            u0, v0 = rng.uniform(0, w), rng.uniform(0, h)
            rad = self.dust_radius_px * rng.uniform(0.5, 1.5)
            transmission *= 1.0 - self.dust_depth * np.exp(-((uu - u0) ** 2 + (vv - v0) ** 2) / (2 * rad**2))
        for _ in range(self.hairs or 0):
            u0, v0, ang = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0, math.pi)
            dist = (uu - u0) * math.sin(ang) - (vv - v0) * math.cos(ang)
            transmission *= 1.0 - self.hair_depth * np.exp(-(dist**2) / (2 * self.hair_width_px**2))
        ph *= transmission if ph.ndim == 2 else transmission[:, :, None]
        if self.reflection_radius_px is not None:
            u0, v0 = rng.uniform(0.2 * w, 0.8 * w), rng.uniform(0.2 * h, 0.8 * h)
            glow = np.exp(-((uu - u0) ** 2 + (vv - v0) ** 2) / (2 * self.reflection_radius_px**2))
            ph += (
                (self.reflection_level * top * glow)
                if ph.ndim == 2
                else (self.reflection_level * top * glow)[..., None]
            )
        return ph

    def in_camera(self, frame: np.ndarray, bit_depth: int) -> np.ndarray:
        """The digital frame as the camera's own processing delivers it.

        Parameters
        ----------
        frame : ndarray (H, W) or (H, W, 3), uint8 or uint16
            The sensor's frame, DN.
        bit_depth : int
            The sensor's bits (the top code is 2^bit_depth - 1).

        Returns
        -------
        ndarray
            The same shape and dtype, DN (MSB-aligned when asked).

        Raises
        ------
        ConfigError
            JPEG of a frame that is not 8-bit, or MSB alignment of an 8-bit or 16-bit one.
        """
        import cv2

        out = np.asarray(frame)
        dtype, top = out.dtype, float((1 << int(bit_depth)) - 1)
        x = out.astype(np.float64)
        if self.tone_gamma is not None:
            x = top * (np.clip(x, 0.0, top) / top) ** (1.0 / self.tone_gamma)
        if self.denoise_px:
            x = cv2.GaussianBlur(x, (0, 0), self.denoise_px)
        if self.sharpen_amount:
            x = x + self.sharpen_amount * (x - cv2.GaussianBlur(x, (0, 0), self.sharpen_radius_px))
        out = np.clip(np.rint(x), 0, top).astype(dtype)
        if self.jpeg_quality is not None:
            if dtype != np.uint8:
                raise ConfigError("nuisances.jpeg_quality", self.jpeg_quality, "JPEG of 8-bit frames only")
            ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_quality)])
            if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
                raise ConfigError("nuisances.jpeg_quality", self.jpeg_quality, "a frame OpenCV can encode")
            out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED if out.ndim == 3 else cv2.IMREAD_GRAYSCALE)
        if self.msb_aligned:
            if dtype != np.uint16 or not 8 < int(bit_depth) < 16:
                raise ConfigError("nuisances.msb_aligned", True, "a uint16 frame of 9 to 15 bits")
            out = (out.astype(np.uint16) << (16 - int(bit_depth))).astype(np.uint16)
        return out


# the fields that switch a nuisance on (None: off); the others are their parameters
_SWITCHES = (
    "exposure",
    "defocus_pillbox_px",
    "flicker_depth",
    "dust",
    "hairs",
    "reflection_radius_px",
    "tone_gamma",
    "denoise_px",
    "sharpen_amount",
    "jpeg_quality",
)


def _pillbox(radius_px: float) -> np.ndarray:
    """A uniform disk of ``radius_px`` sampled with 8 x 8 supersampling per pixel, sum 1."""
    r = float(radius_px)
    n = int(math.ceil(r)) + 1
    sub = (np.arange(8) + 0.5) / 8 - 0.5
    c = np.arange(-n, n + 1, dtype=float)
    yy = (c[:, None, None, None] + sub[None, None, :, None]) ** 2
    xx = (c[None, :, None, None] + sub[None, None, None, :]) ** 2
    k = ((yy + xx) <= r * r).mean(axis=(2, 3))
    if k.sum() == 0.0:  # a disk smaller than the supersampling: no blur
        k[n, n] = 1.0
    return (k / k.sum()).astype(np.float64)


def _per_channel(img: np.ndarray, fn) -> np.ndarray:
    if img.ndim == 2:
        return fn(img)
    return np.stack([fn(np.ascontiguousarray(img[:, :, c])) for c in range(img.shape[2])], axis=2)
