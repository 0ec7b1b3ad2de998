"""The camera: frame size, magnification, blur, defocus, lens distortion, vignetting.

The camera is orthographic and parallel to the screen (a telecentric-like microscope
objective at 1x); the pose gives where it looks (see :mod:`spiralpos.pose`).

Point spread function = Gaussian (``blur_sigma_px``, diffraction plus aberrations, in
sensor pixels) convolved with a uniform disk (``defocus_radius_px``, the geometric blur
circle of a defocused lens).  The Gaussian is applied exactly, before pixel sampling
(see ``render.py``); the disk is applied to the Gaussian-blurred, pixel-integrated
image, which is accurate because that image is already band-limited (its spectrum at
the sampling Nyquist frequency is exp(-2 pi^2 sigma^2 / 4): 1.5e-5 at sigma = 1.5 px,
7e-3 at sigma = 1 px; below sigma = 0.8 px the disk should not be used).

Lens distortion uses the radial polynomial in the rendering direction: the sensor point
at offset d = (u - W/2, v - H/2) from the frame centre sees the screen point that an
ideal lens would image at d (1 + k1 rho^2 + k2 rho^4), rho = |d| / (half-diagonal of the
frame).  A decentred lens (``distortion_centre_u_px``, ``_v_px``: the distortion's centre c
off the frame centre) bends about c instead: d -> c + (d - c)(1 + k1 rho^2 + k2 rho^4) with
rho = |d - c| / (half-diagonal).  Vignetting multiplies the irradiance by 1 - vignetting rho^2 (so ``vignetting``
is the relative loss in the corners).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import ConfigError

__all__ = ["CameraModel", "PIXEL_INTEGRATIONS"]

PIXEL_INTEGRATIONS = ("gaussian-corrected", "gauss-legendre", "gaussian")


def _num(name, value, lo, hi, *, lo_open=False, allowed=None):
    ok = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        raise ConfigError(f"camera.{name}", value, allowed or f"a number in {lo} .. {hi}")


@dataclass(frozen=True)
class CameraModel:
    """Geometry and optics of the camera.

    Parameters
    ----------
    width_px, height_px : int
        Frame size W x H, pixels.
    nominal_scale_mm_per_px : float
        Object-space pixel size the optics are specified for, mm.  The true scale of a view
        is ``pose.scale_mm_per_px``; this one is what a locator may assume.
    blur_sigma_px : float
        Standard deviation of the Gaussian part of the PSF, sensor pixels (>= 0).  At 0
        the openings are sharp boxes and the pixel integral needs many nodes; a real lens
        has at least about 0.5 px.
    defocus_radius_px : float
        Radius of the uniform defocus disk, sensor pixels (0 = in focus).
    k1, k2 : float
        Radial distortion coefficients (see the module docstring), dimensionless.
    distortion_centre_u_px, distortion_centre_v_px : float
        Centre of the distortion from the frame centre, px (a decentred lens; see the
        module docstring); within the frame.
    vignetting : float
        Relative irradiance loss in the frame's corners, in [0, 1).
    pixel_integration : str
        How the pixel-area integral of the blurred screen is computed:

        * ``"gaussian-corrected"`` (default): the pixel box folded into the PSF as a
          Gaussian of the same variance (1/12 px^2 per axis), one node per pixel, plus
          the next term of the box's cumulant series (-(1/2880)(d^4/du^4 + d^4/dv^4), by
          a 7-point stencil on the band-limited image).  Residual 1.2e-5 of the contrast
          at blur 1.5 px, 1.2e-4 at 1 px: 3 to 7 times below 2 x 2 Gauss-Legendre nodes,
          at about a third of their cost;
        * ``"gauss-legendre"``: ``samples_per_px``^2 nodes (converges to the exact
          integral; the reference for the others);
        * ``"gaussian"``: the first part alone (residual 1.2e-4 at 1.5 px).

        All three are symmetric in the pixel, so their residuals bias no position.
    samples_per_px : int
        Gauss-Legendre nodes per pixel axis with ``pixel_integration="gauss-legendre"``
        (1 .. 8).
    """

    width_px: int = 1280
    height_px: int = 1024
    nominal_scale_mm_per_px: float = 0.0052
    blur_sigma_px: float = 1.5
    defocus_radius_px: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    distortion_centre_u_px: float = 0.0
    distortion_centre_v_px: float = 0.0
    vignetting: float = 0.0
    samples_per_px: int = 2
    pixel_integration: str = "gaussian-corrected"

    def __post_init__(self):
        for f in ("width_px", "height_px"):
            v = getattr(self, f)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 2 <= v <= 20000:
                raise ConfigError(f"camera.{f}", v, "an integer in 2 .. 20000")
        _num("nominal_scale_mm_per_px", self.nominal_scale_mm_per_px, 0.0, 10.0, lo_open=True,
             allowed="a number in (0, 10] mm")
        _num("blur_sigma_px", self.blur_sigma_px, 0.0, 50.0)
        _num("defocus_radius_px", self.defocus_radius_px, 0.0, 100.0)
        _num("k1", self.k1, -0.5, 0.5)
        _num("k2", self.k2, -0.5, 0.5)
        _num("distortion_centre_u_px", self.distortion_centre_u_px, -self.width_px / 2, self.width_px / 2)
        _num("distortion_centre_v_px", self.distortion_centre_v_px, -self.height_px / 2, self.height_px / 2)
        _num("vignetting", self.vignetting, 0.0, 0.999)
        v = self.samples_per_px
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 1 <= v <= 8:
            raise ConfigError("camera.samples_per_px", v, "an integer in 1 .. 8")
        if self.pixel_integration not in PIXEL_INTEGRATIONS:
            raise ConfigError("camera.pixel_integration", self.pixel_integration,
                              f"one of {', '.join(PIXEL_INTEGRATIONS)}")

    @property
    def quadrature(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Nodes in [0, 1] and weights per pixel axis, and the PSF variance they add, px^2."""
        if self.pixel_integration in ("gaussian", "gaussian-corrected"):
            return np.array([0.5]), np.array([1.0]), 1.0 / 12.0
        x, w = np.polynomial.legendre.leggauss(self.samples_per_px)
        return (x + 1.0) / 2.0, w / 2.0, 0.0

    @property
    def shape_hw(self) -> tuple[int, int]:
        return (self.height_px, self.width_px)

    @property
    def half_diagonal_px(self) -> float:
        return 0.5 * math.hypot(self.width_px, self.height_px)

    @property
    def distorted(self) -> bool:
        return self.k1 != 0.0 or self.k2 != 0.0

    def distortion_factor(self, du, dv):
        """1 + k1 rho^2 + k2 rho^4 at sensor offsets (du, dv) from the distortion's centre, px."""
        rho2 = (du * du + dv * dv) / self.half_diagonal_px ** 2
        return 1.0 + rho2 * (self.k1 + self.k2 * rho2)

    def ideal_offsets(self, du, dv):
        """Where an ideal lens would image what the sensor sees at offsets (du, dv) from the
        frame centre, px: c + (d - c) (1 + k1 rho^2 + k2 rho^4) (module docstring)."""
        cu, cv = self.distortion_centre_u_px, self.distortion_centre_v_px
        fac = self.distortion_factor(du - cu, dv - cv)
        return cu + (du - cu) * fac, cv + (dv - cv) * fac

    def vignetting_map(self) -> np.ndarray | None:
        """Relative irradiance (H, W) at pixel centres, or None without vignetting."""
        if not self.vignetting:
            return None
        du = np.arange(self.width_px) + 0.5 - self.width_px / 2.0
        dv = np.arange(self.height_px) + 0.5 - self.height_px / 2.0
        rho2 = (du[None, :] ** 2 + dv[:, None] ** 2) / self.half_diagonal_px ** 2
        return 1.0 - self.vignetting * rho2

    def defocus_kernel(self) -> np.ndarray | None:
        """Pixel-integrated uniform disk (odd square, sums to 1), or None when in focus."""
        r = self.defocus_radius_px
        if r <= 0:
            return None
        half = int(math.ceil(r + 0.5))
        ss = 16  # sub-samples per pixel axis: area error ~ 1 / ss^2 of the rim pixels
        t = (np.arange((2 * half + 1) * ss) + 0.5) / ss - (half + 0.5)
        inside = (t[None, :] ** 2 + t[:, None] ** 2) <= r * r
        k = inside.reshape(2 * half + 1, ss, 2 * half + 1, ss).mean(axis=(1, 3))
        if k.sum() == 0:  # a disk smaller than a sub-sample: a single pixel
            k[half, half] = 1.0
        return k / k.sum()

    @property
    def margin_px(self) -> int:
        """Extra border rendered so that the defocus disk sees real content at the edges."""
        return 0 if self.defocus_radius_px <= 0 else int(math.ceil(self.defocus_radius_px + 0.5))

    def to_dict(self) -> dict:
        d = asdict(self)
        # written only when set: frame.json files and frame caches of a centred lens read
        # (and compare) as they did before the centre was a parameter
        for f in ("distortion_centre_u_px", "distortion_centre_v_px"):
            if d[f] == 0.0:
                del d[f]
        return d
