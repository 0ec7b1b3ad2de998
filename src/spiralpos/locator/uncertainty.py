"""The covariance budget of a fix, in one place.

The fusion (:mod:`.fusion`) gives the lattice fix's statistical covariance, inflated by the
harmonics' disagreement.  What a fix can be off by beyond that, from what camera.json
knows only to its calibration's precision or what the view holds, is added here:

* the lens: its (k1, k2) calibration error on the scale (:func:`lens_scale_variance`), its
  centre's (:func:`centre_variance_mm2`), its tangential terms'
  (:func:`tangential_variance_mm2`), the projection's (:func:`projection_variance_mm2`);
* a keystone read beyond its noise but within the integrity limit
  (:func:`unexplained_keystone_variance_mm2`);
* a screen edge in view (``BORDER_SYSTEMATIC_MM``);
* the whole budget of a lattice fix (:func:`lattice_fix_covariance`) and of a spiral-only
  fix (:func:`spiral_only_covariance`).

The lens model is :mod:`spiralpos.locator.models.lens`; the reasons for each value are
beside it.  Units: mm^2 for positions, relative (times scale^2) for the scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lattice.curvature import KEYSTONE_NOISE

__all__ = [
    "LatticeBudget",
    "lattice_fix_covariance",
    "spiral_only_covariance",
    "lens_scale_variance",
    "centre_variance_mm2",
    "projection_variance_mm2",
    "tangential_variance_mm2",
    "unexplained_keystone_variance_mm2",
    "CENTRE_SYSTEMATIC_MM",
    "BORDER_SYSTEMATIC_MM",
]


# A decentred lens's centre known to sigma_c px: what an error of it does to a fix is
# mostly one offset (taken by the lattice offsets' and the response's calibration) plus a
# part that changes from view to view, 1.8 nm RMS per px of centre per 1e-3 of k1 (twin:
# 20 views through k1 = 1e-3 with the centre (25, -15) px left out, 52 nm RMS), added to
# each axis's variance as (this * |k1| / 1e-3 * sigma_c)^2
CENTRE_SYSTEMATIC_MM = 1.8e-6


def centre_variance_mm2(camera) -> float:
    """Position variance per axis from the uncertainty of the lens's centre, mm^2.

    Parameters
    ----------
    camera : CameraInfo
        The camera's calibration (camera.json).

    Returns
    -------
    float
        The variance, mm^2 (0 without a lens or a centre uncertainty).
    """
    if not camera.distorted or camera.lens.centre_sigma_px <= 0.0:
        return 0.0
    s = CENTRE_SYSTEMATIC_MM * abs(camera.lens.k1) / 1e-3 * camera.lens.centre_sigma_px
    return float(s * s)


def projection_variance_mm2(lat, camera, scale_mm_per_px: float) -> float:
    """Position variance per axis from the uncertainty of the projection's calibration, mm^2.

    An error dN of the stretch moves the mean displacement the lattice reads by dN <d>, an
    error dp of the keystone by <d d^T> dp (the weight's centroid and second moments,
    ``LatticeFine.weight_moments_px``); the offsets' calibration takes the part common to
    all views, the rest changes with the view.  Taken whole, both axes, independent terms:
    an upper bound.

    Parameters
    ----------
    lat : LatticeFine
        The frame's lattice (its ``weight_moments_px``).
    camera : CameraInfo
        The camera's calibration (camera.json).
    scale_mm_per_px : float
        The camera's scale, mm per px.

    Returns
    -------
    float
        The variance, mm^2.
    """
    sig = tuple(camera.projection.sigma)
    if not camera.projected or not any(v > 0 for v in sig):
        return 0.0
    wu, wv, m_uu, m_uv, m_vv = lat.weight_moments_px
    if not math.isfinite(wu):
        return 0.0
    sa, ss, spu, spv = sig
    # |dN <d>|: N = [[a, s], [s, -a]] is a rotation-free stretch, |dN c| = |(da, ds)| |c|
    c2 = wu * wu + wv * wv
    var_px2 = c2 * (sa * sa + ss * ss)
    # |<d d^T> dp| per component, dp's components independent
    var_px2 += (m_uu * m_uu + m_uv * m_uv) * spu * spu + (m_uv * m_uv + m_vv * m_vv) * spv * spv
    return float(var_px2 * scale_mm_per_px**2)


def tangential_variance_mm2(lat, camera, shape_hw, scale_mm_per_px: float) -> float:
    """Position variance per axis from the uncertainty of the lens's tangential terms, mm^2.

    An error dp1 moves the mean displacement the lattice reads by (2 <uv>, <u^2> + 3 <v^2>)
    dp1 / R, dp2 by (3 <u^2> + <v^2>, 2 <uv>) dp2 / R (the weight's second moments about the
    frame centre, ``LatticeFine.weight_moments_px``; R half the diagonal): in the camera's
    frame, so the offsets' calibration (in the screen's) can not take it for views at other
    rotations.  Taken whole, both terms on both axes: an upper bound.

    Parameters
    ----------
    lat : LatticeFine
        The frame's lattice (its ``weight_moments_px``).
    camera : CameraInfo
        The camera's calibration (camera.json).
    shape_hw : (int, int)
        The frame's (H, W), px.
    scale_mm_per_px : float
        The camera's scale, mm per px.

    Returns
    -------
    float
        The variance, mm^2.
    """
    sig = tuple(camera.lens.tangential_sigma)
    if not any(v != 0.0 for v in camera.lens.tangential) or not any(v > 0 for v in sig):
        return 0.0
    wu, wv, m_uu, m_uv, m_vv = lat.weight_moments_px
    if not math.isfinite(m_uu):
        return 0.0
    h, w = shape_hw
    inv_r = 2.0 / math.hypot(h, w)
    s1, s2 = sig
    var_px2 = ((2 * m_uv) ** 2 + (m_uu + 3 * m_vv) ** 2) * (s1 * inv_r) ** 2
    var_px2 += ((3 * m_uu + m_vv) ** 2 + (2 * m_uv) ** 2) * (s2 * inv_r) ** 2
    return float(var_px2 * scale_mm_per_px**2)


def lens_scale_variance(lat, camera, shape_hw=None) -> float:
    """Relative variance of the scale from the calibration of the lens's distortion.

    The correction's d ln(scale) / d(k1, k2) through camera.json's covariance of (k1, k2).

    The scale a fix reports is the one at the frame's centre; what the lattice sees is a
    mean over the frame, which the distortion stretches by k1 <rho^2> + k2 <rho^4> (0.37 and
    0.17 at the default rig).  An error of 1e-5 in k1 is thus 3.7e-6 of scale; the position
    hardly moves (the distortion is odd about the centre).

    With ``shape_hw``, a lens centre c off the frame's or tangential terms p with a radial k1:
    (2 k1 ``|c|^2`` / R^2)^2 more, c the centre or the one the terms stand for (c = -(p2, p1) R /
    k1, within the frame).  Radial distortion about c is, exactly but for the k2 term,
    radial distortion about the frame centre plus tangential terms p = -k1 (c_v, c_u) / R
    plus a uniform stretch of 2 k1 ``|c|^2`` / R^2 and a shift, and the lattice's tiles take any
    frame's stretch and shift as its own pose: beyond what the k2 term tells them they can not
    tell a decentred lens from a centred one with tangential terms, and the two differ by that
    much in the scale at the frame's centre (a lens of k1 = 1e-3 with p2 = -1e-4 calibrated
    as decentred by 82 px: 17 ppm).

    Parameters
    ----------
    lat : LatticeFine
        The frame's lattice (its ``lens_scale_gradient``).
    camera : CameraInfo
        The camera's calibration (camera.json).
    shape_hw : (int, int), optional
        The frame's (H, W), px: adds the decentring term.

    Returns
    -------
    float
        The variance of ln(scale), relative^2.
    """
    if not camera.distorted:
        return 0.0
    g = np.asarray(lat.lens_scale_gradient, float)
    c = np.asarray(camera.lens.covariance, float)
    var = float(max(g @ c @ g, 0.0))
    k1 = camera.lens.k1
    if shape_hw is None or k1 == 0.0:
        return var
    h, w = shape_hw
    inv_r2 = 4.0 / (float(h) * h + float(w) * w)
    cu, cv = camera.lens.centre_px
    p1, p2 = camera.lens.tangential
    if not (cu or cv) and (p1 or p2):
        r = 1.0 / math.sqrt(inv_r2)
        cu = min(max(-p2 * r / k1, -w / 2.0), w / 2.0)
        cv = min(max(-p1 * r / k1, -h / 2.0), h / 2.0)
    return var + (2.0 * k1 * (cu * cu + cv * cv) * inv_r2) ** 2


def unexplained_keystone_variance_mm2(
    keystone, weight_moments_px, shape_hw, scale_mm_per_px: float, *, noise: float = KEYSTONE_NOISE
) -> float:
    """Position variance per axis from the part of a keystone reading beyond its noise, mm^2.

    A keystone p not in camera.json moves the mean displacement the lattice reads by
    <d d^T> p (the weight's second moments about the frame centre): through a tilt changed
    by 0.02 degree at 50 mm, ~70 ppm across the frame, 20-25 nm.  The reading is the scale's
    change across the frame's width and height, g W and g H with g = -1.5 p; its part beyond
    ``noise`` (relative) is taken as there, both axes, whole: an upper bound.

    Parameters
    ----------
    keystone : (float, float)
        The reading less camera.json's model (relative, across the width and the height).
    weight_moments_px : (float, float, float, float, float)
        ``LatticeFine.weight_moments_px``: centroid (u, v) px, moments (uu, uv, vv) px^2.
    shape_hw : (int, int)
        The frame's shape (H, W), px.
    scale_mm_per_px : float
        The camera's scale, mm per px.
    noise : float
        The keystone reading's noise, relative.

    Returns
    -------
    float
        The variance, mm^2.
    """
    _, _, m_uu, m_uv, m_vv = weight_moments_px
    if not all(math.isfinite(v) for v in tuple(keystone) + (m_uu, m_uv, m_vv)):
        return 0.0
    h, w = shape_hw
    ex = [math.copysign(max(0.0, abs(k) - noise), k) for k in keystone]
    pu, pv = -ex[0] / (1.5 * w), -ex[1] / (1.5 * h)
    du, dv = m_uu * pu + m_uv * pv, m_uv * pu + m_vv * pv
    return float((du * du + dv * dv) * scale_mm_per_px**2)


# The screen's edge in view biases the lattice phase across it by a few nm that the noise
# model does not see (the optics smear the lit/bezel step into the kept area).  Measured on
# 4616 benchmark fixes (docs/performance.md): views crossing the top or bottom edge had an
# RMS y error of 2.19 nm against a reported sigma of 1.24 nm and errors up to 8.4 nm (6.7
# sigma); views crossing the left or right edge were honest (normalised RMS 0.98).  The
# term below, added to the axis normal to a border in view, makes the worst of them < 4 sigma.
BORDER_SYSTEMATIC_MM = 2.5e-6


@dataclass(frozen=True)
class LatticeBudget:
    """The covariance of a lattice fix, and the parts of it the polish takes over.

    Attributes
    ----------
    covariance : ndarray, shape (4, 4)
        (x mm, y mm, theta rad, scale mm/px): the fusion's covariance plus every
        systematic term of this module.
    lens_scale_variance : float
        Relative variance of the scale from the lens's calibration (times scale^2).
    position_variance_mm2 : float
        Per-axis position variance the polish's fit can not see: the distortion centre's,
        an unexplained keystone's and the rolling-shutter reading's, mm^2.
    """

    covariance: np.ndarray
    lens_scale_variance: float
    position_variance_mm2: float


def lattice_fix_covariance(
    fine, lat, camera, shape_hw, borders: tuple[bool, bool], keystone: tuple[float, float]
) -> LatticeBudget:
    """The covariance budget of a lattice fix (the fusion's, plus the systematic terms).

    Parameters
    ----------
    fine : FineFix
        The fusion's result (:func:`spiralpos.locator.fusion.fuse`).
    lat : LatticeFine
        The lattice stage's measurement.
    camera : CameraInfo
    shape_hw : (int, int)
        Frame shape, px.
    borders : (bool, bool)
        Whether a vertical (x) or horizontal (y) screen edge is in view
        (:func:`spiralpos.locator.view.borders_in_view`): ``BORDER_SYSTEMATIC_MM`` on that axis.
    keystone : (float, float)
        The measured change of the scale across the frame's width and height (relative).

    Returns
    -------
    LatticeBudget
    """
    bx, by = borders
    cov = fine.covariance.copy()
    cov[0, 0] += BORDER_SYSTEMATIC_MM**2 if bx else 0.0
    cov[1, 1] += BORDER_SYSTEMATIC_MM**2 if by else 0.0
    lens_var = lens_scale_variance(lat, camera, shape_hw)  # relative: times scale^2
    cov[3, 3] += lens_var * fine.scale_mm_per_px**2
    cov[0, 0] += centre_variance_mm2(camera)
    cov[1, 1] += centre_variance_mm2(camera)
    proj_var = projection_variance_mm2(lat, camera, fine.scale_mm_per_px)
    tan_var = tangential_variance_mm2(lat, camera, shape_hw, fine.scale_mm_per_px)
    # a keystone reading beyond its noise, but within the test's limit: what it does to
    # the position (a tilt changed by 0.015 degree at 50 mm: ~19 nm) is in the sigma
    ks_var = unexplained_keystone_variance_mm2(keystone, lat.weight_moments_px, shape_hw, fine.scale_mm_per_px)
    # a rolling-shutter camera: the corrected fix's slopes carry its phases from the lit
    # weight's centroid to the frame centre, with their noise and systematic; a square
    # fix (the reading within the still views') has what that reading can do
    rs_var = lat.readout_centre_var_px2 * fine.scale_mm_per_px**2
    cov[0, 0] += proj_var + ks_var + rs_var + tan_var
    cov[1, 1] += proj_var + ks_var + rs_var + tan_var
    return LatticeBudget(
        covariance=cov,
        lens_scale_variance=lens_var,
        position_variance_mm2=centre_variance_mm2(camera) + ks_var + rs_var,
    )


def spiral_only_covariance(fit, pattern, camera, scale_mm_per_px: float) -> np.ndarray:
    """The covariance of a spiral-only fix at the camera's nominal scale, (4, 4).

    The scale's uncertainty (``camera.scale_tolerance``) moves the whole solution along
    the spiral's self-similarity (rotate by e / b, scale by 1 + e about the centre), which
    dominates the covariance away from the centre.

    Parameters
    ----------
    fit : SpiralFit
        The spiral fit (its covariance of (x, y[, theta]), mm^2, mm rad, rad^2).
    pattern : Pattern
        The pattern on the screen.
    camera : CameraInfo
        The camera's calibration (camera.json).
    scale_mm_per_px : float
        The camera's nominal scale, mm per px.

    Returns
    -------
    ndarray (4, 4)
        Of (x mm, y mm, theta rad, scale mm / px).
    """
    cov = np.zeros((4, 4))
    cov[:3, :3] = fit.cov if fit.cov.shape == (3, 3) else np.pad(fit.cov, ((0, 1), (0, 1)))
    b = pattern.design.b
    cx, cy = pattern.design.centre_mm
    rx, ry = fit.x_mm - cx, fit.y_mm - cy
    sig_e = camera.scale_tolerance / 2.0
    jv = np.array([rx - ry / b, ry + rx / b, 1.0 / b, scale_mm_per_px])
    cov += np.outer(jv, jv) * sig_e**2
    # ... and the turn's curvature, which the line above leaves out: turned by phi = e / b
    # the view moves r (1 - cos phi) ~ r phi^2 / 2 towards the centre, of variance
    # r^2 sigma_phi^4 / 2 (phi Gaussian).  0.1 rad for a scale told to 1 %: a fix 11.8 mm from
    # the centre of the low-magnification rig was 7.3 um off in x at 5.5 of the linear sigmas
    rr = math.hypot(rx, ry)
    if rr > 0.0:
        er = np.array([rx, ry]) / rr
        cov[:2, :2] += np.outer(er, er) * 0.5 * rr**2 * (sig_e / b) ** 4
    return cov
