"""The square lattice of a frame: its search from no prior, and its measurement.

* :func:`coarse_lattice` -- the FFT search of the lattice's wave vector in the period range
  camera.json allows (:func:`find_peaks_coarse`, :func:`refine_peaks`);
* :func:`measure_lattice` -- the weighted frame, the joint Newton refinement of (kappa,
  phi) on every harmonic (:func:`spiralpos.locator.lattice.core.refine_joint`), the
  harmonics' consistency, the rolling-shutter reading where camera.json has one
  (:mod:`.readout`), the phase's curvature (:mod:`.curvature`), and the
  :class:`~spiralpos.locator.lattice.core.LatticeFine` record.

The principle (why the periodogram peaks at the lattice's wave vector whatever the dark
lines do, and why arg F is the position modulo one pitch) is in :mod:`.core`.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..frontend import upsample_weight
from ..kernels.order_stats import median
from ..kernels.spiral import fft_ring
from . import readout as rs
from .core import (
    EXTRAPOLATE_RAD,
    HARMONICS,
    MAX_RESIDUAL_RAD,
    SAMPLING_LIMIT,
    LatticeFine,
    as_float32,
    drop_inconsistent_harmonics,
    extrapolate_phases,
    fine_failed,
    hann_window,
    harmonic_sums,
    non_square_ppm,
    pixel_noise_dn,
    refine_joint,
    refinement_window,
    residual_step_rad,
    weighted_frame,
)
from .curvature import (
    block_grid,
    curvatures,
    grid_step,
    keystone_and_acceleration,
    raw_moments,
    regression_lever_px2,
    scale_gradient_per_px,
    weight_moments,
)

__all__ = ["find_peaks_coarse", "refine_peaks", "coarse_lattice", "measure_lattice"]


# A pair of spectral peaks is the lattice's two fundamentals only if the weaker is at least
# this share of the stronger: across RGB stripes the stripe axis's fundamental is weak (the
# three stripes nearly cancel), but not weaker than this on the rigs modelled.
MIN_PEAK_PAIR_SHARE = 0.15
# The refined period may leave the searched range by this share (the search's own grid and
# a start at the range's edge), not more.
PERIOD_RANGE_SLACK = 0.02


def find_peaks_coarse(
    image: np.ndarray, *, period_range_px: tuple[float, float], window_px: int = 256
) -> tuple[np.ndarray, float] | None:
    """Two perpendicular lattice peaks from the FFT of a central window.

    Parameters
    ----------
    image : ndarray (H, W) float32, or the frame's uint8 / uint16 plane
        The frame (one plane).
    period_range_px : (float, float)
        Smallest and largest lattice period to look for, in camera pixels.
    window_px : int
        Side of the central square window (clipped to the frame).

    Returns
    -------
    (k, score) or None
        ``k`` (2, 2): the two wave vectors in rad/px, interpolated to a fraction of a bin;
        ``score``: mean peak amplitude over the median of the annulus (a detection SNR).
        None when no pair stands out.
    """
    h, w = image.shape
    n = int(min(window_px, h, w))
    n -= n % 2
    if n < 32:
        return None
    # the window goes where the frame is brightest (lit screen, not the marker or bezel):
    # block means on a coarse grid of candidate positions
    best_mean, r0, c0 = -1.0, (h - n) // 2, (w - n) // 2
    for rr in np.linspace(0, h - n, 3).astype(int):
        for cc in np.linspace(0, w - n, 3).astype(int):
            m = float(as_float32(image[rr : rr + n : 4, cc : cc + n : 4]).mean())
            if m > best_mean * 1.02 or ((rr, cc) == ((h - n) // 2, (w - n) // 2) and m >= best_mean):
                best_mean, r0, c0 = m, int(rr), int(cc)
    win = as_float32(image[r0 : r0 + n, c0 : c0 + n])
    hw = hann_window(n)
    tile = (win - win.mean()) * hw[:, None] * hw[None, :]
    # |FFT| of the real tile: the half spectrum of a real FFT (scipy's: numpy's values, on
    # its own about twice as fast here); a bin (y, x) of the other half is |X(-k)| = |X(k)|
    # of half[-y, -x], looked up where needed (the ring itself lies in this half)
    import scipy.fft

    half = np.abs(scipy.fft.rfft2(tile.astype(np.float64)))
    nh = n // 2 + 1

    def spec(y: int, x: int):
        y, x = y % n, x % n
        return half[y, x] if x < nh else half[(-y) % n, n - x]

    f = np.fft.fftfreq(n)  # cycles per pixel
    # the annulus of wanted periods in the half plane f_u >= 0 (a real image): the same for
    # every frame of a camera, so cached; its columns are those of ``half`` (f_u < 1/2)

    ring = fft_ring(n, float(period_range_px[0]), float(period_range_px[1]))[:, :nh]
    if not ring.any():
        return None
    in_ring = half[ring]
    if not (np.isfinite(in_ring).all() and float(in_ring.max()) > 0.0):
        return None  # a flat (or non-finite) window: nothing periodic to find
    floor = float(median(in_ring)) + 1e-12
    # score every candidate k by its own height plus that of its 90-degree partner
    cand = np.flatnonzero(ring.ravel())
    order = cand[np.argsort(half.ravel()[cand])[::-1][:12]]
    best = None
    for idx in order:
        iy, ix = divmod(int(idx), nh)
        ky, kx = f[iy], f[ix]
        # partner at (-ky, kx) (turned by +90 degrees), folded into the same half plane
        py, px = kx, -ky
        if px < 0 or (px == 0 and py < 0):
            py, px = -py, -px
        jy = int(round(py * n)) % n
        jx = int(round(px * n)) % n
        # the highest of the 3 x 3 bins around it (the first on a tie, as np.argmax), in
        # Python scalars (np.ix_ and argmax cost more than the 9 look-ups)
        best_nb, dy, dx = -math.inf, 0, 0
        for ddy in range(3):
            for ddx in range(3):
                a_nb = float(spec(jy + ddy - 1, jx + ddx - 1))
                if a_nb > best_nb or (best_nb == -math.inf and ddy == 0 and ddx == 0):
                    best_nb, dy, dx = a_nb, ddy, ddx
        jy, jx = (jy + dy - 1) % n, (jx + dx - 1) % n
        a1, a2 = spec(iy, ix), spec(jy, jx)
        if min(a1, a2) < MIN_PEAK_PAIR_SHARE * max(a1, a2):  # RGB stripes: the stripe-axis fundamental is weak
            continue
        score = (a1 + a2) / 2.0
        if best is None or score > best[0]:
            best = (score, (iy, ix), (jy, jx))
    if best is None or not best[0] > 0:  # no pair, or a flat window (zero spectrum)
        return None
    ks = []
    for iy, ix in best[1:]:
        # parabolic interpolation on log amplitude, per axis
        def interp(a_m, a_0, a_p):
            lm, l0, lp = np.log(a_m + 1e-12), np.log(a_0 + 1e-12), np.log(a_p + 1e-12)
            den = lm - 2 * l0 + lp
            return 0.0 if den >= 0 else float(np.clip(0.5 * (lm - lp) / den, -0.5, 0.5))

        dyi = interp(spec(iy - 1, ix), spec(iy, ix), spec(iy + 1, ix))
        dxi = interp(spec(iy, ix - 1), spec(iy, ix), spec(iy, ix + 1))
        fyy = (f[iy] * n + dyi) / n
        fxx = (f[ix] * n + dxi) / n
        ks.append((2 * math.pi * fxx, 2 * math.pi * fyy))
    k = np.array(ks)
    # Newton on the window itself: interpolation between bins is only good to a few
    # tenths of a bin, the window's own peak is exact
    k, _, _ = refine_peaks(np.ascontiguousarray(win), k, iterations=3)
    # a square lattice: average the two peaks into one length and angle, weighting each
    # by its height (the weaker stripe-direction fundamental is the less certain one)
    # (float64 heights: the float32 spectrum's squares underflow the guard below)
    a1, a2 = float(spec(*best[1])), float(spec(*best[2]))
    if not (np.all(np.isfinite(k)) and a1 + a2 > 0.0):
        return None
    kb_turned = np.array([k[1, 1], -k[1, 0]])  # k_b turned by -90 degrees
    if np.dot(kb_turned, k[0]) < 0:
        kb_turned = -kb_turned
    ka = (a1**2 * k[0] + a2**2 * kb_turned) / (a1**2 + a2**2)
    kb = np.array([-ka[1], ka[0]])
    return np.array([ka, kb]), float(best[0] / floor), (r0, c0, n)


def refine_peaks(image: np.ndarray, k0: np.ndarray, *, iterations: int = 4, tol_rad_per_px: float = 1e-9):
    """Newton search for the maxima of ``|F(k)|^2`` near each row of ``k0``.

    Parameters
    ----------
    image : ndarray (H, W) float32
        The plane (or a window of it), DN.
    k0 : ndarray (n, 2)
        The start wave vectors, rad / px.
    iterations : int
        At most this many Newton steps.
    tol_rad_per_px : float
        Stop when every step is shorter than this, rad / px.

    Returns
    -------
    k : ndarray (n, 2)
        The refined wave vectors, rad / px.
    sums : list of (complex, ndarray (2,), ndarray (2, 2))
        Per wave vector the Hann-windowed sums (F, dF / dk, d2F / dk2) at k: DN, DN px,
        DN px^2.
    iterations : int
        The steps taken.
    """
    h, w = image.shape
    hw_u = hann_window(w).astype(np.float64)
    hw_v = hann_window(h).astype(np.float64)
    k = np.array(k0, dtype=float)
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 - the count is reported after the loop
        res = harmonic_sums(image, k, hw_u, hw_v)
        steps = []
        for f, g, hess in res:
            # the 2 x 2 Newton step in Python scalars (np.linalg.solve and eigvalsh cost
            # ~0.1 ms a call here, more than the arithmetic); the same tests as before
            fc = complex(f).conjugate()
            g0, g1 = complex(g[0]), complex(g[1])
            gr0, gr1 = 2.0 * (fc * g0).real, 2.0 * (fc * g1).real
            h00 = 2.0 * ((g0.conjugate() * g0).real + (fc * complex(hess[0, 0])).real)
            h01 = 2.0 * ((g0.conjugate() * g1).real + (fc * complex(hess[0, 1])).real)
            h10 = 2.0 * ((g1.conjugate() * g0).real + (fc * complex(hess[1, 0])).real)
            h11 = 2.0 * ((g1.conjugate() * g1).real + (fc * complex(hess[1, 1])).real)
            det = h00 * h11 - h01 * h10
            if det != 0.0:
                step = np.array([-(h11 * gr0 - h01 * gr1) / det, -(h00 * gr1 - h10 * gr0) / det])
            else:
                step = np.zeros(2)
            # a maximum: the (symmetrised) Hessian negative definite, i.e. both eigenvalues < 0
            hs = 0.5 * (h01 + h10)
            neg_def = h00 < 0.0 and h11 < 0.0 and h00 * h11 - hs * hs > 0.0
            if not (math.isfinite(step[0]) and math.isfinite(step[1])) or not neg_def:
                # not at a maximum yet: a short step uphill, bounded by a quarter bin
                gn = math.hypot(gr0, gr1)
                step = np.zeros(2) if gn == 0 else np.array([gr0, gr1]) / gn * (0.25 * 2 * math.pi / max(h, w))
            lim = 1.0 * 2 * math.pi / max(h, w)
            sn = math.hypot(step[0], step[1])
            if sn > lim:
                step *= lim / sn
            steps.append(step)
        steps = np.array(steps)
        k = k + steps
        if np.max(np.abs(steps)) < tol_rad_per_px:
            break
    # the sums at the last k by their Taylor series from the last pass (the step is a
    # small fraction of a bin by now) instead of one more pass over the image
    if it == 0:
        return k, harmonic_sums(image, k, hw_u, hw_v), it
    res = [(f + g @ dk + 0.5 * dk @ hh @ dk, g + hh @ dk, hh) for (f, g, hh), dk in zip(res, steps)]
    return k, res, it


def coarse_lattice(image: np.ndarray, *, period_range_px) -> tuple[float, float] | None:
    """(kappa, phi) of the square lattice: FFT search, then each peak refined on its own.

    The two fundamentals are refined separately (a window half the frame around the lit
    FFT window, then the whole frame) and merged into one square lattice, weighted by
    their heights; the joint refinement with harmonics then starts well inside the
    main lobe.  None when no peak pair stands out.

    Parameters
    ----------
    image : ndarray (H, W)
        The plane, DN: float32, or the frame's uint8 / uint16 plane (only the windows
        searched are converted).
    period_range_px : (float, float)
        Periods to search, camera px.

    Returns
    -------
    (float, float) or None
        (kappa rad / px, phi rad in [-pi/4, pi/4)), or None.
    """
    found = find_peaks_coarse(image, period_range_px=period_range_px)
    if found is None:
        return None
    k, _, (r0, c0, n) = found
    h, w = image.shape
    hh, ww = h // 2, w // 2
    if min(hh, ww) > n:
        rs = int(np.clip(r0 + n // 2 - hh // 2, 0, h - hh))
        cs = int(np.clip(c0 + n // 2 - ww // 2, 0, w - ww))
        # a view (the BLAS product takes its row stride): no copy of a quarter of the frame
        k, res, _ = refine_peaks(as_float32(image[rs : rs + hh, cs : cs + ww]), k, iterations=2)
    else:
        k, res, _ = refine_peaks(as_float32(image), k, iterations=3)
    a1, a2 = abs(res[0][0]), abs(res[1][0])
    kb_turned = np.array([k[1, 1], -k[1, 0]])
    if np.dot(kb_turned, k[0]) < 0:
        kb_turned = -kb_turned
    if not (np.all(np.isfinite(k)) and a1 + a2 > 0.0):
        return None  # no lattice in the refinement window
    ka = (a1**2 * k[0] + a2**2 * kb_turned) / (a1**2 + a2**2)
    if not (np.all(np.isfinite(ka)) and np.hypot(*ka) > 0.0):
        return None
    kappa = float(np.hypot(*ka))
    if not kappa > 0:
        return None
    phi = math.atan2(ka[1], ka[0])
    phi = (phi + math.pi / 4) % (math.pi / 2) - math.pi / 4
    return kappa, phi


def measure_lattice(
    image: np.ndarray,
    *,
    period_range_px: tuple[float, float],
    start: tuple[float, float] | None = None,
    weight: np.ndarray | None = None,
    iterations: int = 2,
    min_snr: float = 8.0,
    min_contrast: float = 0.01,
    refined_start: bool = False,
    demean: bool = True,
    weight_small: tuple[np.ndarray, int] | None = None,
    out: np.ndarray | None = None,
    rolling_shutter: bool = False,
) -> LatticeFine:
    """Find and refine the LCD lattice of one frame plane.

    Parameters
    ----------
    image : ndarray (H, W) float32, or the frame's uint8 / uint16 plane
        One plane of the frame, DN.
    period_range_px : (float, float)
        Periods to search, camera pixels.
    start : (kappa, phi), optional
        Start values (tracking, or from :func:`coarse_lattice`): skips the FFT search.
    weight : ndarray (H, W) float32, optional
        Smooth weight in [0, 1] (the lit mask): keeps the line edges, where the lattice's
        local phase is perturbed by the optics, out of the sums.
    iterations : int
        Newton steps of the joint refinement of every harmonic.
    min_snr : float
        The strongest peak over the noise (amplitude) below which no lattice is found,
        relative.
    min_contrast : float
        The fundamental's amplitude over the mean level below which no lattice is found,
        relative.
    demean : bool
        With a weight: sum W (I - c) e^{-i k u'} with c the weighted mean level (DN), not
        W I.  A weight upsampled from a decimated grid carries spectral images of itself
        at multiples of the decimated sampling frequency, and near axis alignment one
        of them can fall on a lattice harmonic: times the mean level (ten times a
        harmonic's amplitude) that leaks into F(m k) and moves its phase (30 nm at
        (70.045, 35.023) mm, theta 0.04 rad, scale 0.005547) and kappa (3e-6).  With the
        mean taken out, the leak meets (I - c) ~ 0 instead.  False only for tests.
    weight_small : (ndarray (h, w) float32, int), optional
        Instead of ``weight``: the decimated weight and its decimation d, upsampled on the
        fly as :func:`spiralpos.locator.locate.upsample_weight` does (bilinear, whole
        d x d blocks, edge replication), inside the one compiled pass that builds
        W (I - c) (no full-frame weight array).
    out : ndarray (H, W) float32, optional
        Work buffer for W (I - c) (reused between frames).
    refined_start : bool
        ``start`` is already within a few thousandths of a bin of the frame's lattice peaks
        (the previous frame's fix, when tracking): the joint refinement of every harmonic
        starts from it directly, without the fundamentals-only capture stage.  Not for
        :func:`coarse_lattice`'s start: refined on half the frame, it can lie 0.1-0.2 bin
        off in views across a screen edge, and without the capture stage 2 of 10,008
        benchmark cold fixes ended on a kappa 4e-4 and 1.2e-3 off (y 0.4 and 1.4 um off at
        sigma < 3 nm; ``tests/locator/test_locator_screen_border.py``).
    rolling_shutter : bool
        The frame was read out row by row (:mod:`spiralpos.locator.lattice.readout`): the square lattice is
        refined on with one v-slope per axis, so the phases are the centre row's whatever
        the view did during the readout, and ``readout_motion_px`` says what it did; the
        square lattice comes with it as ``square_fit`` (for views that read no motion
        beyond what still views read, :func:`~spiralpos.locator.lattice.readout.chosen_lattice`).

    Returns
    -------
    LatticeFine
        The lattice (``success`` False, with the reason, when none is found).
    """
    h, w = image.shape
    if start is None:
        st = coarse_lattice(image, period_range_px=period_range_px)
        if st is None:
            return fine_failed("no lattice peak pair in the spectrum")
        kappa, phi = st
    else:
        kappa, phi = float(start[0]), float(start[1])
    hu, hv = refinement_window(w).astype(np.float64), refinement_window(h).astype(np.float64)
    sw = None  # (sum W hv hu, sum (W hv hu)^2) from the compiled pass
    if weight is not None and weight_small is not None:
        raise ValueError("give weight or weight_small, not both")
    if out is not None and (out.shape != (h, w) or out.dtype != np.float32):
        out = None
    lit_level = math.nan  # the weighted mean level (below), or the plain mean
    if weight is None and weight_small is None:
        img = np.asarray(image, np.float32)
    elif demean:
        img, sw, lit_level = weighted_frame(image, hu, hv, weight=weight, weight_small=weight_small, out=out)
    else:
        if weight is None:
            weight = upsample_weight(weight_small[0], (h, w), weight_small[1])
        img = image * weight

    # fundamentals first (wide capture), then every harmonic (sharp peak); a start that
    # is already near the full frame's peaks needs one stage less
    def refine(k, p, capture: bool):
        if capture:
            k, p, *_ = refine_joint(img, k, p, harmonics=(1,), iterations=2, extrapolate_rad=EXTRAPOLATE_RAD)
        return refine_joint(img, k, p, iterations=iterations, extrapolate_rad=EXTRAPOLATE_RAD, last_pass=last_pass)

    last_pass = {}

    if kappa * max(abs(math.cos(phi)), abs(math.sin(phi))) >= SAMPLING_LIMIT * math.pi:
        return fine_failed(
            f"LCD lattice at the sampling limit: its period is {2 * math.pi / kappa:.2f} camera px along the "
            f"sensor's axes, at least {2 / SAMPLING_LIMIT:.2f} px are needed (a higher magnification)"
        )
    k_start, p_start = kappa, phi
    for capture in (True,) if not refined_start else (False, True):
        kappa, phi, res, hp, used = refine(k_start, p_start, capture)
        if not (math.isfinite(kappa) and math.isfinite(phi)):
            return fine_failed("lattice refinement diverged")
        left = residual_step_rad(res, used, kappa, phi, max(h, w))
        # from a refined start that was not as near as promised (the camera turned or
        # changed height since the prior, or the prior's scale is nominal): once more, with
        # the capture stage, from the same start
        if left <= MAX_RESIDUAL_RAD:
            break
    if not left <= MAX_RESIDUAL_RAD:
        # the passes ran out before the peak was reached: (kappa, phi) and the phases at
        # them are not the lattice's (a prior 3 mrad or 0.3 % off gave fixes 0.1-78 um off)
        return fine_failed(f"lattice refinement did not converge (Newton step left {left:.2g} rad)")
    sigma_dn = pixel_noise_dn(image)
    if sw is not None:
        sw1, sw2 = float(sw[0]), float(sw[1])
    elif weight is not None:
        # effective sums of the window times the mask (float32 BLAS passes)
        sw2 = float(hv.astype(np.float32) ** 2 @ ((weight * weight) @ (hu.astype(np.float32) ** 2)))
        sw1 = float(hv.astype(np.float32) @ (weight @ hu.astype(np.float32)))
    else:
        sw2 = float((hu**2).sum() * (hv**2).sum())
        sw1 = float(hu.sum() * hv.sum())
    noise_f2 = sigma_dn**2 * sw2  # E |F_noise|^2
    # (the compiled pass summed the frame on the way: float64, vs NumPy's float32 mean)
    mean_level = (float(sw[2]) / (h * w) if sw is not None else float(np.mean(image))) + 1e-12
    if not math.isfinite(lit_level):
        lit_level = mean_level
    fin = _Finish(
        h,
        w,
        noise_f2,
        sigma_dn,
        sw1,
        mean_level,
        lit_level,
        weight,
        weight_small,
        hu,
        hv,
        period_range_px,
        min_snr,
        min_contrast,
    )
    square = fin(res, used, kappa, phi, None, last_pass)
    if not rolling_shutter:
        return square

    # the rolling-shutter lattice from the square one's solution; both are kept (locate uses
    # the square one where the readout's reading is within what still views read)
    rs_pass = dict(last_pass)
    found = rs.refine(img, res, used, kappa, phi, last_pass=rs_pass)
    if found is None:
        return fine_failed(
            "the rolling-shutter lattice is not determined (an axis without a usable harmonic, or "
            "its refinement did not converge: a faster move during the readout than it can follow)"
        )
    theta, res_rs = found
    out = fin(res_rs, used, kappa, phi, theta, rs_pass)
    return replace(out, square_fit=square if square.success else None) if out.success else out


class _Finish:
    """The end of :func:`measure_lattice` from a refined lattice (the square one, ``theta``
    None, or the rolling shutter's): the inconsistent harmonics out, the squareness, the
    keystone, the phases, the covariance, the checks; a LatticeFine."""

    def __init__(
        self,
        h,
        w,
        noise_f2,
        sigma_dn,
        sw1,
        mean_level,
        lit_level,
        weight,
        weight_small,
        hu,
        hv,
        period_range_px,
        min_snr,
        min_contrast,
    ):
        self.h, self.w, self.noise_f2, self.sigma_dn, self.sw1 = h, w, noise_f2, sigma_dn, sw1
        self.mean_level, self.lit_level = mean_level, lit_level
        self.weight, self.weight_small, self.hu, self.hv = weight, weight_small, hu, hv
        self.period_range_px, self.min_snr, self.min_contrast = period_range_px, min_snr, min_contrast

    def __call__(self, res, used, kappa, phi, theta, last_pass) -> LatticeFine:
        h, w, noise_f2, hu, hv = self.h, self.w, self.noise_f2, self.hu, self.hv
        weight, weight_small = self.weight, self.weight_small
        square_fit = (kappa, phi)
        # the phases of every harmonic are kept (the fusion weighs them by the camera's
        # calibrated floors); only (kappa, phi) leave the inconsistent ones out
        phase_used = list(used)
        all_used = list(used)
        if theta is None:
            kappa, phi, res, hp, used, rejected = drop_inconsistent_harmonics(
                res, used, kappa, phi, noise_f2, max(h, w)
            )
        else:
            theta, res, used, rejected = rs.drop_inconsistent(res, used, theta, noise_f2, max(h, w))
            kappa, phi = float(theta[0]), float(theta[1])
        squareness = non_square_ppm(res, all_used, kappa, phi)
        gradient, moments = (math.nan, math.nan), (math.nan,) * 5
        accel, lever, joint = (math.nan, math.nan), math.nan, (math.nan, math.nan)
        if weight_small is not None:
            # the scale's change across the frame from the phase's curvature in these same sums
            # (a keystone the calibration did not see; phase_curvature): the weight's moments
            # on its decimated grid, ~0.5 ms.  Every harmonic measured is read: one whose slope
            # disagrees with the square lattice (through a tilt's stretch, all of one axis's)
            # still has its curvature.  The sums are read at the last pass over the frame (see
            # _scale_gradient)
            if theta is None:
                kp, pp = last_pass["kappa_phi"]
                at_pass = extrapolate_phases(res, kappa, phi, kp, pp)
            else:
                t_pass = last_pass.get("theta", np.array(last_pass["kappa_phi"] + (0.0, 0.0)))
                at_pass = rs.extrapolate(res, theta, t_pass)
                kp, pp = float(t_pass[0]), float(t_pass[1])
            gradient, moments, accel, lever, joint = _scale_gradient(
                at_pass, all_used, kp, pp, weight_small, (h, w), hu, hv, readout=theta is not None
            )
        m_h = len(HARMONICS)
        ph = np.full((2, m_h), np.nan)
        pv = np.full((2, m_h), np.inf)
        am = np.zeros((2, m_h))
        for (ax, m), (f, _, _) in res.items():
            j = HARMONICS.index(m)
            ph[ax, j] = float(np.angle(f))
            am[ax, j] = 2.0 * abs(f) / max(self.sw1, 1e-12)
            if (ax, m) in phase_used:
                pv[ax, j] = noise_f2 / (2.0 * abs(f) ** 2 + 1e-300)
        contrast = float(np.mean(am[:, 0]) / self.mean_level)
        snr = float(np.max(np.abs([res[(ax, 1)][0] for ax in (0, 1)])) / math.sqrt(noise_f2 + 1e-300))
        readout, readout_cov, centre_var = (0.0, 0.0), ((0.0, 0.0), (0.0, 0.0)), 0.0
        try:
            if theta is None:
                cov = np.linalg.inv(-hp) * noise_f2
            else:
                covs = rs.covariance(res, used, all_used, theta, noise_f2)
                if covs is None:
                    return fine_failed("the rolling-shutter lattice peak is not a maximum", contrast, snr)
                cov, cov_b = covs
                shift, shift_cov = rs.readout_motion_px(theta, cov_b, h)
                readout = (float(shift[0]), float(shift[1]))
                readout_cov = tuple(tuple(float(v) for v in r) for r in shift_cov)
                centroid = moments[:2]
                if not math.isfinite(centroid[0]) and weight is not None:
                    # a full-frame weight (calibration, tests): its centroid under the window
                    wt = np.asarray(weight, np.float64)
                    wu, wv = wt @ hu, hv @ wt
                    total = max(float(hv @ wu), 1e-300)
                    centroid = (
                        float(wv @ (hu * ((np.arange(w) + 0.5) - w / 2.0))) / total,
                        float((hv * ((np.arange(h) + 0.5) - h / 2.0)) @ wu) / total,
                    )
                centre_var = rs.centre_variance_px2(theta, cov_b, centroid, h)
        except np.linalg.LinAlgError:
            cov = np.full((2, 2), np.inf)
        if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
            return fine_failed("lattice peak is not a maximum", contrast, snr)
        if snr < self.min_snr or contrast < self.min_contrast:
            return fine_failed(f"lattice too weak (snr {snr:.1f}, contrast {contrast:.4f})", contrast, snr)
        per = 2 * math.pi / kappa
        lo, hi = self.period_range_px
        if not (lo * (1.0 - PERIOD_RANGE_SLACK) <= per <= hi * (1.0 + PERIOD_RANGE_SLACK)):
            return fine_failed(f"lattice period {per:.3f} px outside the search range", contrast, snr)
        # canonical: phi in (-pi/4, pi/4]; turning by 90 degrees swaps the axes (b -> a, a -> -b)
        turns = 0
        while phi > math.pi / 4:
            phi -= math.pi / 2
            ph = np.stack([-ph[1], ph[0]])
            pv = pv[::-1].copy()
            am = am[::-1].copy()
            turns += 1
        while phi <= -math.pi / 4:
            phi += math.pi / 2
            ph = np.stack([ph[1], -ph[0]])
            pv = pv[::-1].copy()
            am = am[::-1].copy()
            turns += 1
        fit_pairs = tuple(sorted(((ax + turns) % 2, m) for ax, m in used))
        # each turn swaps the axes (b -> a, a -> -b): anisotropy and shear change sign
        sq = -1.0 if turns % 2 else 1.0
        squareness = (sq * squareness[0], sq * squareness[1])
        return LatticeFine(
            True,
            "",
            float(kappa),
            float(phi),
            cov,
            ph,
            pv,
            am,
            HARMONICS,
            contrast,
            snr,
            self.sigma_dn,
            fit_pairs,
            lit_level_dn=self.lit_level,
            non_square_ppm=squareness,
            scale_gradient_per_px=gradient,
            weight_moments_px=moments,
            rolling_shutter=theta is not None,
            readout_corrected=theta is not None,
            readout_motion_px=readout,
            readout_motion_cov_px2=readout_cov,
            readout_centre_var_px2=float(centre_var),
            square_kappa_phi=(float(square_fit[0]), float(square_fit[1])),
            readout_acceleration_per_px=accel,
            readout_lever_px2=float(lever),
            scale_gradient_joint_per_px=joint,
        )


def _scale_gradient(res, used, kp, pp, weight_small, shape_hw, hu, hv, readout: bool = False):
    """:func:`~spiralpos.locator.lattice.curvature.scale_gradient_per_px` of the sums under the
    lit weight (decimated) times the refinement's window, ``res`` moved back to the last pass
    over the frame (its lattice (kp, pp)): the Taylor series that carried them to the
    solution keeps that pass's d2F, whose phase against the moved F would read as a curvature
    (a tracking fix's step of 0.05 rad over the frame reads as ~100 ppm).  Returns (g_u, g_v)
    and the weight's centroid and second moments about the frame centre (u, v, uu, uv, vv;
    px, px^2; ``LatticeFine.weight_moments_px``); with ``readout`` (a rolling-shutter
    lattice) the readout's acceleration, its lever at the frame centre and the keystone read
    jointly with it (``phase_curvature.keystone_and_acceleration``, ``regression_lever_px2``;
    else NaN)."""

    small, d = weight_small
    uu, vv, gu, gv = block_grid(shape_hw, small.shape, d, hu, hv)
    step = grid_step(2.0 * math.pi / kp, d)
    o = step // 2
    wt = np.asarray(small[o::step, o::step], np.float64) * (gv[o::step, None] * gu[None, o::step])
    uu, vv = uu[o::step], vv[o::step]
    mom, centroid = weight_moments(wt, uu, vv, centroid=True)
    solved = curvatures(res, used, kp, pp, mom)  # one solve for both readings
    gradient = scale_gradient_per_px(res, used, kp, pp, mom, solved=solved)
    if readout:
        # also the keystone read jointly with the readout's acceleration, whose curvature the
        # keystone alone takes in (a speed ramped over a 0.2 px move: 70 ppm); noisier, as the
        # acceleration's noise goes into it (a uniform 0.1 px move read 40 ppm), so it is used
        # only where the acceleration is corrected (rolling_shutter.with_acceleration)
        joint, accel = keystone_and_acceleration(res, used, kp, pp, mom, solved=solved)
        return gradient, raw_moments(mom, centroid), accel, regression_lever_px2(mom, centroid), joint
    return gradient, raw_moments(mom, centroid), (math.nan, math.nan), math.nan, (math.nan, math.nan)
