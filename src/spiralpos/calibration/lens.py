"""The lens's distortion calibrated from the LCD lattice in frames at any poses.

The lattice is a ruler in every frame: its phase measured in tiles (Hann-windowed, lit
ones only), demodulated by the frame's own wave vector, departs from the frame's plane
wave by exactly k . delta (:mod:`spiralpos.locator.models.lens`), plus the frame's own affine part (its pose,
scale and the lattice's slope).  One linear least-squares fit over every tile of every
frame gives k1 and k2; the distortion's centre by variable projection.  No reference
positions are needed.

The same fit takes the view's projection (a camera tilted against the screen,
:mod:`spiralpos.locator.models.lens`): its stretch N is the part of every frame's linear map that is not a
similarity (a frame's own pose, scale and lattice fit can only turn and scale it), its
keystone p a quadratic field -d (p . d) that neither the lens's cubic one nor any pose
makes.  Each is kept where the frames show it beyond chance.

And the lens's tangential (decentring) terms p1, p2 (:mod:`spiralpos.locator.models.lens`), two more
quadratic fields.  To first order they are what a radial lens's centre off the frame centre
makes (c = (c_u, 0) is p2 = -k1 c_u / R), so they are tried after the centre: with the
frame's centre, kept where they stand out and, where a centre was found too, where they fit
the same tiles better than it (the two differ in the k2 term and beyond); else at the
centre found, kept where they stand out there, the centre then fitted again with them in
the model (kept only where it still stands out).  A centred or a decentred radial lens
thus calibrates as it did without them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..locator.frontend import edge_points, extract_plane, front_end_decimation, upsample_weight
from ..locator.lattice.square import coarse_lattice, measure_lattice
from ..locator.models.camera import CameraInfo

__all__ = ["DistortionFit", "calibrate_distortion", "tile_phases", "significant", "frame_lattice"]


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
            wt = weight[r0 : r0 + n, c0 : c0 + n].astype(float)
            if wt.mean() < min_weight:
                continue
            im = image[r0 : r0 + n, c0 : c0 + n].astype(float)
            ww = wt * win2
            cm = float((im * ww).sum() / ww.sum())
            g = (im - cm) * ww
            uu = np.arange(c0, c0 + n) + 0.5 - w / 2.0
            vv = np.arange(r0, r0 + n) + 0.5 - h / 2.0
            s0 = float(ww.sum())
            uc = float((ww.sum(axis=0) * uu).sum() / s0)
            vc = float((ww.sum(axis=1) * vv).sum() / s0)
            noise_f2 = sigma_dn**2 * float((ww**2).sum())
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
        ``|delta|`` in the frame's corner at the fitted values, px.
    residual_rms_px : float
        RMS of the tiles' displacements about the fitted model, px.
    frames, tiles : int
        Frames and tiles used.
    stretch : (float, float)
        The view's stretch (a, s) (:mod:`spiralpos.locator.models.lens`; 0 where not fitted).
    keystone_per_px : (float, float)
        The projection's keystone p, per px.
    projection_covariance : ndarray (4, 4)
        Of (a, s, p_u, p_v) (zero where not fitted).
    projection_fitted : bool
        Whether the projection was fitted (asked for, and at least
        :data:`MIN_PROJECTION_FRAMES` frames).
    tangential : (float, float)
        The lens's tangential terms (p1, p2) (:mod:`spiralpos.locator.models.lens`; 0 where not kept).
    tangential_covariance : ndarray (2, 2)
        Of (p1, p2) (zero where not kept).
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
    stretch: tuple = (0.0, 0.0)
    keystone_per_px: tuple = (0.0, 0.0)
    projection_covariance: np.ndarray = field(default_factory=lambda: np.zeros((4, 4)), repr=False)
    projection_fitted: bool = False
    tangential: tuple = (0.0, 0.0)
    tangential_covariance: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)), repr=False)

    @property
    def significant(self) -> bool:
        """(k1, k2) differ from zero beyond chance (:func:`significant`)."""
        return self.success and significant((self.k1, self.k2), self.covariance)

    @property
    def stretch_significant(self) -> bool:
        """The view's stretch (a, s) differs from zero beyond chance (chi2 > 11.8, 2 dof)."""
        return self.success and significant(self.stretch, self.projection_covariance[:2, :2])

    @property
    def keystone_significant(self) -> bool:
        """The keystone p differs from zero beyond chance (chi2 > 11.8, 2 dof)."""
        return self.success and significant(self.keystone_per_px, self.projection_covariance[2:, 2:])

    @property
    def tangential_sigma(self) -> tuple:
        """Standard errors of (p1, p2)."""
        return tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(self.tangential_covariance))

    @property
    def projection_sigma(self) -> tuple:
        """Standard errors of (a, s, p_u, p_v)."""
        return tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(self.projection_covariance))


