"""The lattice seen through camera.json's lens and tilt, and the straightness of a view.

The lens model (its convention, and why a lens moves the lattice fix) is in
:mod:`spiralpos.locator.models.lens`.  Here:

* :func:`correct_lattice`: the lattice stage's refinement replayed on the ideal lattice
  seen through the known lens and projection; its report minus its start is their share
  of the measurement, subtracted;
* :func:`lattice_bend`: whether a view is straight, for a camera.json without a lens.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..models.lens import view_displacement_px
from . import readout as rs
from .core import joint_k, joint_objective, non_square_ppm, refine_joint, refinement_window
from .curvature import (
    block_grid,
    curvatures,
    grid_step as _grid_step,
    keystone_and_acceleration,
    raw_moments,
    scale_gradient_per_px,
    weight_moments,
)
from .readout import readout_motion_px, region_kappa

__all__ = ["correct_lattice", "lattice_bend"]


def _block_grid(shape_hw, small_shape, decimation: int):
    """:func:`~spiralpos.locator.lattice.curvature.block_grid` under the refinement's window."""

    h, w = shape_hw
    return block_grid(shape_hw, small_shape, decimation, refinement_window(w), refinement_window(h))


class _Replay:
    """The lattice stage's refinement replayed on the ideal lattice seen through a known
    field (the lens and the projection), on the lit weight's decimated grid, under a window
    (:func:`correct_lattice`: the frame's)."""

    def __init__(self, lat, lit, uu, vv, shape_hw, field):

        k1, k2, centre, stretch, keystone, tangential = field
        ddu, ddv = view_displacement_px(
            uu[None, :],
            vv[:, None],
            shape_hw,
            k1,
            k2,
            centre,
            stretch=stretch,
            keystone_per_px=keystone,
            tangential=tangential,
        )
        self.kap0, self.phi0 = lat.kappa_rad_per_px, lat.phi_rad
        self.ka0, self.kb0, _, _ = joint_k(self.kap0, self.phi0)
        am = np.nan_to_num(np.asarray(lat.amplitude_dn, float))
        self.pairs = [
            (ax, m)
            for ax in (0, 1)
            for j, m in enumerate(lat.harmonics)
            if am[ax, j] > 0 and math.isfinite(lat.phase_rad[ax, j])
        ]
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
            e1 = _cis(k0[0] * ddu + k0[1] * ddv)  # (NumPy's complex exp is ~10x slower)
            em = lit.astype(np.complex64)
            for m in range(1, max(lat.harmonics) + 1):
                em = em * e1
                if (ax, m) in self.pairs:
                    field_[(ax, m)] = em * np.float32(am[ax, lat.harmonics.index(m)])  # (stays complex64)
        self.uu, self.vv = uu, vv
        uf, vf = uu.astype(np.float32), vv.astype(np.float32)  # one dtype: BLAS, not NumPy's loops
        self.stack = np.stack([field_[pm] for pm in self.pairs])  # (pairs, rows, cols), complex64
        self.mvec = np.array([m for _, m in self.pairs], float)
        self.axis_a = np.array([ax == 0 for ax, _ in self.pairs])
        self.upow = np.stack([np.ones_like(uf), uf, uf * uf], axis=1)  # (cols, 3)
        self.vpow = np.stack([np.ones_like(vf), vf, vf * vf], axis=0)  # (3, rows)

    def sums(self, stack, kappa, phi):

        ka, kb, _, _ = joint_k(kappa, phi)
        return self.sums_k(stack, ka, kb)

    def sums_k(self, stack, ka, kb):
        """The sums at the axes' wave vectors ka, kb (any lattice, the rolling shutter's too)."""
        # every pair at once (a batched product: the per-pair Python was most of the time)
        dk = self.mvec[:, None] * np.where(self.axis_a[:, None], self.ka0 - ka, self.kb0 - kb)  # (pairs, 2)
        eu = _cis(dk[:, :1] * self.uu[None, :])  # (pairs, cols)
        ev = _cis(dk[:, 1:] * self.vv[None, :])  # (pairs, rows)
        g = np.matmul(stack, eu[:, :, None] * self.upow[None, :, :])  # (pairs, rows, 3)
        t = np.matmul(ev[:, None, :] * self.vpow[None, :, :], g)  # (pairs, v^q, u^c)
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

        stack = self.stack * window[None].astype(np.complex64)
        kappa, phi = self.kap0, self.phi0
        for _ in range(iterations):
            grad, hp = joint_objective(self.sums(stack, kappa, phi), self.fit, kappa, phi)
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
        (:func:`~spiralpos.locator.lattice.readout.refine`: the four parameters on the slopes'
        harmonics, then (kappa, phi) with the slopes held), from (kappa, phi, 0, 0): (theta,
        sums at the solution)."""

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


def correct_lattice(
    lat,
    weight_small: np.ndarray | None,
    decimation: int,
    shape_hw,
    k1: float,
    k2: float,
    *,
    centre=(0.0, 0.0),
    iterations: int = 2,
    grid_step: int | None = None,
    stretch=(0.0, 0.0),
    keystone_per_px=(0.0, 0.0),
    tangential=(0.0, 0.0),
):
    """The lattice measurement with a known distortion's effect taken out.

    The refinement of :func:`~spiralpos.locator.lattice.measure_lattice` is replayed on
    the ideal lattice seen through the lens: per axis a and harmonic m the sums
    F_am(k) = A_am sum_u w(u) e^{i (m k_a . (u + delta(u)) - k . u)} over the decimated
    grid of the lit weight (w: weight times window; the lattice's amplitude follows the
    lit weight), with the same objective (sum of ``|F_am|^2`` over the measured harmonics)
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
        square_fit = correct_lattice(
            square_fit,
            weight_small,
            decimation,
            shape_hw,
            k1,
            k2,
            centre=centre,
            iterations=iterations,
            grid_step=grid_step,
            stretch=stretch,
            keystone_per_px=keystone_per_px,
            tangential=tangential,
        )
    if lat.rolling_shutter and lat.readout_corrected:
        # the lens's and the projection's share of the slopes too: what the rolling-shutter
        # refinement reads of a still view through them, taken out of the readout's motion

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
    u2 = uu[None, :] ** 2 + vv[:, None] ** 2
    rho2 = u2 * (4.0 / (float(h) * h + float(w) * w))
    wr = wt * u2
    grad = (float((wr * rho2).sum() / wr.sum()), float((wr * rho2 * rho2).sum() / wr.sum()))
    # the weight's centroid and second moments (px, px^2): how an error of the projection's
    # stretch (N <d>) and keystone (<d d^T> p) moves the mean displacement the fix reads
    return replace(
        lat,
        kappa_rad_per_px=float(kap0 - (kappa - kap0)),
        phi_rad=float(phi0 - (phi - phi0)),
        phase_rad=ph,
        lens_scale_gradient=grad,
        non_square_ppm=left,
        weight_moments_px=raw_moments(mom, centroid),
        readout_motion_px=readout,
        square_fit=square_fit,
        scale_gradient_per_px=g_left,
        scale_gradient_model_per_px=gm,
        readout_acceleration_per_px=accel,
        scale_gradient_joint_per_px=joint,
        scale_gradient_joint_model_per_px=jm,
    )


