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
ideal lens would image at d (1 + k1 rho^2 + k2 rho^4), rho = ``|d|`` / (half-diagonal of the
frame).  A decentred lens (``distortion_centre_u_px``, ``_v_px``: the distortion's centre c
off the frame centre) bends about c instead: d -> c + (d - c)(1 + k1 rho^2 + k2 rho^4) with
rho = ``|d - c|`` / (half-diagonal).  A lens whose elements are not on one axis adds the
tangential (decentring) terms of Brown and Conrady, p1 and p2: with (x, y) = (d - c) / R
(R the half-diagonal), the ideal lens's point moves further by R (2 p1 x y + p2 (rho^2 +
2 x^2), p1 (rho^2 + 2 y^2) + 2 p2 x y).  Vignetting multiplies the irradiance by 1 - vignetting rho^2 (so ``vignetting``
is the relative loss in the corners).

A tilted camera (``tilt_u_rad``, ``tilt_v_rad``: the sensor turned about its v axis, which
tilts its u axis out of the screen's plane, then about its u axis) sees the screen through a
plane-to-plane projection.  What the ideal lens images at offset d (after the distortion
above) is the screen point where the ray through d meets the screen, in object-space pixels
from the point the optical axis meets (:meth:`CameraModel.object_offsets`): with the
entrance pupil ``working_distance_mm`` from the screen along the axis, the ray's direction
is R (d, D) (D the distance in object-space pixels); at ``working_distance_mm`` = inf (a
telecentric lens, the default) the projection is along the axis, an affine map.  Either is
exactly a homography X(d) = A d / (1 + p . d): A stretches the view by about 1 / cos(tilt)
across the tilt's axis, p = tilt / D makes the keystone (the scale changes across the
field).  The pose's (x, y) stays the screen point at the frame's centre; its scale and
rotation are those before the projection (:meth:`CameraModel.centre_jacobian` gives the
projection's linear part there).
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
    p1, p2 : float
        Tangential (decentring) distortion coefficients (module docstring), dimensionless
        (normalised to the half-diagonal: p = 1e-4 moves the corners by ~0.25 px).
    distortion_centre_u_px, distortion_centre_v_px : float
        Centre of the distortion from the frame centre, px (a decentred lens; see the
        module docstring); within the frame.
    vignetting : float
        Relative irradiance loss in the frame's corners, in [0, 1).
    tilt_u_rad, tilt_v_rad : float
        The camera's tilt against the screen (module docstring): about the sensor's v axis
        (the u axis leaves the screen's plane), then about its u axis, rad; within 0.2.
    working_distance_mm : float
        Distance of the lens's entrance pupil from the screen along the optical axis at the
        nominal scale, mm (> 1); inf (the default): telecentric.  With a tilt, it sets the
        keystone.  A view at another scale is taken as one from another height, the
        distance in proportion (the keystone per pixel is the same).
    pixel_integration : str
        How the pixel-area integral of the blurred screen is computed:

        * ``"gaussian-corrected"`` (default): the pixel box folded into the PSF as a
          Gaussian of the same variance (1/12 px^2 per axis), one node per pixel, plus
          the next term of the box's cumulant series (-(1/2880)(d^4/du^4 + d^4/dv^4), by
          a 7-point stencil on the band-limited image).  Residual 1.2e-5 of the contrast
          at blur 1.5 px, 1.2e-4 at 1 px: 3 to 7 times below 2 x 2 Gauss-Legendre nodes,
          at about a third of their cost;
        * ``"gauss-legendre"``: ``samples_per_px ** 2`` nodes (converges to the exact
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
    p1: float = 0.0
    p2: float = 0.0
    distortion_centre_u_px: float = 0.0
    distortion_centre_v_px: float = 0.0
    vignetting: float = 0.0
    tilt_u_rad: float = 0.0
    tilt_v_rad: float = 0.0
    working_distance_mm: float = math.inf
    samples_per_px: int = 2
    pixel_integration: str = "gaussian-corrected"

    def __post_init__(self):
        for f in ("width_px", "height_px"):
            v = getattr(self, f)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 2 <= v <= 20000:
                raise ConfigError(f"camera.{f}", v, "an integer in 2 .. 20000")
        _num(
            "nominal_scale_mm_per_px",
            self.nominal_scale_mm_per_px,
            0.0,
            10.0,
            lo_open=True,
            allowed="a number in (0, 10] mm",
        )
        _num("blur_sigma_px", self.blur_sigma_px, 0.0, 50.0)
        _num("defocus_radius_px", self.defocus_radius_px, 0.0, 100.0)
        _num("k1", self.k1, -0.5, 0.5)
        _num("k2", self.k2, -0.5, 0.5)
        _num("p1", self.p1, -0.05, 0.05)
        _num("p2", self.p2, -0.05, 0.05)
        _num("distortion_centre_u_px", self.distortion_centre_u_px, -self.width_px / 2, self.width_px / 2)
        _num("distortion_centre_v_px", self.distortion_centre_v_px, -self.height_px / 2, self.height_px / 2)
        _num("vignetting", self.vignetting, 0.0, 0.999)
        _num("tilt_u_rad", self.tilt_u_rad, -0.2, 0.2)
        _num("tilt_v_rad", self.tilt_v_rad, -0.2, 0.2)
        wd = self.working_distance_mm
        if not (
            isinstance(wd, (int, float, np.floating, np.integer))
            and not isinstance(wd, bool)
            and wd > 1.0
            and not math.isnan(wd)
        ):
            raise ConfigError("camera.working_distance_mm", wd, "a number > 1 mm, or inf (telecentric)")
        v = self.samples_per_px
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or not 1 <= v <= 8:
            raise ConfigError("camera.samples_per_px", v, "an integer in 1 .. 8")
        if self.pixel_integration not in PIXEL_INTEGRATIONS:
            raise ConfigError(
                "camera.pixel_integration", self.pixel_integration, f"one of {', '.join(PIXEL_INTEGRATIONS)}"
            )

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
        return self.k1 != 0.0 or self.k2 != 0.0 or self.p1 != 0.0 or self.p2 != 0.0

    def distortion_factor(self, du, dv):
        """1 + k1 rho^2 + k2 rho^4 at sensor offsets (du, dv) from the distortion's centre, px."""
        rho2 = (du * du + dv * dv) / self.half_diagonal_px**2
        return 1.0 + rho2 * (self.k1 + self.k2 * rho2)

    def ideal_offsets(self, du, dv):
        """Where an ideal lens would image what the sensor sees at offsets (du, dv) from the
        frame centre, px: c + (d - c) (1 + k1 rho^2 + k2 rho^4), plus the tangential terms
        (module docstring)."""
        cu, cv = self.distortion_centre_u_px, self.distortion_centre_v_px
        fac = self.distortion_factor(du - cu, dv - cv)
        iu, iv = cu + (du - cu) * fac, cv + (dv - cv) * fac
        if self.p1 == 0.0 and self.p2 == 0.0:
            return iu, iv
        x, y = du - cu, dv - cv  # px; R (2 p1 x y / R^2 + ...) = (2 p1 x y + ...) / R
        inv_r = 1.0 / self.half_diagonal_px
        return (
            iu + (2.0 * self.p1 * x * y + self.p2 * (3.0 * x * x + y * y)) * inv_r,
            iv + (self.p1 * (x * x + 3.0 * y * y) + 2.0 * self.p2 * x * y) * inv_r,
        )

    @property
    def tilted(self) -> bool:
        return self.tilt_u_rad != 0.0 or self.tilt_v_rad != 0.0

    def _tilt_rotation(self) -> np.ndarray:
        cb, sb = math.cos(self.tilt_u_rad), math.sin(self.tilt_u_rad)
        ca, sa = math.cos(self.tilt_v_rad), math.sin(self.tilt_v_rad)
        ry = np.array([[cb, 0.0, sb], [0.0, 1.0, 0.0], [-sb, 0.0, cb]])  # about v: u leaves the plane
        rx = np.array([[1.0, 0.0, 0.0], [0.0, ca, sa], [0.0, -sa, ca]])  # about u
        return rx @ ry

    def object_offsets(self, du, dv):
        """The screen point the ideal image point at offsets (du, dv) px from the frame
        centre lies on, in object-space px from where the optical axis meets the screen
        (module docstring): (du, dv) itself for an untilted camera."""
        if not self.tilted:
            return du, dv
        r = self._tilt_rotation()
        du = np.asarray(du, float)
        dv = np.asarray(dv, float)
        a = r[:, 2]  # the optical axis, in screen axes
        px = r[0, 0] * du + r[0, 1] * dv  # the sensor point, in screen axes
        py = r[1, 0] * du + r[1, 1] * dv
        pz = r[2, 0] * du + r[2, 1] * dv
        if math.isinf(self.working_distance_mm):
            # projected along the axis onto the screen
            return px - pz / a[2] * a[0], py - pz / a[2] * a[1]
        # the distance in object-space px: at the nominal scale, and the same at every
        # scale (a view at another scale is one from another height, D in proportion)
        d = self.working_distance_mm / self.nominal_scale_mm_per_px
        # the ray from the pupil through the sensor point, R (d, D), meets the screen
        # (z = D a_z) at D a_z / r_z times its direction; minus where the axis meets it
        rz = pz + d * a[2]
        t = d * a[2] / rz
        return t * (px + d * a[0]) - d * a[0], t * (py + d * a[1]) - d * a[1]

    def centre_jacobian(self) -> np.ndarray:
        """d(object offsets) / d(ideal offsets) at the frame centre (2 x 2): the projection's
        linear part (identity for an untilted camera)."""
        h = 1e-3
        cols = []
        for du, dv in ((h, 0.0), (0.0, h)):
            xp = self.object_offsets(np.array(du), np.array(dv))
            xm = self.object_offsets(np.array(-du), np.array(-dv))
            cols.append([(float(xp[0]) - float(xm[0])) / (2 * h), (float(xp[1]) - float(xm[1])) / (2 * h)])
        return np.array(cols).T

    def vignetting_map(self) -> np.ndarray | None:
        """Relative irradiance (H, W) at pixel centres, or None without vignetting."""
        if not self.vignetting:
            return None
        du = np.arange(self.width_px) + 0.5 - self.width_px / 2.0
        dv = np.arange(self.height_px) + 0.5 - self.height_px / 2.0
        rho2 = (du[None, :] ** 2 + dv[:, None] ** 2) / self.half_diagonal_px**2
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
        for f in ("p1", "p2", "distortion_centre_u_px", "distortion_centre_v_px", "tilt_u_rad", "tilt_v_rad"):
            if d[f] == 0.0:
                del d[f]
        if math.isinf(d["working_distance_mm"]):
            del d["working_distance_mm"]
        return d
