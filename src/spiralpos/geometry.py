"""Logarithmic-spiral mathematics: pure functions, no I/O, no image code.

A spiral with amplitude ``a_mm``, divergence ``b``, ``arms`` interleaved arms and a phase
``phase_rad``, centred at ``centre_mm``, is the set of points

    P_k(t) = centre + a e^(b t) (cos(t + phase + 2 pi k / N), sin(t + phase + 2 pi k / N))

for k = 0 .. N-1 and real t.  Coordinates are those of whatever plane the caller works in
(the screen frame of the design notes, y down, in the project; the paper's Matlab frame in
the paper reproduction); the formulas do not care about the handedness.

Closed forms used here (all exact):

* constant angle between radius and tangent: alpha = arctan(1 / b);
* curvature: kappa = 1 / (r sqrt(1 + b^2));
* arc length from the centre to t: s(t) = a sqrt(1 + b^2) e^(b t) / b, hence equal-arc
  sampling by inverting s;
* radial spacing of consecutive arms along a ray: q r with q = e^(2 pi b / N) - 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import ConfigError

__all__ = ["LogSpiral", "ArmAssignment", "wrap_angle_rad"]

TWO_PI = 2.0 * math.pi
MAX_B = 10.0


def wrap_angle_rad(angle_rad: ArrayLike, period_rad: float = TWO_PI) -> np.ndarray:
    """Wrap angles into [-period/2, period/2).

    Parameters
    ----------
    angle_rad : array_like
        The angles, rad.
    period_rad : float
        The period, rad (default 2 pi).

    Returns
    -------
    ndarray
        The wrapped angles, rad.
    """
    return (np.asarray(angle_rad, dtype=float) + period_rad / 2.0) % period_rad - period_rad / 2.0


@dataclass(frozen=True)
class ArmAssignment:
    """Which arm a point lies nearest to, and how far off it is.

    Attributes
    ----------
    arm : ndarray of int
        Index k in 0 .. N-1 of the nearest arm (along the ray from the centre).
    phase_residual_rad : ndarray
        Angular offset of the point from that arm, in [-pi/N, pi/N); zero on the arm.
    t : ndarray
        Spiral parameter t of the arm point on the same ray (same radius direction).
    signed_distance_mm : ndarray
        First-order perpendicular distance to that arm, r b phase_residual / sqrt(1 + b^2),
        in mm; positive when the point lies on the centre side of the arm.  The neglected
        term is of order distance^2 / r.
    """

    arm: np.ndarray
    phase_residual_rad: np.ndarray
    t: np.ndarray
    signed_distance_mm: np.ndarray


@dataclass(frozen=True)
class LogSpiral:
    """An N-arm logarithmic spiral r = a e^(b t).

    Parameters
    ----------
    a_mm : float
        Amplitude: the radius at t = 0, in mm (> 0).
    b : float
        Divergence, dimensionless (> 0).
    arms : int
        Number N of interleaved arms (>= 1).
    phase_rad : float
        Polar angle of arm 0 at t = 0.
    centre_mm : (float, float)
        Centre of the spiral in the caller's plane, mm.
    """

    a_mm: float
    b: float
    arms: int = 1
    phase_rad: float = 0.0
    centre_mm: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if not (math.isfinite(self.a_mm) and self.a_mm > 0):
            raise ConfigError("spiral.a_mm", self.a_mm, "a finite number > 0")
        # beyond b = 10 (alpha < 5.7 degrees) the arms are nearly radial lines and one
        # winding spans a radius ratio above e^62: no use as a pattern, and overflow-prone
        if not (math.isfinite(self.b) and 0 < self.b <= MAX_B):
            raise ConfigError("spiral.b", self.b, f"in (0, {MAX_B:g}]")
        if int(self.arms) != self.arms or self.arms < 1:
            raise ConfigError("spiral.arms", self.arms, "an integer >= 1")
        if not math.isfinite(self.phase_rad):
            raise ConfigError("spiral.phase_rad", self.phase_rad, "finite")
        if len(self.centre_mm) != 2 or not all(math.isfinite(c) for c in self.centre_mm):
            raise ConfigError("spiral.centre_mm", self.centre_mm, "two finite numbers")

    # -- constants ---------------------------------------------------------------------
    @property
    def alpha_rad(self) -> float:
        """Constant angle between radius vector and tangent, arctan(1 / b) (paper Eq. 2)."""
        return math.atan(1.0 / self.b)

    @property
    def spacing_ratio(self) -> float:
        """q such that consecutive arms along a ray are q r apart: e^(2 pi b / N) - 1."""
        return math.expm1(TWO_PI * self.b / self.arms)

    def radial_spacing_mm(self, r_mm):
        """Distance along a ray from an arm at radius r to the next arm outwards, q r."""
        return self.spacing_ratio * np.asarray(r_mm, dtype=float)

    # -- curve -----------------------------------------------------------------------
    def radius_mm(self, t):
        return self.a_mm * np.exp(self.b * np.asarray(t, dtype=float))

    def t_at_radius(self, r_mm):
        return np.log(np.asarray(r_mm, dtype=float) / self.a_mm) / self.b

    def polar_angle_rad(self, t: ArrayLike, arm: int = 0) -> np.ndarray:
        return np.asarray(t, dtype=float) + self.phase_rad + TWO_PI * arm / self.arms

    def point_mm(self, t: ArrayLike, arm: int = 0) -> np.ndarray:
        """Points of arm ``arm`` at parameters ``t``; shape (..., 2)."""
        r = self.radius_mm(t)
        th = self.polar_angle_rad(t, arm)
        return np.stack([self.centre_mm[0] + r * np.cos(th), self.centre_mm[1] + r * np.sin(th)], axis=-1)

    def tangent(self, t: ArrayLike, arm: int = 0) -> np.ndarray:
        """Unit tangent in the direction of increasing t; shape (..., 2)."""
        th = self.polar_angle_rad(t, arm)
        c, s = np.cos(th), np.sin(th)
        k = 1.0 / math.hypot(1.0, self.b)
        return np.stack([(self.b * c - s) * k, (self.b * s + c) * k], axis=-1)

    def normal(self, t: ArrayLike, arm: int = 0) -> np.ndarray:
        """Unit normal: the tangent turned by +90 degrees; it points towards the centre side."""
        tg = self.tangent(t, arm)
        return np.stack([-tg[..., 1], tg[..., 0]], axis=-1)

    def curvature_per_mm(self, t):
        """Curvature 1 / (r sqrt(1 + b^2)), in 1/mm."""
        return 1.0 / (self.radius_mm(t) * math.hypot(1.0, self.b))

    def arc_length_mm(self, t0, t1):
        """Arc length along one arm from t0 to t1 (signed), mm."""
        k = self.a_mm * math.hypot(1.0, self.b) / self.b
        return k * (np.exp(self.b * np.asarray(t1, float)) - np.exp(self.b * np.asarray(t0, float)))

    def t_at_arc_length(self, s_from_centre_mm):
        """Inverse of the arc length measured from the centre (t = -inf)."""
        k = self.a_mm * math.hypot(1.0, self.b) / self.b
        return np.log(np.asarray(s_from_centre_mm, dtype=float) / k) / self.b

    def sample_equal_arc(self, t_start: float, t_stop: float, d_mm: float, arm: int = 0) -> np.ndarray:
        """Parameters t of points d_mm apart along the arm, from t_start up to t_stop.

        Exact: the arc length from the centre is a sqrt(1+b^2) e^(bt) / b, inverted in
        closed form.  Returns the parameters (use :meth:`point_mm` for the points).
        """
        if not (math.isfinite(d_mm) and d_mm > 0):
            raise ConfigError("d_mm", d_mm, "a finite number > 0")
        if not t_stop > t_start:
            raise ConfigError("t_stop", t_stop, f"> t_start = {t_start}")
        k = self.a_mm * math.hypot(1.0, self.b) / self.b
        s0 = k * math.exp(self.b * t_start)
        s1 = k * math.exp(self.b * t_stop)
        n = int(math.floor((s1 - s0) / d_mm)) + 1
        return self.t_at_arc_length(s0 + d_mm * np.arange(n))

    # -- points to arms -----------------------------------------------------------------
    def assign(self, points_mm: ArrayLike) -> ArmAssignment:
        """Nearest arm along the ray through each point, its phase residual and distance.

        The phase residual is rho = phi - phase - ln(r/a)/b wrapped to the arm period
        2 pi / N; in log-polar coordinates the spiral is a straight line, so the
        perpendicular distance is r b rho / sqrt(1 + b^2) to first order.
        """
        p = np.asarray(points_mm, dtype=float)
        dx = p[..., 0] - self.centre_mm[0]
        dy = p[..., 1] - self.centre_mm[1]
        r = np.hypot(dx, dy)
        with np.errstate(divide="ignore"):
            t_ray = np.log(r / self.a_mm) / self.b
        phi = np.arctan2(dy, dx)
        rho = phi - self.phase_rad - t_ray
        period = TWO_PI / self.arms
        arm = np.mod(np.round(rho / period), self.arms).astype(int)
        res = wrap_angle_rad(rho, period)
        t_arm = t_ray + res  # moving along the ray by b r res reaches the arm
        dist = r * self.b * res / math.hypot(1.0, self.b)
        return ArmAssignment(arm=arm, phase_residual_rad=res, t=t_arm, signed_distance_mm=dist)