def lattice_bend(weighted: np.ndarray, lat) -> float:
    """How much finer the lattice is in the frame's central quarter than over the whole frame.

    Relative: kappa there over kappa, minus 1.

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

    Returns
    -------
    float
        kappa in the central quarter over kappa, minus 1, relative (NaN: not concave there).
    """

    h, w = weighted.shape
    # the central quarter of the frame: its refinement starts at the frame's solution
    inner = weighted[h // 4 : h // 4 + h // 2, w // 4 : w // 4 + w // 2]
    if lat.readout_corrected:
        # the readout's shear, read on the whole frame, is the quarter's too: (kappa, phi)
        # there with the frame's slopes held.  Square fits of the two (as below) differ with a
        # sheared lattice, by how their weights sit: at 1-2 px of motion during the readout
        # 7 of 30 straight views had read beyond the limit

        k0 = lat.kappa_rad_per_px
        kappa = region_kappa(inner, lat, h)
        return float(kappa / k0 - 1.0) if math.isfinite(kappa) else math.nan
    # one pass for a straight view: its Newton step from the frame's solution is carried by
    # the sums' Taylor series (refine_joint's extrapolation); a bent one takes a second
    k0, p0 = lat.kappa_rad_per_px, lat.phi_rad
    kappa, _, _, _, _ = refine_joint(inner, k0, p0, iterations=2, extrapolate_rad=0.05)
    return float(kappa / k0 - 1.0) if math.isfinite(kappa) else math.nan


def _cis(x):
    """e^{i x} in complex64 from float32 cos and sin (vectorised: ~10x NumPy's complex exp;
    float32 is ample: the replay's phases are good to 1e-7 rad, the correction needs 1e-5)."""
    x = np.asarray(x, np.float32)
    out = np.empty(x.shape, np.complex64)
    out.real = np.cos(x)
    out.imag = np.sin(x)
    return out