def significant(k, covariance) -> bool:
    """Whether a fitted (k1, k2) differs from zero beyond chance.

    chi2 above 11.8 with two degrees of freedom (p = 0.3 %), or above 9 for k1 alone (k2 not
    fitted: its variance 0).

    Parameters
    ----------
    k : array_like (2,)
        The fitted (k1, k2), relative.
    covariance : array_like (2, 2)
        Their covariance, relative^2.

    Returns
    -------
    bool
        Significant (False where the covariance is not finite or singular).
    """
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


def frame_lattice(plane: np.ndarray, pattern, camera):
    """The lattice of one calibration frame's plane, as the calibrations measure it.

    The FFT search, the front end's lit weight (upsampled to the frame) and the refinement
    with it.

    Parameters
    ----------
    plane : ndarray (H, W)
        One plane of the frame, DN.
    pattern : Pattern
        The pattern on the screen.
    camera : CameraInfo
        The camera (its period range and readout).

    Returns
    -------
    (LatticeFine, EdgePoints, ndarray (H, W) float32 or None) or None
        The lattice, the edge points and the lit weight (relative); None when the search
        finds no lattice.
    """

    pr = camera.period_range_px(pattern.screen.pitch_mm)
    st = coarse_lattice(plane, period_range_px=pr)
    if st is None:
        return None
    per = 2 * math.pi / st[0]
    lw = pattern.design.line_width_px * per
    e = edge_points(plane, decimation=front_end_decimation(per, lw), period_px=per, line_width_px=lw)
    wgt = None if e.lit_weight is None else upsample_weight(e.lit_weight, plane.shape, e.decimation)
    lat = measure_lattice(
        plane, period_range_px=pr, start=st, weight=wgt, rolling_shutter=camera.readout.rolling_shutter
    )
    return lat, e, wgt


