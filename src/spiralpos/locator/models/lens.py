"""The lens's distortion: its model, its effect on the lattice fix, its calibration.

Convention (the twin's, :mod:`spiralpos.twin.optics`): the sensor point at offset
d = (u', v') from the frame centre (u' = col + 0.5 - W/2, v' = row + 0.5 - H/2 at pixel
centres) sees the screen point that an ideal lens would image at

    d + (d - c)(k1 rho^2 + k2 rho^4),    rho = |d - c| / (half the frame's diagonal),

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

Here:

* :func:`correct_lattice`: the lattice stage's refinement replayed on the ideal lattice
  seen through a known lens; its report minus its start is the lens's share of the
  measurement, subtracted;
* the calibration of k1, k2 (and the centre) from frames of the screen at any poses is in
  :mod:`.lens_calibration`;
* :func:`lattice_bend`: whether a view is straight, for a camera.json without a lens.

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
the lens (:mod:`.lens_calibration`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..errors import ConfigError

__all__ = ["displacement_px", "view_displacement_px", "correct_lattice", "lattice_bend",
           "lens_scale_variance", "centre_variance_mm2", "projection_variance_mm2", "tangential_variance_mm2",
           "CENTRE_SYSTEMATIC_MM"]


def check_coefficients(k1, k2, name="camera.distortion"):
    """(k1, k2) as floats, or a ConfigError with one line."""
    out = []
    for n, v in (("k1", k1), ("k2", k2)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v) \
                or abs(v) > 0.5:
            raise ConfigError(f"{name}_{n}", v, "a finite number in -0.5 .. 0.5")
        out.append(float(v))
    return tuple(out)


def displacement_px(du, dv, shape_hw, k1: float, k2: float, centre=(0.0, 0.0), tangential=(0.0, 0.0)):
    """delta(d) at sensor offsets (du, dv) px from the frame centre: (ddu, ddv), px.

    ``centre``: the distortion's centre c from the frame centre, px (a decentred lens):
    delta(d) = (d - c)(k1 rho^2 + k2 rho^4), rho = |d - c| over half the diagonal;
    ``tangential``: (p1, p2), the decentring terms (module docstring)."""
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


def view_displacement_px(du, dv, shape_hw, k1: float = 0.0, k2: float = 0.0, centre=(0.0, 0.0), *,
                         stretch=(0.0, 0.0), keystone_per_px=(0.0, 0.0), tangential=(0.0, 0.0)):
    """What the pixel at offset (du, dv) px sees minus (du, dv): the lens's field
    (:func:`displacement_px`, radial and ``tangential``), then the view's projection X =
    (I + N) x / (1 + p . x) (module docstring; N from ``stretch`` = (a, s), p =
    ``keystone_per_px``), px."""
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


def _cis(x):
    """e^{i x} in complex64 from float32 cos and sin (vectorised: ~10x NumPy's complex exp;
    float32 is ample: the replay's phases are good to 1e-7 rad, the correction needs 1e-5)."""
    x = np.asarray(x, np.float32)
    out = np.empty(x.shape, np.complex64)
    out.real = np.cos(x)
    out.imag = np.sin(x)
    return out


def _block_grid(shape_hw, small_shape, decimation: int):
    """:func:`~spiralpos.locator.phase_curvature.block_grid` under the refinement's window."""
    from .lattice import _window
    from .phase_curvature import block_grid

    h, w = shape_hw
    return block_grid(shape_hw, small_shape, decimation, _window(w), _window(h))


class _Replay:
    """The lattice stage's refinement replayed on the ideal lattice seen through a known
    field (the lens and the projection), on the lit weight's decimated grid, under a window
    (:func:`correct_lattice`: the frame's)."""

    def __init__(self, lat, lit, uu, vv, shape_hw, field):
        from .lattice import _joint_k

        k1, k2, centre, stretch, keystone, tangential = field
        ddu, ddv = view_displacement_px(uu[None, :], vv[:, None], shape_hw, k1, k2, centre, stretch=stretch,
                                        keystone_per_px=keystone, tangential=tangential)
        self.kap0, self.phi0 = lat.kappa_rad_per_px, lat.phi_rad
        self.ka0, self.kb0, _, _ = _joint_k(self.kap0, self.phi0)
        am = np.nan_to_num(np.asarray(lat.amplitude_dn, float))
        self.pairs = [(ax, m) for ax in (0, 1) for j, m in enumerate(lat.harmonics)
                      if am[ax, j] > 0 and math.isfinite(lat.phase_rad[ax, j])]
        # (kappa, phi) of the measurement rest on these alone (a lens's anisotropic stretch is
        # what makes some harmonics disagree with a square lattice and be left out)
        self.fit = [pm for pm in self.pairs if pm in set(lat.fit_pairs)] or self.pairs
        if not self.pairs:
            return
        # per pair the lit weight's lens phasor A lit e^{i m k_a . delta} on the grid, fixed;
        # the sums at any k are then separable: rows times columns of e^{i (m k_a - k) . u}
        field_ = {}
        for ax in (0, 1):
            k0 = self.ka0 if ax == 0 else self.kb0
            e1 = _cis(k0[0] * ddu + k0[1] * ddv)   # (NumPy's complex exp is ~10x slower)
            em = lit.astype(np.complex64)
            for m in range(1, max(lat.harmonics) + 1):
                em = em * e1
                if (ax, m) in self.pairs:
                    field_[(ax, m)] = em * np.float32(am[ax, lat.harmonics.index(m)])   # (stays complex64)
        self.uu, self.vv = uu, vv
        uf, vf = uu.astype(np.float32), vv.astype(np.float32)   # one dtype: BLAS, not NumPy's loops
        self.stack = np.stack([field_[pm] for pm in self.pairs])  # (pairs, rows, cols), complex64
        self.mvec = np.array([m for _, m in self.pairs], float)
        self.axis_a = np.array([ax == 0 for ax, _ in self.pairs])
        self.upow = np.stack([np.ones_like(uf), uf, uf * uf], axis=1)  # (cols, 3)
        self.vpow = np.stack([np.ones_like(vf), vf, vf * vf], axis=0)  # (3, rows)

    def sums(self, stack, kappa, phi):
        from .lattice import _joint_k

        ka, kb, _, _ = _joint_k(kappa, phi)
        return self.sums_k(stack, ka, kb)

    def sums_k(self, stack, ka, kb):
        """The sums at the axes' wave vectors ka, kb (any lattice, the rolling shutter's too)."""
        # every pair at once (a batched product: the per-pair Python was most of the time)
        dk = self.mvec[:, None] * np.where(self.axis_a[:, None], self.ka0 - ka, self.kb0 - kb)   # (pairs, 2)
        eu = _cis(dk[:, :1] * self.uu[None, :])                                                 # (pairs, cols)
        ev = _cis(dk[:, 1:] * self.vv[None, :])                                                 # (pairs, rows)
        g = np.matmul(stack, eu[:, :, None] * self.upow[None, :, :])                            # (pairs, rows, 3)
        t = np.matmul(ev[:, None, :] * self.vpow[None, :, :], g)                                # (pairs, v^q, u^c)
        res = {}
        for i, pm in enumerate(self.pairs):
            ti = t[i].astype(complex)
            s0, su, suu, sv, suv, svv = ti[0, 0], ti[0, 1], ti[0, 2], ti[1, 0], ti[1, 1], ti[2, 0]
            res[pm] = (s0, -1j * np.array([su, sv]), -np.array([[suu, suv], [suv, svv]]))
        return res

    def refine(self, window, iterations: int):
        """Newton from the measurement's (kappa, phi) under ``window`` (rows, cols): (kappa,
        phi, sums at the solution).  (Not carried by Taylor series to the solution: a step
        of 750 ppm, a half frame's through a 1 degree tilt, moves the outer harmonics'
        phases by 0.3 rad over it, where the series no longer holds.)"""
        from .lattice import _objective

        stack = self.stack * window[None].astype(np.complex64)
        kappa, phi = self.kap0, self.phi0
        for _ in range(iterations):
            grad, hp = _objective(self.sums(stack, kappa, phi), self.fit, kappa, phi)
            try:
                step = -np.linalg.solve(hp, grad)
            except np.linalg.LinAlgError:
                break
            if not np.all(np.isfinite(step)):
                break
            kappa += float(step[0])
            phi += float(step[1])
        return kappa, phi, self.sums(stack, kappa, phi)

    def refine_rolling_shutter(self, window, iterations: int):
        """:meth:`refine` for a rolling-shutter measurement: the lattice stage's two stages
        (:func:`~spiralpos.locator.rolling_shutter.refine`: the four parameters on the slopes'
        harmonics, then (kappa, phi) with the slopes held), from (kappa, phi, 0, 0): (theta,
        sums at the solution)."""
        from . import rolling_shutter as rs

        stack = self.stack * window[None].astype(np.complex64)
        theta = np.array([self.kap0, self.phi0, 0.0, 0.0])
        for pairs, slopes in ((rs.slope_pairs(self.pairs), True), (self.fit, False)):
            for _ in range(iterations):
                res = self.sums_k(stack, *rs.axis_k(theta))
                step = rs.newton_step(res, pairs, theta) if slopes else rs.square_step(res, pairs, theta)
                if step is None:
                    break
                theta = theta + step
        return theta, self.sums_k(stack, *rs.axis_k(theta))


def correct_lattice(lat, weight_small: np.ndarray | None, decimation: int, shape_hw, k1: float, k2: float, *,
                    centre=(0.0, 0.0), iterations: int = 2, grid_step: int | None = None,
                    stretch=(0.0, 0.0), keystone_per_px=(0.0, 0.0), tangential=(0.0, 0.0)):
    """The lattice measurement with a known distortion's effect taken out.

    The refinement of :func:`~spiralpos.locator.lattice.measure_lattice` is replayed on
    the ideal lattice seen through the lens: per axis a and harmonic m the sums
    F_am(k) = A_am sum_u w(u) e^{i (m k_a . (u + delta(u)) - k . u)} over the decimated
    grid of the lit weight (w: weight times window; the lattice's amplitude follows the
    lit weight), with the same objective (sum of |F_am|^2 over the measured harmonics)
    and Newton steps in (kappa, phi).  What that replay reports minus the lattice it
    started from is the lens's share of the measurement, subtracted.

    Parameters
    ----------
    lat : LatticeFine
        A successful measurement of a frame.
    weight_small : (h, w) array or None
        The decimated lit weight its sums used (None: uniform).
    decimation : int
        Its decimation.
    shape_hw : (int, int)
        The frame's shape.
    k1, k2 : float
        The lens's distortion (module docstring).
    centre : (float, float)
        Its centre from the frame centre, px (keyword only).
    tangential : (float, float)
        Its decentring terms (p1, p2) (module docstring; keyword only).
    iterations : int
        Newton steps of the replay (keyword only).
    grid_step : int, optional
        Read every grid_step-th sample of the weight (keyword only; default from the
        weight's smoothness, 2 at the default rig).
    stretch, keystone_per_px : (float, float)
        The view's projection, (a, s) and p per px (module docstring; keyword only).

    Returns
    -------
    LatticeFine
        ``lat`` with ``kappa_rad_per_px``, ``phi_rad`` and ``phase_rad`` corrected, and
        ``non_square_ppm`` less what the lens and the projection make of a square lattice
        (what is left is what neither explains: motion during a rolling-shutter readout).
    """
    from .lattice import non_square_ppm
    from .phase_curvature import grid_step as _grid_step
    from .phase_curvature import (curvatures, keystone_and_acceleration, raw_moments, scale_gradient_per_px,
                                  weight_moments)

    lensed = k1 != 0.0 or k2 != 0.0 or any(float(c) != 0.0 for c in tangential)
    projected = any(float(c) != 0.0 for c in tuple(stretch) + tuple(keystone_per_px))
    if not lat.success or not (lensed or projected):
        return lat
    h, w = shape_hw
    if weight_small is None:
        d = max(1, int(round(max(h, w) / 256)))
        weight_small = np.ones((max(1, h // d), max(1, w // d)), np.float32)
        decimation = d
    uu, vv, hu, hv = _block_grid(shape_hw, weight_small.shape, decimation)
    lit = np.asarray(weight_small, np.float32)
    # the lit weight is smooth: sums over every step-th sample are its sums over all
    # (phase_curvature.grid_step; everything else here is smoother still)
    step = _grid_step(lat.period_px, decimation) if grid_step is None else int(grid_step)
    if step > 1:
        o = step // 2
        lit, uu, vv, hu, hv = lit[o::step, o::step], uu[o::step], vv[o::step], hu[o::step], hv[o::step]
    window = hv[:, None].astype(np.float32) * hu[None, :].astype(np.float32)
    wt = lit * window
    if not float(wt.max()) > 0.0:
        return lat
    replay = _Replay(lat, lit, uu, vv, shape_hw, (k1, k2, centre, stretch, keystone_per_px, tangential))
    if not replay.pairs:
        return lat
    kap0, phi0 = lat.kappa_rad_per_px, lat.phi_rad
    readout = tuple(lat.readout_motion_px)
    square_fit = lat.square_fit
    if square_fit is not None:
        # a rolling-shutter measurement's square twin (rolling_shutter.chosen_lattice), corrected alike
        square_fit = correct_lattice(square_fit, weight_small, decimation, shape_hw, k1, k2, centre=centre,
                                     iterations=iterations, grid_step=grid_step, stretch=stretch,
                                     keystone_per_px=keystone_per_px, tangential=tangential)
    if lat.rolling_shutter and lat.readout_corrected:
        # the lens's and the projection's share of the slopes too: what the rolling-shutter
        # refinement reads of a still view through them, taken out of the readout's motion
        from .rolling_shutter import readout_motion_px

        theta, res = replay.refine_rolling_shutter(window, iterations)
        kappa, phi = float(theta[0]), float(theta[1])
        made_shift, _ = readout_motion_px(np.array([kap0, phi0, theta[2], theta[3]]), np.zeros((2, 2)), h)
        readout = (readout[0] - float(made_shift[0]), readout[1] - float(made_shift[1]))
    else:
        kappa, phi, res = replay.refine(window, iterations)
    pairs = replay.pairs
    # the non-squareness the lens and the projection alone make of the weighted square
    # lattice (the lens's radial field: 20-36 ppm at k1 = 1e-3), measured as the lattice
    # stage measures it, from the replay's own peaks of every harmonic (as the frame's were,
    # before inconsistent ones left the fit); the frame's, less this, is what they do not
    # explain
    made = non_square_ppm(res, pairs, kappa, phi)
    # ... and the change of its scale across the frame, read as the frame's is (from the
    # curvature of the phase under the same weight): what the measurement's is compared to
    mom, centroid = weight_moments(wt, uu, vv, centroid=True)
    solved = curvatures(res, pairs, kappa, phi, mom)
    gm = scale_gradient_per_px(res, pairs, kappa, phi, mom, solved=solved)
    accel, joint, jm = tuple(lat.readout_acceleration_per_px), tuple(lat.scale_gradient_joint_per_px), (0.0, 0.0)
    if lat.rolling_shutter and lat.readout_corrected:
        # the readout's acceleration and the keystone read with it, as the rolling-shutter
        # lattice's were: the lens and the projection make their share of both (k1 = 1e-3,
        # taken for an acceleration, had moved a fix 31 nm)
        jm, am = keystone_and_acceleration(res, pairs, kappa, phi, mom, solved=solved)
        accel = (accel[0] - am[0], accel[1] - am[1])
        joint = (joint[0] - jm[0], joint[1] - jm[1])
    gmeas = tuple(lat.scale_gradient_per_px)
    g_left = (gmeas[0] - gm[0], gmeas[1] - gm[1])
    meas = tuple(lat.non_square_ppm)
    left = (meas[0] - made[0], meas[1] - made[1]) if len(meas) == 2 else (math.nan, math.nan)
    ph = np.asarray(lat.phase_rad, float).copy()
    for ax, m in pairs:
        j = lat.harmonics.index(m)
        ph[ax, j] = math.remainder(ph[ax, j] - float(np.angle(res[(ax, m)][0])), 2 * math.pi)
    # to first order the lens's share of the scale is the weighted least-squares stretch of
    # delta(d) = d (k1 rho^2 + k2 rho^4) over the same weight: k1 <rho^2> + k2 <rho^4>, the
    # means over w |d|^2; the fix's scale variance takes the calibration's error through it
    u2 = (uu[None, :] ** 2 + vv[:, None] ** 2)
    rho2 = u2 * (4.0 / (float(h) * h + float(w) * w))
    wr = wt * u2
    grad = (float((wr * rho2).sum() / wr.sum()), float((wr * rho2 * rho2).sum() / wr.sum()))
    # the weight's centroid and second moments (px, px^2): how an error of the projection's
    # stretch (N <d>) and keystone (<d d^T> p) moves the mean displacement the fix reads
    return replace(lat, kappa_rad_per_px=float(kap0 - (kappa - kap0)), phi_rad=float(phi0 - (phi - phi0)),
                   phase_rad=ph, lens_scale_gradient=grad, non_square_ppm=left,
                   weight_moments_px=raw_moments(mom, centroid), readout_motion_px=readout, square_fit=square_fit,
                   scale_gradient_per_px=g_left, scale_gradient_model_per_px=gm, readout_acceleration_per_px=accel,
                   scale_gradient_joint_per_px=joint, scale_gradient_joint_model_per_px=jm)


# A decentred lens's centre known to sigma_c px: what an error of it does to a fix is
# mostly one offset (taken by the lattice offsets' and the response's calibration) plus a
# part that changes from view to view, 1.8 nm RMS per px of centre per 1e-3 of k1 (twin:
# 20 views through k1 = 1e-3 with the centre (25, -15) px left out, 52 nm RMS), added to
# each axis's variance as (this * |k1| / 1e-3 * sigma_c)^2
CENTRE_SYSTEMATIC_MM = 1.8e-6


def centre_variance_mm2(camera) -> float:
    """Position variance per axis from the uncertainty of the lens's centre, mm^2."""
    if not camera.distorted or camera.distortion_centre_sigma_px <= 0.0:
        return 0.0
    s = CENTRE_SYSTEMATIC_MM * abs(camera.distortion_k1) / 1e-3 * camera.distortion_centre_sigma_px
    return float(s * s)


def projection_variance_mm2(lat, camera, scale_mm_per_px: float) -> float:
    """Position variance per axis from the uncertainty of the projection's calibration, mm^2.

    An error dN of the stretch moves the mean displacement the lattice reads by dN <d>, an
    error dp of the keystone by <d d^T> dp (the weight's centroid and second moments,
    ``LatticeFine.weight_moments_px``); the offsets' calibration takes the part common to
    all views, the rest changes with the view.  Taken whole, both axes, independent terms:
    an upper bound."""
    sig = tuple(camera.projection_sigma)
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
    return float(var_px2 * scale_mm_per_px ** 2)


def tangential_variance_mm2(lat, camera, shape_hw, scale_mm_per_px: float) -> float:
    """Position variance per axis from the uncertainty of the lens's tangential terms, mm^2.

    An error dp1 moves the mean displacement the lattice reads by (2 <uv>, <u^2> + 3 <v^2>)
    dp1 / R, dp2 by (3 <u^2> + <v^2>, 2 <uv>) dp2 / R (the weight's second moments about the
    frame centre, ``LatticeFine.weight_moments_px``; R half the diagonal): in the camera's
    frame, so the offsets' calibration (in the screen's) can not take it for views at other
    rotations.  Taken whole, both terms on both axes: an upper bound."""
    sig = tuple(camera.distortion_tangential_sigma)
    if not any(v != 0.0 for v in camera.distortion_tangential) or not any(v > 0 for v in sig):
        return 0.0
    wu, wv, m_uu, m_uv, m_vv = lat.weight_moments_px
    if not math.isfinite(m_uu):
        return 0.0
    h, w = shape_hw
    inv_r = 2.0 / math.hypot(h, w)
    s1, s2 = sig
    var_px2 = ((2 * m_uv) ** 2 + (m_uu + 3 * m_vv) ** 2) * (s1 * inv_r) ** 2
    var_px2 += ((3 * m_uu + m_vv) ** 2 + (2 * m_uv) ** 2) * (s2 * inv_r) ** 2
    return float(var_px2 * scale_mm_per_px ** 2)


def lens_scale_variance(lat, camera, shape_hw=None) -> float:
    """Relative variance of the scale from the calibration of the lens's distortion: the
    correction's d ln(scale) / d(k1, k2) through camera.json's covariance of (k1, k2).

    The scale a fix reports is the one at the frame's centre; what the lattice sees is a
    mean over the frame, which the distortion stretches by k1 <rho^2> + k2 <rho^4> (0.37 and
    0.17 at the default rig).  An error of 1e-5 in k1 is thus 3.7e-6 of scale; the position
    hardly moves (the distortion is odd about the centre).

    With ``shape_hw``, a lens centre c off the frame's or tangential terms p with a radial k1:
    (2 k1 |c|^2 / R^2)^2 more, c the centre or the one the terms stand for (c = -(p2, p1) R /
    k1, within the frame).  Radial distortion about c is, exactly but for the k2 term,
    radial distortion about the frame centre plus tangential terms p = -k1 (c_v, c_u) / R
    plus a uniform stretch of 2 k1 |c|^2 / R^2 and a shift, and the lattice's tiles take any
    frame's stretch and shift as its own pose: beyond what the k2 term tells them they can not
    tell a decentred lens from a centred one with tangential terms, and the two differ by that
    much in the scale at the frame's centre (a lens of k1 = 1e-3 with p2 = -1e-4 calibrated
    as decentred by 82 px: 17 ppm)."""
    if not camera.distorted:
        return 0.0
    g = np.asarray(lat.lens_scale_gradient, float)
    c = np.asarray(camera.distortion_covariance, float)
    var = float(max(g @ c @ g, 0.0))
    k1 = camera.distortion_k1
    if shape_hw is None or k1 == 0.0:
        return var
    h, w = shape_hw
    inv_r2 = 4.0 / (float(h) * h + float(w) * w)
    cu, cv = camera.distortion_centre_px
    p1, p2 = camera.distortion_tangential
    if not (cu or cv) and (p1 or p2):
        r = 1.0 / math.sqrt(inv_r2)
        cu = min(max(-p2 * r / k1, -w / 2.0), w / 2.0)
        cv = min(max(-p1 * r / k1, -h / 2.0), h / 2.0)
    return var + (2.0 * k1 * (cu * cu + cv * cv) * inv_r2) ** 2


def lattice_bend(weighted: np.ndarray, lat) -> float:
    """How much finer the lattice is in the frame's central quarter than over the whole frame
    (relative: kappa there over kappa, minus 1).

    A lens stretches the view radially by k1 rho^2 + k2 rho^4: the central quarter (rho < 1/2)
    is stretched less than the frame's mean, by about k1 (<rho^2>_frame - <rho^2>_centre),
    0.28 k1 here (280 ppm at k1 = 1e-3).  A straight view's two estimates differ by their
    noise and the line edges' perturbations only.

    Parameters
    ----------
    weighted : (H, W) float32
        W (I - c), the array the lattice's sums read (``measure_lattice``'s ``out``).
    lat : LatticeFine
        The frame's lattice (successful).
    """
    from .lattice import refine_joint

    h, w = weighted.shape
    # the central quarter of the frame: its refinement starts at the frame's solution
    inner = weighted[h // 4:h // 4 + h // 2, w // 4:w // 4 + w // 2]
    if lat.readout_corrected:
        # the readout's shear, read on the whole frame, is the quarter's too: (kappa, phi)
        # there with the frame's slopes held.  Square fits of the two (as below) differ with a
        # sheared lattice, by how their weights sit: at 1-2 px of motion during the readout
        # 7 of 30 straight views had read beyond the limit
        from .rolling_shutter import region_kappa

        k0 = lat.kappa_rad_per_px
        kappa = region_kappa(inner, lat, h)
        return float(kappa / k0 - 1.0) if math.isfinite(kappa) else math.nan
    # one pass for a straight view: its Newton step from the frame's solution is carried by
    # the sums' Taylor series (refine_joint's extrapolation); a bent one takes a second
    k0, p0 = lat.kappa_rad_per_px, lat.phi_rad
    kappa, _, _, _, _ = refine_joint(inner, k0, p0, iterations=2, extrapolate_rad=0.05)
    return float(kappa / k0 - 1.0) if math.isfinite(kappa) else math.nan
