"""The lens's radial distortion: its model, its effect on the lattice fix, its calibration.

Convention (the twin's, :mod:`spiralpos.twin.optics`): the sensor point at offset
d = (u', v') from the frame centre (u' = col + 0.5 - W/2, v' = row + 0.5 - H/2 at pixel
centres) sees the screen point that an ideal lens would image at

    d (1 + k1 rho^2 + k2 rho^4),    rho = |d| / (half the frame's diagonal),

so the displacement of what a pixel sees is delta(d) = d (k1 rho^2 + k2 rho^4), px.

Why it matters: the lattice phase at a pixel is k . (d + delta(d)) + psi.  The lattice
stage fits one plane wave to the whole frame, so it reads the weighted mean of k . delta
as a phase (a position) and its mean slope as scale and rotation.  With the weight
symmetric about the centre the mean of the odd field delta vanishes; the spiral's dark
lines make it asymmetric, and at k1 = 1e-3 (0.8 px in the corners) the lattice fix was
off by up to 110 nm at 115 sigma (twin, 6 random poses).

Two things here:

* :func:`correct_lattice`: what a known distortion does to a lattice measurement, to first
  order in k . delta: the weighted least-squares plane (a phase per axis, a common
  d kappa and d phi, as the joint refinement fits them) through the phase field
  k_a . delta over the same weight the lattice sums used; subtracted from the measurement.
* :func:`calibrate_distortion`: k1 and k2 from frames of the screen at any poses.  The
  LCD lattice is a ruler in every frame: its phase measured in tiles departs from one
  plane wave by exactly k . delta (plus each frame's own affine part).  No reference
  positions are needed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ConfigError

__all__ = ["displacement_px", "correct_lattice", "DistortionFit", "calibrate_distortion", "tile_phases", "significant",
           "lattice_bend"]

# Beyond this the first-order correction of the lattice is not trusted: k . delta of the
# third harmonic reaches a radian in the corners (then arg is far from linear in it)
MAX_DISPLACEMENT_PERIODS = 1.0 / 6.0


def check_coefficients(k1, k2, name="camera.distortion"):
    """(k1, k2) as floats, or a ConfigError with one line."""
    out = []
    for n, v in (("k1", k1), ("k2", k2)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(v) \
                or abs(v) > 0.5:
            raise ConfigError(f"{name}_{n}", v, "a finite number in -0.5 .. 0.5")
        out.append(float(v))
    return tuple(out)


def displacement_px(du, dv, shape_hw, k1: float, k2: float, centre=(0.0, 0.0)):
    """delta(d) at sensor offsets (du, dv) px from the frame centre: (ddu, ddv), px.

    ``centre``: the distortion's centre c from the frame centre, px (a decentred lens):
    delta(d) = (d - c)(k1 rho^2 + k2 rho^4), rho = |d - c| over half the diagonal."""
    h, w = shape_hw
    inv_r2 = 4.0 / (float(h) * h + float(w) * w)
    du = np.asarray(du, float) - centre[0]
    dv = np.asarray(dv, float) - centre[1]
    rho2 = (du * du + dv * dv) * inv_r2
    f = rho2 * (k1 + k2 * rho2)
    return du * f, dv * f


def max_displacement_px(shape_hw, k1: float, k2: float) -> float:
    """|delta| at the frame's corner (rho = 1), px."""
    h, w = shape_hw
    return 0.5 * math.hypot(h, w) * abs(k1 + k2)


def _cis(x):
    """e^{i x} in complex64 from float32 cos and sin (vectorised: ~10x NumPy's complex exp;
    float32 is ample: the replay's phases are good to 1e-7 rad, the correction needs 1e-5)."""
    x = np.asarray(x, np.float32)
    out = np.empty(x.shape, np.complex64)
    out.real = np.cos(x)
    out.imag = np.sin(x)
    return out


def _block_grid(shape_hw, small_shape, decimation: int):
    """Full-frame offsets (u', v') of the decimated weight's samples (block centres, as the
    bilinear upsampling places them), and the refinement window there."""
    from .lattice import _window

    h, w = shape_hw
    hs, ws = small_shape
    d = int(decimation)
    us = (np.arange(ws) + 0.5) * d
    vs = (np.arange(hs) + 0.5) * d
    hu = np.interp(us, np.arange(w) + 0.5, _window(w).astype(np.float64))
    hv = np.interp(vs, np.arange(h) + 0.5, _window(h).astype(np.float64))
    return us - w / 2.0, vs - h / 2.0, hu, hv


