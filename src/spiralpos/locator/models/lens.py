"""The lens model: the lens's distortion and the view's projection (a tilted camera).

Convention (the twin's, :mod:`spiralpos.twin.optics`): the sensor point at offset
d = (u', v') from the frame centre (u' = col + 0.5 - W/2, v' = row + 0.5 - H/2 at pixel
centres) sees the screen point that an ideal lens would image at

    d + (d - c)(k1 rho^2 + k2 rho^4),    rho = ``|d - c|`` / (half the frame's diagonal),

c the distortion's centre (zero for a centred lens), so the displacement of what a pixel
sees is delta(d) = (d - c)(k1 rho^2 + k2 rho^4), px.  A lens whose elements are not on one
axis adds the tangential (decentring) terms of Brown and Conrady: with (x, y) = (d - c) / R
(R half the diagonal), R (2 p1 x y + p2 (rho^2 + 2 x^2), p1 (rho^2 + 2 y^2) + 2 p2 x y).
To first order they are a tilt's keystone (p2 along u is -3 p2 / R of it) plus a field
that turns the lattice across the frame ((-p2 y^2, p2 x y) R and its p1 twin), which no
tilt makes: p = 1e-4 calibrated as a keystone left fixes 40-90 nm off (twin, 12 views).

Why it matters: the lattice phase at a pixel is k . (d + delta(d)) + psi.  The lattice
stage fits one plane wave to the whole frame, so it reads the weighted mean of k . delta
as a phase (a position) and its mean slope as scale and rotation.  With the weight
symmetric about the centre the mean of the odd field delta vanishes; the spiral's dark
lines make it asymmetric, and at k1 = 1e-3 (0.8 px in the corners) the lattice fix was
off by up to 110 nm at 115 sigma (twin, 6 random poses).

Where each part lives:

* this module: the model (:func:`displacement_px`, :func:`view_displacement_px`) and the
  check of its coefficients;
* :func:`spiralpos.locator.lattice.lens.correct_lattice`: the lattice stage's refinement
  replayed on the ideal lattice seen through a known lens; its report minus its start is
  the lens's share of the measurement, subtracted; ``lattice_bend`` beside it: whether a
  view is straight, for a camera.json without a lens;
* :mod:`spiralpos.locator.uncertainty`: what the lens's calibration error adds to a fix's
  covariance;
* :mod:`spiralpos.calibration.lens`: the calibration of k1, k2, p1, p2, the centre and the
  projection from frames of the screen.

A camera tilted against the screen sees it through a projection (the twin's
:mod:`spiralpos.twin.optics`): what the ideal lens images at x (after the distortion above)
is, in the pose's similarity frame, the screen point X = (I + N) x / (1 + p . x), with N =
[[a, s], [s, -a]] the view's stretch (a tilt t stretches it by 1 - cos t across the tilt's
axis: 150 ppm at 1 degree) and p the keystone (t / D per px, D the lens's distance from the
screen in object-space px: a lens 50 mm away tilted by 0.1 degree has 1.8e-7 / px).  The
keystone is the one that matters: its mean over the lit weight is a displacement that
changes with the lines in view, and a calibrated camera tilted by 0.05 degree at 50 mm gave
fixes a median 56 nm off (0.1 degree: 100 nm, 9 of 19 off by more than 100 nm) while
passing every check.  The replay of :func:`correct_lattice` takes the projection as it
takes the lens (``stretch``, ``keystone_per_px``); both are calibrated from the lattice with
the lens (:mod:`spiralpos.calibration.lens`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from ...errors import ConfigError

__all__ = ["check_coefficients", "displacement_px", "view_displacement_px"]


def check_coefficients(k1: object, k2: object, name: str = "camera.lens") -> tuple[float, float]:
    """(k1, k2) as floats, or a ConfigError with one line.

    Parameters
    ----------
    k1, k2 : object
        The radial coefficients, relative (at rho = 1, half the frame's diagonal).
    name : str
        Where they come from, for the message.

    Returns
    -------
    (float, float)
        (k1, k2).

    Raises
    ------
    ConfigError
        A coefficient is not a finite number in -0.5 .. 0.5.
    """
    out = []
    for n, v in (("k1", k1), ("k2", k2)):
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float, np.floating, np.integer))
            or not math.isfinite(v)
            or abs(float(v)) > 0.5
        ):
            raise ConfigError(f"{name}.{n}", v, "a finite number in -0.5 .. 0.5")
        out.append(float(v))
    return out[0], out[1]


def displacement_px(
    du: ArrayLike,
    dv: ArrayLike,
    shape_hw: tuple[int, int],
    k1: float,
    k2: float,
    centre: tuple[float, float] = (0.0, 0.0),
    tangential: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """delta(d) at sensor offsets (du, dv) px from the frame centre: (ddu, ddv), px.

    delta(d) = (d - c)(k1 rho^2 + k2 rho^4), rho = ``|d - c|`` over half the diagonal, plus the
    tangential terms (module docstring).

    Parameters
    ----------
    du, dv : array_like
        The sensor offsets from the frame centre, px.
    shape_hw : (int, int)
        The frame's (H, W), px.
    k1, k2 : float
        The radial coefficients, relative.
    centre : (float, float)
        The distortion's centre c from the frame centre, px (a decentred lens).
    tangential : (float, float)
        (p1, p2), the decentring terms, relative.

    Returns
    -------
    ddu, ddv : ndarray
        The displacement, px.
    """
    h, w = shape_hw
    inv_r2 = 4.0 / (float(h) * h + float(w) * w)
    du = np.asarray(du, float) - centre[0]
    dv = np.asarray(dv, float) - centre[1]
    rho2 = (du * du + dv * dv) * inv_r2
    f = rho2 * (k1 + k2 * rho2)
    ddu, ddv = du * f, dv * f
    p1, p2 = (float(c) for c in tangential)
    if p1 or p2:
        inv_r = math.sqrt(inv_r2)
        ddu = ddu + (2.0 * p1 * du * dv + p2 * (3.0 * du * du + dv * dv)) * inv_r
        ddv = ddv + (p1 * (du * du + 3.0 * dv * dv) + 2.0 * p2 * du * dv) * inv_r
    return ddu, ddv


def view_displacement_px(
    du: ArrayLike,
    dv: ArrayLike,
    shape_hw: tuple[int, int],
    k1: float = 0.0,
    k2: float = 0.0,
    centre: tuple[float, float] = (0.0, 0.0),
    *,
    stretch: tuple[float, float] = (0.0, 0.0),
    keystone_per_px: tuple[float, float] = (0.0, 0.0),
    tangential: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """What the pixel at offset (du, dv) px sees minus (du, dv), px.

    The lens's field (:func:`displacement_px`, radial and ``tangential``), then the view's
    projection X = (I + N) x / (1 + p . x) (module docstring).

    Parameters
    ----------
    du, dv : array_like
        The sensor offsets from the frame centre, px.
    shape_hw : (int, int)
        The frame's (H, W), px.
    k1, k2 : float
        The radial coefficients, relative.
    centre : (float, float)
        The distortion's centre from the frame centre, px.
    stretch : (float, float)
        (a, s) of the view's stretch N = [[a, s], [s, -a]], relative.
    keystone_per_px : (float, float)
        The view's keystone p, 1 / px.
    tangential : (float, float)
        (p1, p2), the decentring terms, relative.

    Returns
    -------
    ddu, ddv : ndarray
        The displacement, px.
    """
    du = np.asarray(du, float)
    dv = np.asarray(dv, float)
    xu, xv = du, dv
    if k1 != 0.0 or k2 != 0.0 or any(float(c) != 0.0 for c in tangential):
        ddu, ddv = displacement_px(du, dv, shape_hw, k1, k2, centre, tangential)
        xu, xv = du + ddu, dv + ddv
    a, s = (float(c) for c in stretch)
    pu, pv = (float(c) for c in keystone_per_px)
    if a or s or pu or pv:
        q = 1.0 / (1.0 + pu * xu + pv * xv)
        xu, xv = ((1.0 + a) * xu + s * xv) * q, (s * xu + (1.0 - a) * xv) * q
    return xu - du, xv - dv