def calibrate_distortion(
    frames,
    pattern,
    camera=None,
    *,
    fit_k2: bool = True,
    fit_centre: bool = True,
    fit_projection: bool = True,
    fit_tangential: bool = True,
    tile_px: int = 128,
) -> DistortionFit:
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
    fit_projection : bool
        Also fit the view's projection, its stretch and keystone (keyword only; module
        docstring), from :data:`MIN_PROJECTION_FRAMES` frames on.  False: a square,
        untilted view.
    fit_tangential : bool
        Also try the lens's tangential terms (keyword only; module docstring).
    tile_px : int
        Tile side, px (keyword only).

    Returns
    -------
    DistortionFit
        ``success`` False (with the reason) when fewer than 2 frames or 12 tiles are
        usable; the fit is never extrapolated silently.

    Notes
    -----
    A tile's phase is read modulo 2 pi per harmonic: a tile may depart from its frame's
    plane wave (after the frame's own affine part) by up to a sixth of the lattice period
    (2.5 px at the default rig: lenses of a few px in the corners), which the twin's
    lenses (up to 1.3 px) stay well inside.
    """

    cam = camera or CameraInfo()
    blocks, used = [], 0
    shape = None
    for frame in frames:
        plane = extract_plane(np.asarray(frame), cam.colour)
        if shape is None:
            shape = plane.shape
        elif plane.shape != shape:
            return DistortionFit(False, f"frames of different sizes ({shape} and {plane.shape})")
        found = frame_lattice(plane, pattern, cam)
        if found is None or found[2] is None or not found[0].success:
            continue
        lat, _, wgt = found
        t = tile_phases(plane, wgt, lat, tile_px=tile_px)
        if t["u"].size < 6:
            continue
        blocks.append((t, lat.k_rad_per_px / lat.kappa_rad_per_px))
        used += 1
    if used < 2:
        return DistortionFit(
            False, f"only {used} frame(s) with a resolved lattice and enough lit tiles (2 needed)", frames=used
        )
    # the stretch is what no frame's own similarity takes; with few frames the line edges'
    # per-frame perturbations of the tiles do not average out (3 frames through a k1 = 1e-3
    # lens found a 2.2 ppm stretch "beyond chance"; 8 frames, 9 of 9 times none)
    fit_projection = fit_projection and used >= MIN_PROJECTION_FRAMES
    n_lens = 2 if fit_k2 else 1
    n_par = n_lens + (4 if fit_projection else 0) + _n_frame(fit_projection) * used
    n_tiles = sum(t["u"].size for t, _ in blocks)
    a, b, wv = _design(blocks, shape, (0.0, 0.0), fit_k2, fit_projection)
    if b.size < n_par + 12:
        return DistortionFit(False, f"{n_tiles} tiles for {n_par} parameters: too few", frames=used, tiles=n_tiles)
    keep0 = np.isfinite(b) & np.isfinite(wv) & (wv > 0)
    sol, keep = _robust(a, b, wv, keep0)
    tangential = False

    def design(c, tan):
        return _design(blocks, shape, c, fit_k2, fit_projection, tan)[0]

    def fitted_centre(keep, tan, start):
        """The distortion's centre by variable projection (for a centre the rest is linear;
        what is left of the tiles' misfit is minimised over the centre alone): (centre,
        design, solution, kept tiles, sigma) where it stands out, else None."""
        from scipy.optimize import least_squares

        def projected(c):
            ac = design(c, tan)
            sw = np.sqrt(wv * keep)
            x, *_ = np.linalg.lstsq(ac * sw[:, None], b * sw, rcond=None)
            return (b - ac @ x) * sw

        h, w = shape
        fit_c = least_squares(projected, list(start), bounds=([-w / 2, -h / 2], [w / 2, h / 2]), x_scale=[10.0, 10.0])
        c_fit = (float(fit_c.x[0]), float(fit_c.x[1]))
        a_c = design(c_fit, tan)
        sol_c, keep_c = _robust(a_c, b, wv, keep, rounds=1)
        try:
            cc = np.linalg.inv(fit_c.jac.T @ fit_c.jac) * max(_chi2(a_c, b, wv, keep_c, sol_c), 1.0)
        except np.linalg.LinAlgError:
            cc = np.full((2, 2), np.inf)
        # kept only where the frames show it: the tiles place a centre to 0.3-0.5 px, and
        # each 0.1 px of error moves the fixes by ~0.3 nm (a centred lens's fitted centre,
        # kept, cost the polished fixes up to 8 sigma)
        if np.all(np.isfinite(cc)) and significant(np.array(c_fit), cc):
            return c_fit, a_c, sol_c, keep_c, (float(math.sqrt(cc[0, 0])), float(math.sqrt(cc[1, 1])))
        return None

    centre, sig_c = (0.0, 0.0), (math.nan, math.nan)
    centre_fitted = False
    k_cov0 = np.linalg.pinv((a * np.sqrt(wv * keep)[:, None]).T @ (a * np.sqrt(wv * keep)[:, None]))[:n_lens, :n_lens]
    if fit_centre and significant(
        np.append(sol[:n_lens], [0.0] * (2 - n_lens)),
        np.pad(k_cov0, ((0, 2 - n_lens), (0, 2 - n_lens))) * _chi2(a, b, wv, keep, sol),
    ):
        got = fitted_centre(keep, False, (0.0, 0.0))
        if got is not None:
            centre, a, sol, keep, sig_c = got
            centre_fitted = True

    def with_tangential(c, keep_from, rounds):
        """(design, solution, kept tiles, whether the terms stand out) at the centre c."""
        a_t = design(c, True)
        sol_t, keep_t = _robust(a_t, b, wv, keep_from, rounds=rounds)
        sw_t = np.sqrt(wv * keep_t)
        try:
            cov_t = np.linalg.inv((a_t * sw_t[:, None]).T @ (a_t * sw_t[:, None])) * max(
                _chi2(a_t, b, wv, keep_t, sol_t), 1.0
            )
        except np.linalg.LinAlgError:
            return a_t, sol_t, keep_t, False
        return (
            a_t,
            sol_t,
            keep_t,
            significant(sol_t[n_lens : n_lens + 2], cov_t[n_lens : n_lens + 2, n_lens : n_lens + 2]),
        )

    if fit_tangential:
        # the frame's centre with the tangential terms, against the centre found without
        # them: to first order the same field (module docstring), told apart by the k2 term
        # and beyond, so the one that fits the same tiles better (a k1 = 1e-3, k2 = -2e-4 lens
        # with p1 = p2 = 5e-5 had calibrated as one decentred by (-50, -52) px, its polished
        # fixes 12 / 9 nm off at up to 8 sigma)
        a_b, sol_b, keep_b, seen_b = with_tangential((0.0, 0.0), keep0, 3)
        if seen_b and centre_fitted:
            common = keep & keep_b
            ss_a = float(np.sum(wv[common] * (b - a @ sol)[common] ** 2))
            ss_b = float(np.sum(wv[common] * (b - a_b @ sol_b)[common] ** 2))
            seen_b = ss_b < ss_a
        if seen_b:
            tangential, a, sol, keep = True, a_b, sol_b, keep_b
            centre, sig_c, centre_fitted = (0.0, 0.0), (math.nan, math.nan), False
        elif centre_fitted:
            # the terms at the centre found, where they stand out there too
            a_t, sol_t, keep_t, seen_t = with_tangential(centre, keep, 1)
            if seen_t:
                tangential, a, sol, keep = True, a_t, sol_t, keep_t
                # with the tangential terms free the centre rests on the higher orders alone
                got = fitted_centre(keep, True, centre)
                if got is not None:
                    centre, a, sol, keep, sig_c = got
                else:
                    centre, sig_c, centre_fitted = (0.0, 0.0), (math.nan, math.nan), False
                    a = design(centre, True)
                    sol, keep = _robust(a, b, wv, keep, rounds=1)
    n_tan = 2 if tangential else 0
    i_proj = n_lens + n_tan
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
    tan, cov_tan = (0.0, 0.0), np.zeros((2, 2))
    if tangential:
        tan = (float(sol[n_lens]), float(sol[n_lens + 1]))
        cov_tan = cov[n_lens : n_lens + 2, n_lens : n_lens + 2]
    stretch, keystone, cov_p = (0.0, 0.0), (0.0, 0.0), np.zeros((4, 4))
    if fit_projection:
        # the keystone's columns are in units of the half diagonal (conditioning)
        half_diag = 0.5 * math.hypot(*shape)
        unit = np.array([1.0, 1.0, 1.0 / half_diag, 1.0 / half_diag])
        q = sol[i_proj : i_proj + 4] * unit
        stretch, keystone = (float(q[0]), float(q[1])), (float(q[2]), float(q[3]))
        cov_p = cov[i_proj : i_proj + 4, i_proj : i_proj + 4]
        if centre_fitted:
            # a centre error dc makes a quadratic field like a keystone's (p ~ 2 k1 dc / R^2):
            # the two trade, and a covariance at the fitted centre, as if it were known,
            # made a decentred lens's keystone of 6-11e-9 / px (truly 0) "significant"; the
            # projection's covariance is taken with the centre free (its two columns, the
            # design's derivative along it, beside the others)
            eps = 0.5
            jc = []
            for e in ((eps, 0.0), (0.0, eps)):
                ap = design((centre[0] + e[0], centre[1] + e[1]), tangential)
                am = design((centre[0] - e[0], centre[1] - e[1]), tangential)
                jc.append((ap - am) @ sol / (2 * eps))
            aa = np.column_stack([a] + jc) * sw[:, None]
            try:
                cov_p = (np.linalg.inv(aa.T @ aa) * max(chi2, 1.0))[i_proj : i_proj + 4, i_proj : i_proj + 4]
            except np.linalg.LinAlgError:
                pass
        cov_p = cov_p * np.outer(unit, unit)
    s1 = math.sqrt(cov[0, 0])
    s2 = math.sqrt(cov[1, 1]) if fit_k2 else math.nan
    h, w = shape
    corner = 0.5 * math.hypot(h, w) * abs(k1 + k2)
    if not (math.isfinite(k1) and math.isfinite(k2)) or abs(k1) > 0.5 or abs(k2) > 0.5:
        return DistortionFit(False, f"fit gave k1 = {k1:.3g}, k2 = {k2:.3g}: not a lens", frames=used, tiles=n_tiles)
    if not all(math.isfinite(v) and abs(v) <= 0.05 for v in tan):
        return DistortionFit(
            False, f"fit gave p1 = {tan[0]:.3g}, p2 = {tan[1]:.3g}: not a lens", frames=used, tiles=n_tiles
        )
    cov_k = np.zeros((2, 2))
    cov_k[:n_lens, :n_lens] = cov[:n_lens, :n_lens]
    why = "" if fit_projection else f"; projection not fitted (fewer than {MIN_PROJECTION_FRAMES} frames)"
    return DistortionFit(
        True,
        f"{used} frames, {int(keep.sum())} of {b.size} tile phases kept, reduced chi2 {chi2:.2f}{why}",
        k1,
        k2,
        s1,
        s2,
        corner,
        float(np.sqrt(np.mean(r**2))),
        used,
        n_tiles,
        cov_k,
        centre,
        sig_c,
        stretch,
        keystone,
        cov_p,
        fit_projection,
        tan,
        cov_tan,
    )


MIN_PROJECTION_FRAMES = 6


def _n_frame(fit_projection: bool) -> int:
    # per frame a translation and a linear map (pose, scale, rotation, the lattice's own
    # slope): a similarity when the projection's stretch, common to all, is fitted
    return 4 if fit_projection else 6


def _design(blocks, shape, centre, fit_k2, fit_projection=False, fit_tangential=False):
    """The tiles' linear model at a distortion centre: (A, b, weights), one row per tile
    and lattice axis; columns k1 (k2), then the tangential p1, p2, then the projection's a,
    s, p_u R, p_v R (R the half diagonal), then each frame's affine terms (six; four, a
    similarity, with the projection)."""
    h, w = shape
    inv_r2 = 4.0 / (float(h) * h + float(w) * w)
    inv_r = math.sqrt(inv_r2)
    cu, cv = centre
    n_lens = 2 if fit_k2 else 1
    i_proj = n_lens + (2 if fit_tangential else 0)
    n_glob = i_proj + (4 if fit_projection else 0)
    n_frame = _n_frame(fit_projection)
    n_par = n_glob + n_frame * len(blocks)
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
            if fit_tangential:  # distortion.displacement_px's decentring terms
                a[:, n_lens + 0] = (ex * 2.0 * uc * vc + ey * (uc * uc + 3.0 * vc * vc)) * inv_r
                a[:, n_lens + 1] = (ex * (3.0 * uc * uc + vc * vc) + ey * 2.0 * uc * vc) * inv_r
            o = n_glob + n_frame * i
            a[:, o + 0] = ex
            a[:, o + 1] = ey
            if fit_projection:
                ed = ex * u + ey * v
                a[:, i_proj + 0] = ex * u - ey * v  # N = [[1, 0], [0, -1]]
                a[:, i_proj + 1] = ex * v + ey * u  # N = [[0, 1], [1, 0]]
                a[:, i_proj + 2] = -ed * u * inv_r  # -d (p . d), p along u
                a[:, i_proj + 3] = -ed * v * inv_r
                a[:, o + 2] = ed  # the frame's scale
                a[:, o + 3] = -ex * v + ey * u  # ... and turn
            else:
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
    return float(((r**2) * wv[keep]).sum()) / max(int(keep.sum()) - a.shape[1], 1)
