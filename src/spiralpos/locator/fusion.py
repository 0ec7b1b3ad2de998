"""Coarse plus fine: the absolute pose from the spiral fit and the lattice.

The lattice gives, for each of its two wave vectors, the phase at the frame centre and
the wave vector itself.  The coarse fit chooses the rotation among theta_lattice + k 90
degrees; that fixes which wave vector (and sign) belongs to the screen's x axis and
which to y.  For the screen-x wave vector k_x = (2 pi s / p) (cos theta, -sin theta) the
image holds cos(k_x . u' + Phi_x) with Phi_x = 2 pi (x - delta_x) / p - pi (pixel centres
at (j + 1/2) p; delta_x the camera's lattice offset), so

    x = p (Phi_x + pi) / (2 pi) + delta_x + n p,

with the integer n from the coarse x; likewise y with k_y = (2 pi s / p)(sin theta, cos theta).
Rotation and scale come from both wave vectors, weighted by their variances.  The
covariance is propagated linearly from the lattice's (phase, k_u, k_v) covariances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..geometry import wrap_angle_rad

__all__ = ["FineFix", "fuse", "lattice_candidates"]


@dataclass(frozen=True)
class FineFix:
    x_mm: float
    y_mm: float
    theta_rad: float
    scale_mm_per_px: float
    covariance: np.ndarray
    coarse_minus_fine_mm: tuple[float, float]


def lattice_candidates(lattice, pitch_mm: float):
    """(scale, [theta + k pi/2 for k in 0..3]) from a lattice result."""
    k = lattice.k_rad_per_px
    kl = np.hypot(k[:, 0], k[:, 1])
    scale = pitch_mm * float(kl.mean()) / (2.0 * math.pi)
    th0 = -math.atan2(k[0, 1], k[0, 0])
    return scale, [float(wrap_angle_rad(th0 + m * math.pi / 2.0)) for m in range(4)]


def _pick(lattice, pred):
    """Row and sign of the lattice wave vector closest to the predicted direction."""
    k = lattice.k_rad_per_px
    dots = k @ pred
    i = int(np.argmax(np.abs(dots)))
    return i, (1.0 if dots[i] > 0 else -1.0)


def fuse(lattice, theta_coarse: float, xy_coarse_mm, pitch_mm: float, *,
         offset_mm=(0.0, 0.0), offset_sigma_mm=(0.0, 0.0)) -> FineFix:
    """Absolute pose from the lattice and the coarse fix (see the module docstring)."""
    p = pitch_mm
    c, s = math.cos(theta_coarse), math.sin(theta_coarse)
    ix, sx = _pick(lattice, np.array([c, -s]))
    iy, sy = _pick(lattice, np.array([s, c]))
    kx = sx * lattice.k_rad_per_px[ix]
    ky = sy * lattice.k_rad_per_px[iy]
    phx = sx * lattice.phase_rad[ix]
    phy = sy * lattice.phase_rad[iy]
    cov6 = np.zeros((6, 6))
    cov6[:3, :3] = lattice.cov[ix]
    cov6[3:, 3:] = lattice.cov[iy]
    # position modulo the pitch, then the integer from the coarse fix
    xf = p * (phx + math.pi) / (2 * math.pi) + offset_mm[0]
    yf = p * (phy + math.pi) / (2 * math.pi) + offset_mm[1]
    x = xf + p * round((xy_coarse_mm[0] - xf) / p)
    y = yf + p * round((xy_coarse_mm[1] - yf) / p)
    # rotation and scale from each wave vector
    nx2, ny2 = float(kx @ kx), float(ky @ ky)
    thx = -math.atan2(kx[1], kx[0])
    thy = math.atan2(ky[0], ky[1])
    thy = thx + float(wrap_angle_rad(thy - thx))
    j_thx = np.array([0.0, kx[1] / nx2, -kx[0] / nx2])   # d thx / d(phase, ku, kv)
    j_thy = np.array([0.0, ky[1] / ny2, -ky[0] / ny2])
    j_sx = np.array([0.0, kx[0], kx[1]]) * p / (2 * math.pi * math.sqrt(nx2))
    j_sy = np.array([0.0, ky[0], ky[1]]) * p / (2 * math.pi * math.sqrt(ny2))
    var_thx = float(j_thx @ cov6[:3, :3] @ j_thx)
    var_thy = float(j_thy @ cov6[3:, 3:] @ j_thy)
    wx = 1.0 / max(var_thx, 1e-30)
    wy = 1.0 / max(var_thy, 1e-30)
    ax, ay = wx / (wx + wy), wy / (wx + wy)
    theta = float(wrap_angle_rad(ax * thx + ay * thy))
    var_sx = float(j_sx @ cov6[:3, :3] @ j_sx)
    var_sy = float(j_sy @ cov6[3:, 3:] @ j_sy)
    bx = (1.0 / max(var_sx, 1e-40)) / (1.0 / max(var_sx, 1e-40) + 1.0 / max(var_sy, 1e-40))
    scale = bx * p * math.sqrt(nx2) / (2 * math.pi) + (1 - bx) * p * math.sqrt(ny2) / (2 * math.pi)
    # linear propagation to (x, y, theta, s)
    jac = np.zeros((4, 6))
    jac[0, 0] = p / (2 * math.pi)
    jac[1, 3] = p / (2 * math.pi)
    jac[2, :3], jac[2, 3:] = ax * j_thx, ay * j_thy
    jac[3, :3], jac[3, 3:] = bx * j_sx, (1 - bx) * j_sy
    cov = jac @ cov6 @ jac.T
    cov[0, 0] += offset_sigma_mm[0] ** 2
    cov[1, 1] += offset_sigma_mm[1] ** 2
    return FineFix(float(x), float(y), theta, float(scale), cov,
                   (float(xy_coarse_mm[0] - x), float(xy_coarse_mm[1] - y)))