def correct_lattice(lat, weight_small: np.ndarray | None, decimation: int, shape_hw, k1: float, k2: float, *,
                    centre=(0.0, 0.0), iterations: int = 2, grid_step: int | None = None):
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
    iterations : int
        Newton steps of the replay (keyword only).
    grid_step : int, optional
        Read every grid_step-th sample of the weight (keyword only; default from the
        weight's smoothness, 2 at the default rig).

    Returns
    -------
    LatticeFine
        ``lat`` with ``kappa_rad_per_px``, ``phi_rad`` and ``phase_rad`` corrected.
    """
    from .lattice import _joint_k, _objective

    if not lat.success or (k1 == 0.0 and k2 == 0.0):
        return lat
    h, w = shape_hw
    if weight_small is None:
        d = max(1, int(round(max(h, w) / 256)))
        weight_small = np.ones((max(1, h // d), max(1, w // d)), np.float32)
        decimation = d
    uu, vv, hu, hv = _block_grid(shape_hw, weight_small.shape, decimation)
    wt = np.asarray(weight_small, np.float32) * hv[:, None].astype(np.float32) * hu[None, :].astype(np.float32)
    # the lit weight is a mask blurred by half a lattice period (frontend.lit_weight),
    # everything else here is smoother still: sums over every step-th sample of it are
    # its sums over all (the first spectral alias is below exp(-2 pi^2 0.8^2) = 3e-6)
    step = max(1, int(max(0.5 * lat.period_px / decimation, 0.7) / 0.8)) if grid_step is None else int(grid_step)
    if step > 1:
        o = step // 2
        wt, uu, vv = wt[o::step, o::step], uu[o::step], vv[o::step]
    if not float(wt.max()) > 0.0:
        return lat
    ddu, ddv = displacement_px(uu[None, :], vv[:, None], shape_hw, k1, k2, centre)
    kap0, phi0 = lat.kappa_rad_per_px, lat.phi_rad
    ka0, kb0, _, _ = _joint_k(kap0, phi0)
    am = np.nan_to_num(np.asarray(lat.amplitude_dn, float))
    pairs = [(ax, m) for ax in (0, 1) for j, m in enumerate(lat.harmonics)
             if am[ax, j] > 0 and math.isfinite(lat.phase_rad[ax, j])]
    if not pairs:
        return lat
    # (kappa, phi) of the measurement rest on these alone (a lens's anisotropic stretch is
    # what makes some harmonics disagree with a square lattice and be left out)
    fit = [pm for pm in pairs if pm in set(lat.fit_pairs)] or pairs
    # per pair the weighted lens phasor A w e^{i m k_a . delta} on the grid, fixed; the
    # sums at any k are then separable: rows times columns of e^{i (m k_a - k) . u}
    field = {}
    for ax in (0, 1):
        k0 = ka0 if ax == 0 else kb0
        e1 = _cis(k0[0] * ddu + k0[1] * ddv)   # (NumPy's complex exp is ~10x slower)
        em = wt.astype(np.complex64)
        for m in range(1, max(lat.harmonics) + 1):
            em = em * e1
            if (ax, m) in pairs:
                field[(ax, m)] = em * np.float32(am[ax, lat.harmonics.index(m)])   # (stays complex64)

    uf, vf = uu.astype(np.float32), vv.astype(np.float32)   # one dtype: BLAS, not NumPy's loops
    stack = np.stack([field[pm] for pm in pairs])            # (pairs, rows, cols), complex64
    mvec = np.array([m for _, m in pairs], float)
    axis_a = np.array([ax == 0 for ax, _ in pairs])
    upow = np.stack([np.ones_like(uf), uf, uf * uf], axis=1)  # (cols, 3)
    vpow = np.stack([np.ones_like(vf), vf, vf * vf], axis=0)  # (3, rows)

    def sums(kappa, phi):
        # every pair at once (a batched product: the per-pair Python was most of the time)
        ka, kb, _, _ = _joint_k(kappa, phi)
        dk = mvec[:, None] * np.where(axis_a[:, None], ka0 - ka, kb0 - kb)      # (pairs, 2)
        eu = _cis(dk[:, :1] * uu[None, :])                                       # (pairs, cols)
        ev = _cis(dk[:, 1:] * vv[None, :])                                       # (pairs, rows)
        g = np.matmul(stack, eu[:, :, None] * upow[None, :, :])                  # (pairs, rows, 3)
        t = np.matmul(ev[:, None, :] * vpow[None, :, :], g)                      # (pairs, v^q, u^c)
        res = {}
        for i, pm in enumerate(pairs):
            ti = t[i].astype(complex)
            s0, su, suu, sv, suv, svv = ti[0, 0], ti[0, 1], ti[0, 2], ti[1, 0], ti[1, 1], ti[2, 0]
            res[pm] = (s0, -1j * np.array([su, sv]), -np.array([[suu, suv], [suv, svv]]))
        return res

    kappa, phi = kap0, phi0
    for _ in range(iterations):
        grad, hp = _objective(sums(kappa, phi), fit, kappa, phi)
        try:
            step = -np.linalg.solve(hp, grad)
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(step)):
            break
        kappa += float(step[0])
        phi += float(step[1])
    res = sums(kappa, phi)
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
    return replace(lat, kappa_rad_per_px=float(kap0 - (kappa - kap0)), phi_rad=float(phi0 - (phi - phi0)),
                   phase_rad=ph, lens_scale_gradient=grad)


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
    # one pass for a straight view: its Newton step from the frame's solution is carried by
    # the sums' Taylor series (refine_joint's extrapolation); a bent one takes a second
    kappa, _, _, _, _ = refine_joint(inner, lat.kappa_rad_per_px, lat.phi_rad, iterations=2, extrapolate_rad=0.05)
    return float(kappa / lat.kappa_rad_per_px - 1.0) if math.isfinite(kappa) else math.nan


def tile_phases(image: np.ndarray, weight: np.ndarray, lat, *, tile_px: int = 128, min_weight: float = 0.25):
    """The lattice's phase per tile of the frame, relative to the whole frame's plane wave.

    Parameters
    ----------
    image : (H, W) array
        The frame's plane, DN.
    weight : (H, W) float array
        The lit weight (full frame).
    lat : LatticeFine
        The frame's lattice (successful).
    tile_px : int
        Tile side, px (a Hann window on each).
    min_weight : float
        Tiles whose mean weight is below it are left out.

    Returns
    -------
    dict of arrays over the kept tiles: ``u, v`` (px, the tile's weighted centre from the
    frame centre), ``disp`` (n, 2): per lattice axis the local displacement along that axis
    (px: the phase residual over m kappa, harmonics combined), ``var`` (n, 2): its
    variance, px^2.
    """
    h, w = image.shape
    n = int(tile_px)
    ks = lat.k_rad_per_px
    kap = lat.kappa_rad_per_px
    hann = 0.5 - 0.5 * np.cos(2.0 * math.pi * (np.arange(n) + 0.5) / n)
    win2 = np.outer(hann, hann)
    sigma_dn = lat.noise_dn
    out = {"u": [], "v": [], "disp": [], "var": []}
    for r0 in range(0, h - n + 1, n):
        for c0 in range(0, w - n + 1, n):
            wt = weight[r0:r0 + n, c0:c0 + n].astype(float)
            if wt.mean() < min_weight:
                continue
            im = image[r0:r0 + n, c0:c0 + n].astype(float)
            ww = wt * win2
            cm = float((im * ww).sum() / ww.sum())
            g = (im - cm) * ww
            uu = np.arange(c0, c0 + n) + 0.5 - w / 2.0
            vv = np.arange(r0, r0 + n) + 0.5 - h / 2.0
            s0 = float(ww.sum())
            uc = float((ww.sum(axis=0) * uu).sum() / s0)
            vc = float((ww.sum(axis=1) * vv).sum() / s0)
            noise_f2 = sigma_dn ** 2 * float((ww ** 2).sum())
            disp, var = [], []
            for ax in (0, 1):
                k = ks[ax]
                num, den = 0.0, 0.0
                for j, m in enumerate(lat.harmonics):
                    if not math.isfinite(lat.phase_rad[ax, j]) or m * max(abs(k[0]), abs(k[1])) > 0.9 * math.pi:
                        continue
                    eu = np.exp(-1j * m * k[0] * uu)
                    ev = np.exp(-1j * m * k[1] * vv)
                    f = complex(ev @ g @ eu)
                    if abs(f) == 0.0:
                        continue
                    # demodulated by the frame's own wave vector and referred to u' = 0
                    # as the frame's phase is: the difference is the tile's departure
                    # from the frame's plane wave (m kappa times a displacement)
                    res = math.remainder(math.atan2(f.imag, f.real) - lat.phase_rad[ax, j], 2 * math.pi)
                    d_px = res / (m * kap)
                    v_px = noise_f2 / (2.0 * abs(f) ** 2) / (m * kap) ** 2
                    num += d_px / v_px
                    den += 1.0 / v_px
                if den <= 0:
                    break
                disp.append(num / den)
                var.append(1.0 / den)
            if len(disp) != 2:
                continue
            out["u"].append(uc)
            out["v"].append(vc)
            out["disp"].append(disp)
            out["var"].append(var)
    return {key: np.array(val, float) for key, val in out.items()}


@dataclass(frozen=True)
class DistortionFit:
    """Result of :func:`calibrate_distortion`.

    Attributes
    ----------
    success, message
    k1, k2 : float
        The fitted coefficients (0 where not fitted).
    sigma_k1, sigma_k2 : float
        Their standard errors (from the tiles' scatter about the model).
    corner_px : float
        |delta| in the frame's corner at the fitted values, px.
    residual_rms_px : float
        RMS of the tiles' displacements about the fitted model, px.
    frames, tiles : int
        Frames and tiles used.
    covariance : ndarray (2, 2)
        Of (k1, k2) (k2's row and column zero when not fitted).
    centre_px : (float, float)
        The distortion's centre from the frame centre (u', v'), px: fitted when the
        distortion is significant, kept when it differs from (0, 0) beyond chance (a
        decentred lens), else (0, 0).
    sigma_centre_px : (float, float)
        Its standard errors (NaN when not fitted).
    """

    success: bool
    message: str
    k1: float = 0.0
    k2: float = 0.0
    sigma_k1: float = math.nan
    sigma_k2: float = math.nan
    corner_px: float = math.nan
    residual_rms_px: float = math.nan
    frames: int = 0
    tiles: int = 0
    covariance: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan), repr=False)
    centre_px: tuple = (0.0, 0.0)
    sigma_centre_px: tuple = (math.nan, math.nan)

    @property
    def significant(self) -> bool:
        """(k1, k2) differ from zero beyond chance (:func:`significant`)."""
        return self.success and significant((self.k1, self.k2), self.covariance)


def significant(k, covariance) -> bool:
    """Whether a fitted (k1, k2) differs from zero beyond chance: chi2 above 11.8 with two
    degrees of freedom (p = 0.3 %), or above 9 for k1 alone (k2 not fitted: its variance 0)."""
    k = np.asarray(k, float)
    c = np.asarray(covariance, float)
    if not np.all(np.isfinite(c[0])) or not c[0, 0] > 0:
        return False
    if not np.isfinite(c[1, 1]) or c[1, 1] == 0.0:
        return bool(k[0] ** 2 / c[0, 0] > 9.0)
    try:
        return bool(k @ np.linalg.solve(c, k) > 11.8)
    except np.linalg.LinAlgError:
        return False


def calibrate_distortion(frames, pattern, camera=None, *, fit_k2: bool = True, fit_centre: bool = True,
                         tile_px: int = 128) -> DistortionFit:
    """k1 (and k2) of the lens from frames of the screen, at any poses.

    Parameters
    ----------
    frames : sequence of ndarray
        Camera frames with a resolved lattice (poses need not be known; several poses
        and rotations average the spiral's lines out).
    pattern : Pattern
    camera : CameraInfo, optional
        Colour layout and nominal scale (for the lattice search).
    fit_k2 : bool
        Also fit k2 (keyword only); False: k2 = 0.
    fit_centre : bool
        Also fit the distortion's centre when the distortion is significant (keyword
        only; a lens is rarely centred on the sensor to better than tens of pixels, and a
        centre 20 px off moves lattice fixes by 6-30 nm from view to view at k1 = 1e-3).
    tile_px : int
        Tile side, px (keyword only).

    Returns
    -------
    DistortionFit
        ``success`` False (with the reason) when fewer than 2 frames or 12 tiles are
        usable; the fit is never extrapolated silently.
    """
    from .camera import CameraInfo
    from .frontend import edge_points, extract_plane
    from .lattice import coarse_lattice, measure_lattice
    from .locate import upsample_weight

    cam = camera or CameraInfo()
    p = pattern.screen.pitch_mm
    blocks, used = [], 0
    shape = None
    for frame in frames:
        plane = extract_plane(np.asarray(frame), cam.colour)
        if shape is None:
            shape = plane.shape
        elif plane.shape != shape:
            return DistortionFit(False, f"frames of different sizes ({shape} and {plane.shape})")
        pr = cam.period_range_px(p)
        st = coarse_lattice(plane, period_range_px=pr)
        if st is None:
            continue
        per = 2 * math.pi / st[0]
        e = edge_points(plane, decimation=int(np.clip(round(per / 4), 1, 8)), period_px=per,
                        line_width_px=pattern.design.line_width_px * per)
        if e.lit_weight is None:
            continue
        wgt = upsample_weight(e.lit_weight, plane.shape, e.decimation)
        lat = measure_lattice(plane, period_range_px=pr, start=st, weight=wgt)
        if not lat.success:
            continue
        t = tile_phases(plane, wgt, lat, tile_px=tile_px)
        if t["u"].size < 6:
            continue
        blocks.append((t, lat.k_rad_per_px / lat.kappa_rad_per_px))
        used += 1
    if used < 2:
        return DistortionFit(False, f"only {used} frame(s) with a resolved lattice and enough lit tiles (2 needed)",
                             frames=used)
    n_glob = 2 if fit_k2 else 1
    n_par = n_glob + _N_FRAME * used
    n_tiles = sum(t["u"].size for t, _ in blocks)
    a, b, wv = _design(blocks, shape, (0.0, 0.0), fit_k2)
    if b.size < n_par + 12:
        return DistortionFit(False, f"{n_tiles} tiles for {n_par} parameters: too few", frames=used, tiles=n_tiles)
    keep = np.isfinite(b) & np.isfinite(wv) & (wv > 0)
    sol, keep = _robust(a, b, wv, keep)
    centre, sig_c = (0.0, 0.0), (math.nan, math.nan)
    k_cov0 = np.linalg.pinv((a * np.sqrt(wv * keep)[:, None]).T @ (a * np.sqrt(wv * keep)[:, None]))[:n_glob, :n_glob]
    if fit_centre and significant(np.append(sol[:n_glob], [0.0] * (2 - n_glob)),
                                  np.pad(k_cov0, ((0, 2 - n_glob), (0, 2 - n_glob))) * _chi2(a, b, wv, keep, sol)):
        # the centre by variable projection: for a centre the rest is linear; what is left
        # of the tiles' misfit is minimised over the centre alone
        from scipy.optimize import least_squares

        def projected(c):
            ac = _design(blocks, shape, c, fit_k2)[0]
            sw = np.sqrt(wv * keep)
            x, *_ = np.linalg.lstsq(ac * sw[:, None], b * sw, rcond=None)
            return (b - ac @ x) * sw

        h, w = shape
        fit_c = least_squares(projected, [0.0, 0.0], bounds=([-w / 2, -h / 2], [w / 2, h / 2]), x_scale=[10.0, 10.0])
        c_fit = (float(fit_c.x[0]), float(fit_c.x[1]))
        a_c = _design(blocks, shape, c_fit, fit_k2)[0]
        sol_c, keep_c = _robust(a_c, b, wv, keep, rounds=1)
        try:
            cc = np.linalg.inv(fit_c.jac.T @ fit_c.jac) * max(_chi2(a_c, b, wv, keep_c, sol_c), 1.0)
        except np.linalg.LinAlgError:
            cc = np.full((2, 2), np.inf)
        # kept only where the frames show it: the tiles place a centre to 0.3-0.5 px, and
        # each 0.1 px of error moves the fixes by ~0.3 nm (a centred lens's fitted centre,
        # kept, cost the polished fixes up to 8 sigma)
        if np.all(np.isfinite(cc)) and significant(np.array(c_fit), cc):
            centre, a, sol, keep = c_fit, a_c, sol_c, keep_c
            sig_c = (float(math.sqrt(cc[0, 0])), float(math.sqrt(cc[1, 1])))
    sw = np.sqrt(wv * keep)
    aw = a * sw[:, None]
    r = (b - a @ sol)[keep]
    # the tiles' scatter sets the scale of the covariance (line edges perturb a tile's
    # phase far more than its noise): the standard errors are honest about that
    chi2 = _chi2(a, b, wv, keep, sol)
    try:
        cov = np.linalg.inv(aw.T @ aw) * max(chi2, 1.0)
    except np.linalg.LinAlgError:
        return DistortionFit(False, "singular fit (tiles all at one radius?)", frames=used, tiles=n_tiles)
    k1 = float(sol[0])
    k2 = float(sol[1]) if fit_k2 else 0.0
    s1 = math.sqrt(cov[0, 0])
    s2 = math.sqrt(cov[1, 1]) if fit_k2 else math.nan
    h, w = shape
    corner = 0.5 * math.hypot(h, w) * abs(k1 + k2)
    if not (math.isfinite(k1) and math.isfinite(k2)) or abs(k1) > 0.5 or abs(k2) > 0.5:
        return DistortionFit(False, f"fit gave k1 = {k1:.3g}, k2 = {k2:.3g}: not a lens", frames=used, tiles=n_tiles)
    cov_k = np.zeros((2, 2))
    cov_k[:n_glob, :n_glob] = cov[:n_glob, :n_glob]
    return DistortionFit(True, f"{used} frames, {int(keep.sum())} of {b.size} tile phases kept, "
                               f"reduced chi2 {chi2:.2f}",
                         k1, k2, s1, s2, corner, float(np.sqrt(np.mean(r ** 2))), used, n_tiles, cov_k,
                         centre, sig_c)


_N_FRAME = 6   # per frame: a translation and a linear map (pose, scale, rotation, the lattice's own slope)


def _design(blocks, shape, centre, fit_k2):
    """The tiles' linear model at a distortion centre: (A, b, weights), one row per tile
    and lattice axis; columns k1 (k2), then each frame's six affine terms."""
    h, w = shape
    inv_r2 = 4.0 / (float(h) * h + float(w) * w)
    cu, cv = centre
    n_glob = 2 if fit_k2 else 1
    n_par = n_glob + _N_FRAME * len(blocks)
    rows, rhs, wts = [], [], []
    for i, (t, e) in enumerate(blocks):
        u, v = t["u"], t["v"]
        uc, vc = u - cu, v - cv
        rho2 = (uc * uc + vc * vc) * inv_r2
        for ax in (0, 1):
            ex, ey = e[ax]
            a = np.zeros((u.size, n_par))
            a[:, 0] = (ex * uc + ey * vc) * rho2
            if fit_k2:
                a[:, 1] = (ex * uc + ey * vc) * rho2 * rho2
            o = n_glob + _N_FRAME * i
            a[:, o + 0] = ex
            a[:, o + 1] = ey
            a[:, o + 2] = ex * u
            a[:, o + 3] = ex * v
            a[:, o + 4] = ey * u
            a[:, o + 5] = ey * v
            rows.append(a)
            rhs.append(t["disp"][:, ax])
            wts.append(1.0 / t["var"][:, ax])
    return np.concatenate(rows), np.concatenate(rhs), np.concatenate(wts)


def _robust(a, b, wv, keep, rounds=3):
    """Weighted least squares, reweighted: a tile on a line's edge or a glint is left out."""
    sol = None
    for _ in range(rounds):
        sw = np.sqrt(wv * keep)
        sol, *_ = np.linalg.lstsq(a * sw[:, None], b * sw, rcond=None)
        r = (b - a @ sol) * np.sqrt(wv)
        mad = 1.4826 * float(np.median(np.abs(r[keep]))) + 1e-12
        keep = np.isfinite(r) & (np.abs(r) <= 5.0 * mad)
    return sol, keep


def _chi2(a, b, wv, keep, sol):
    r = (b - a @ sol)[keep]
    return float(((r ** 2) * wv[keep]).sum()) / max(int(keep.sum()) - a.shape[1], 1)
