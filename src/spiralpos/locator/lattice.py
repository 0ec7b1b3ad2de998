"""The LCD pixel lattice in a camera frame: scale, rotation modulo 90 degrees and phase.

Every lit part of the screen is a square grid of sub-pixel openings with the LCD pitch p.
Seen by the camera, the emitted light is (exactly, for any framebuffer) the framebuffer's
samples times a periodic aperture, so near each lattice fundamental k the image holds the
term ``Re(A(u) e^{i (k . u' + phi)})`` with a real, slowly varying amplitude A >= 0 (zero in
the dark lines and beyond the screen's edge).  Two facts follow, and the estimator uses
them:

* the periodogram |F(k)|^2 of the frame, F(k) = sum W(u) I(u) e^{-i k . u'}, peaks exactly
  at the lattice wave vector whatever the dark lines do to A (A is real), so a Newton
  search on it gives k (hence the camera scale s = p |k| / 2 pi and the rotation modulo
  90 degrees) without any mask;
* at that k, arg F(k) is the lattice phase at the frame centre u' = 0, that is the
  screen position of the frame centre modulo one pitch.

F and its first two derivatives in k are separable sums, computed as one matrix product
of the frame with a few complex column vectors (BLAS; one pass over the frame).  The
window W is a separable Hann window, whose side lobes keep the frame's strong
low-frequency content (DC, the dark lines) from leaking into the lattice peak.

Coordinates: u' = (col + 0.5) - W/2, v' = (row + 0.5) - H/2, the camera frame of the design
notes measured from the frame centre.  A wave vector k = (k_u, k_v) is in rad per camera
pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LatticeResult", "find_peaks_coarse", "refine_peaks", "measure_lattice", "pixel_noise_dn"]


@dataclass(frozen=True)
class LatticeResult:
    """What the lattice tells about the camera, before the 90-degree choice.

    Attributes
    ----------
    success : bool
        True when two perpendicular peaks of equal length were found and refined.
    message : str
        Why not, when ``success`` is False.
    k_rad_per_px : ndarray (2, 2)
        The two refined wave vectors (rows), in rad per camera pixel; row 0 is the one
        closer to the +u axis (each is defined only up to its sign).
    phase_rad : ndarray (2,)
        arg F(k) of each, the lattice phase at the frame centre.
    amplitude_dn : ndarray (2,)
        Fitted fundamental amplitude B (the image holds B cos(k.u' + phase)), in DN,
        averaged over the window.
    contrast : float
        Mean fundamental amplitude relative to the frame's mean level (0 for no lattice).
    snr : float
        Peak height over the noise floor of the periodogram, as an amplitude ratio.
    cov : ndarray (2, 3, 3)
        Covariance of (phase_rad, k_u, k_v) of each peak, from the noise floor.
    iterations : int
        Newton iterations used.
    """

    success: bool
    message: str
    k_rad_per_px: np.ndarray
    phase_rad: np.ndarray
    amplitude_dn: np.ndarray
    contrast: float
    snr: float
    cov: np.ndarray
    iterations: int = 0

    @property
    def period_px(self) -> float:
        """Mean lattice period in camera pixels."""
        return float(2.0 * math.pi / np.mean(np.hypot(self.k_rad_per_px[:, 0], self.k_rad_per_px[:, 1])))


def _failed(message: str) -> LatticeResult:
    nan2 = np.full((2, 2), np.nan)
    return LatticeResult(False, message, nan2, np.full(2, np.nan), np.zeros(2), 0.0, 0.0,
                         np.full((2, 3, 3), np.nan))


def _hann(n: int) -> np.ndarray:
    return (0.5 - 0.5 * np.cos(2.0 * math.pi * (np.arange(n) + 0.5) / n)).astype(np.float32)


def find_peaks_coarse(image: np.ndarray, *, period_range_px: tuple[float, float],
                      window_px: int = 256) -> tuple[np.ndarray, float] | None:
    """Two perpendicular lattice peaks from the FFT of a central window.

    Parameters
    ----------
    image : ndarray (H, W) float32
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
            m = float(image[rr:rr + n:4, cc:cc + n:4].mean())
            if m > best_mean * 1.02 or (rr, cc) == ((h - n) // 2, (w - n) // 2) and m >= best_mean:
                best_mean, r0, c0 = m, int(rr), int(cc)
    win = image[r0:r0 + n, c0:c0 + n]
    hw = _hann(n)
    tile = (win - win.mean()) * hw[:, None] * hw[None, :]
    spec = np.abs(np.fft.fft2(tile))
    f = np.fft.fftfreq(n)  # cycles per pixel
    fy, fx = np.meshgrid(f, f, indexing="ij")
    fr = np.hypot(fx, fy)
    pmin, pmax = period_range_px
    ring = (fr >= 1.0 / pmax) & (fr <= 1.0 / pmin) & (fx >= -1e-12)  # half plane: real image
    if not ring.any():
        return None
    floor = float(np.median(spec[ring])) + 1e-12
    # score every candidate k by its own height plus that of its 90-degree partner
    cand = np.flatnonzero(ring.ravel())
    order = cand[np.argsort(spec.ravel()[cand])[::-1][:12]]
    best = None
    for idx in order:
        iy, ix = divmod(int(idx), n)
        ky, kx = f[iy], f[ix]
        # partner at (-ky, kx) (turned by +90 degrees), folded into the same half plane
        py, px = kx, -ky
        if px < 0 or (px == 0 and py < 0):
            py, px = -py, -px
        jy = int(round(py * n)) % n
        jx = int(round(px * n)) % n
        nb = spec[np.ix_([(jy - 1) % n, jy, (jy + 1) % n], [(jx - 1) % n, jx, (jx + 1) % n])]
        dy, dx = np.unravel_index(int(np.argmax(nb)), nb.shape)
        jy, jx = (jy + dy - 1) % n, (jx + dx - 1) % n
        a1, a2 = spec[iy, ix], spec[jy, jx]
        if min(a1, a2) < 0.5 * max(a1, a2):
            continue
        score = (a1 + a2) / 2.0
        if best is None or score > best[0]:
            best = (score, (iy, ix), (jy, jx))
    if best is None:
        return None
    ks = []
    for iy, ix in best[1:]:
        # parabolic interpolation on log amplitude, per axis
        def interp(a_m, a_0, a_p):
            lm, l0, lp = np.log(a_m + 1e-12), np.log(a_0 + 1e-12), np.log(a_p + 1e-12)
            den = lm - 2 * l0 + lp
            return 0.0 if den >= 0 else float(np.clip(0.5 * (lm - lp) / den, -0.5, 0.5))
        dyi = interp(spec[(iy - 1) % n, ix], spec[iy, ix], spec[(iy + 1) % n, ix])
        dxi = interp(spec[iy, (ix - 1) % n], spec[iy, ix], spec[iy, (ix + 1) % n])
        fyy = (f[iy] * n + dyi) / n
        fxx = (f[ix] * n + dxi) / n
        ks.append((2 * math.pi * fxx, 2 * math.pi * fyy))
    k = np.array(ks)
    # Newton on the window itself: interpolation between bins is only good to a few
    # tenths of a bin, the window's own peak is exact
    k, _, _ = refine_peaks(np.ascontiguousarray(win), k, iterations=4)
    # a square lattice: average the two peaks into one length and angle, weighting each
    # by its height (the weaker stripe-direction fundamental is the less certain one)
    a1, a2 = best[0] * 0 + spec[best[1]], spec[best[2]]
    kb_turned = np.array([k[1, 1], -k[1, 0]])  # k_b turned by -90 degrees
    if np.dot(kb_turned, k[0]) < 0:
        kb_turned = -kb_turned
    ka = (a1 ** 2 * k[0] + a2 ** 2 * kb_turned) / (a1 ** 2 + a2 ** 2)
    kb = np.array([-ka[1], ka[0]])
    return np.array([ka, kb]), float(best[0] / floor), (r0, c0, n)


def _columns(n: int, kx: np.ndarray, hw: np.ndarray):
    """Window times e^{-i k u'} u'^m for m = 0, 1, 2 (one block of columns per k)."""
    u = (np.arange(n) + 0.5) - n / 2.0
    cols = []
    for k in kx:
        e = hw * np.exp(-1j * k * u)
        cols += [e, e * u, e * u * u]
    return np.stack(cols, axis=1), u


def _sums(image, k, hw_u, hw_v):
    """F and its k-derivatives for each wave vector in k (rows)."""
    h, w = image.shape
    cu, u = _columns(w, k[:, 0], hw_u)
    # one BLAS pass over the frame: real image times complex columns (split re / im)
    cu_ri = np.concatenate([cu.real, cu.imag], axis=1).astype(np.float32)
    g = image @ cu_ri
    m = cu.shape[1]
    g = g[:, :m].astype(np.float64) + 1j * g[:, m:].astype(np.float64)
    v = (np.arange(h) + 0.5) - h / 2.0
    out = []
    for i, (_, ky) in enumerate(k):
        ev = hw_v * np.exp(-1j * ky * v)
        g0, g1, g2 = g[:, 3 * i], g[:, 3 * i + 1], g[:, 3 * i + 2]
        f = ev @ g0
        fu = -1j * (ev @ g1)
        fv = -1j * ((ev * v) @ g0)
        fuu = -(ev @ g2)
        fuv = -((ev * v) @ g1)
        fvv = -((ev * v * v) @ g0)
        out.append((f, np.array([fu, fv]), np.array([[fuu, fuv], [fuv, fvv]])))
    return out


def refine_peaks(image: np.ndarray, k0: np.ndarray, *, iterations: int = 4,
                 tol_rad_per_px: float = 1e-9):
    """Newton search for the maxima of |F(k)|^2 near each row of ``k0``.

    Returns (k, F, iterations), with F the complex windowed sums at the refined k.
    """
    h, w = image.shape
    hw_u = _hann(w).astype(np.float64)
    hw_v = _hann(h).astype(np.float64)
    k = np.array(k0, dtype=float)
    it = 0
    for it in range(1, iterations + 1):
        res = _sums(image, k, hw_u, hw_v)
        steps = []
        for i, (f, g, hess) in enumerate(res):
            grad = 2.0 * np.real(np.conj(f) * g)
            hp = 2.0 * np.real(np.outer(np.conj(g), g) + np.conj(f) * hess)
            try:
                step = -np.linalg.solve(hp, grad)
            except np.linalg.LinAlgError:
                step = np.zeros(2)
            if not np.all(np.isfinite(step)) or np.any(np.linalg.eigvalsh(hp) >= 0):
                # not at a maximum yet: a short step uphill, bounded by a quarter bin
                gn = np.linalg.norm(grad)
                step = np.zeros(2) if gn == 0 else grad / gn * (0.25 * 2 * math.pi / max(h, w))
            lim = 1.0 * 2 * math.pi / max(h, w)
            sn = np.linalg.norm(step)
            if sn > lim:
                step *= lim / sn
            steps.append(step)
        steps = np.array(steps)
        k = k + steps
        if np.max(np.abs(steps)) < tol_rad_per_px:
            break
    res = _sums(image, k, hw_u, hw_v)
    return k, res, it


def pixel_noise_dn(image: np.ndarray) -> float:
    """Per-pixel noise (DN, RMS) from the frame's highest spatial frequencies.

    The optics blur the scene, so the diagonal 2 x 2 difference
    I[0,0] - I[0,1] - I[1,0] + I[1,1] holds (nearly) only sensor noise, with variance
    4 sigma^2 for independent pixels; a median-based estimate ignores the few edges that
    still leak through.  Sharp (unblurred) frames make it larger: conservative.
    """
    img = image[: image.shape[0] // 2 * 2: 1, : image.shape[1] // 2 * 2]
    sub = img[::8] if img.shape[0] >= 64 else img  # every 4th pair of rows is plenty
    sub = sub[: sub.shape[0] // 2 * 2]
    if sub.shape[0] < 2:
        sub = img
    d = sub[0::2, 0::2] - sub[0::2, 1::2] - sub[1::2, 0::2] + sub[1::2, 1::2]
    mad = float(np.median(np.abs(d)))
    return max(mad / 0.6745 / 2.0, 0.29)  # never below 8-bit quantisation (1 / sqrt 12)


def measure_lattice(image: np.ndarray, *, period_range_px: tuple[float, float],
                    k_prior: np.ndarray | None = None, iterations: int = 4,
                    min_snr: float = 8.0, min_contrast: float = 0.01) -> LatticeResult:
    """Find and refine the two lattice fundamentals of one frame plane.

    Parameters
    ----------
    image : ndarray (H, W) float32
        One plane of the frame, in DN.
    period_range_px : (float, float)
        Lattice periods to search, camera pixels.
    k_prior : ndarray (2, 2), optional
        Wave vectors of the previous frame (tracking): skips the FFT search.
    iterations : int
        Maximum Newton iterations.
    min_snr, min_contrast : float
        Detection thresholds: peak over noise floor (amplitude ratio), and fundamental
        amplitude over mean level.
    """
    h, w = image.shape
    if k_prior is None:
        found = find_peaks_coarse(image, period_range_px=period_range_px)
        if found is None:
            return _failed("no lattice peak pair in the spectrum")
        k0, _, (r0, c0, n) = found
        # a pass on a window half the frame (around the lit window): capture range
        hh, ww = h // 2, w // 2
        if min(hh, ww) > n:
            rs = int(np.clip(r0 + n // 2 - hh // 2, 0, h - hh))
            cs = int(np.clip(c0 + n // 2 - ww // 2, 0, w - ww))
            k0, _, _ = refine_peaks(np.ascontiguousarray(image[rs:rs + hh, cs:cs + ww]), k0, iterations=3)
    else:
        k0 = np.asarray(k_prior, float)
    k, res, it = refine_peaks(image, k0, iterations=iterations)
    k_check, _, _ = refine_peaks(image, k, iterations=1)
    if np.max(np.abs(k_check - k)) > 0.02 * 2 * math.pi / max(h, w):
        return _failed("lattice refinement did not converge")
    f = np.array([r[0] for r in res])
    hw_sum = float(_hann(w).astype(np.float64).sum() * _hann(h).astype(np.float64).sum())
    amp = 2.0 * np.abs(f) / hw_sum
    mean_level = float(image.mean()) + 1e-12
    contrast = float(np.mean(amp) / mean_level)
    sigma_dn = pixel_noise_dn(image)
    hu, hv = _hann(w).astype(np.float64), _hann(h).astype(np.float64)
    noise = sigma_dn * math.sqrt(float((hu ** 2).sum() * (hv ** 2).sum()))  # RMS |F| of noise
    snr = float(np.min(np.abs(f)) / (noise + 1e-30))
    if not np.all(np.isfinite(k)):
        return _failed("lattice refinement diverged")
    kl = np.hypot(k[:, 0], k[:, 1])
    # a square lattice: equal lengths, perpendicular
    if abs(kl[0] - kl[1]) > 1e-3 * kl.mean() or abs(np.dot(k[0], k[1])) > 1e-3 * kl[0] * kl[1]:
        return _failed("lattice peaks are not a square lattice (unequal or not perpendicular)")
    if snr < min_snr or contrast < min_contrast:
        return _failed(f"lattice too weak (snr {snr:.1f}, contrast {contrast:.4f})")
    per = 2 * math.pi / kl.mean()
    if not (period_range_px[0] * 0.98 <= per <= period_range_px[1] * 1.02):
        return _failed(f"lattice period {per:.3f} px outside {period_range_px}")
    # order: row 0 closer to the +u axis, both folded to a canonical sign
    ks = k.copy()
    ph = np.angle(f)
    for i in range(2):
        if ks[i, 0] < 0 or (ks[i, 0] == 0 and ks[i, 1] < 0):
            ks[i] = -ks[i]
            ph[i] = -ph[i]
    if abs(ks[1, 0]) > abs(ks[0, 0]):
        ks = ks[::-1].copy()
        ph = ph[::-1].copy()
        res = res[::-1]
    # covariance of (phase at the centre, k_u, k_v), linearised about the optimum.  The
    # estimator is a W-weighted fit of a constant-amplitude tone to data whose amplitude
    # is B(u) (dark lines): sandwich cov = M1^-1 M2 M1^-1 with M1 = 1/2 sum W B m m^T and
    # M2 = sigma^2 / 2 sum W^2 m m^T, m = (1, u', v').  The moments of W B come from F and
    # its derivatives at the peak; those of W^2 from the window itself.
    uu = (np.arange(w) + 0.5) - w / 2.0
    vv = (np.arange(h) + 0.5) - h / 2.0
    su = [float((hu ** 2 * uu ** j).sum()) for j in range(3)]
    sv = [float((hv ** 2 * vv ** j).sum()) for j in range(3)]
    m2 = 0.5 * sigma_dn ** 2 * np.array([[su[0] * sv[0], su[1] * sv[0], su[0] * sv[1]],
                                         [su[1] * sv[0], su[2] * sv[0], su[1] * sv[1]],
                                         [su[0] * sv[1], su[1] * sv[1], su[0] * sv[2]]])
    cov = np.zeros((2, 3, 3))
    for i, (fi, gi, hi) in enumerate(res):
        rot = np.exp(-1j * np.angle(fi))
        s0 = 2.0 * abs(fi)
        s_u = -2.0 * np.imag(rot * gi[0])
        s_v = -2.0 * np.imag(rot * gi[1])
        s_uu = -2.0 * np.real(rot * hi[0, 0])
        s_uv = -2.0 * np.real(rot * hi[0, 1])
        s_vv = -2.0 * np.real(rot * hi[1, 1])
        m1 = 0.5 * np.array([[s0, s_u, s_v], [s_u, s_uu, s_uv], [s_v, s_uv, s_vv]])
        try:
            m1i = np.linalg.inv(m1)
            cov[i] = m1i @ m2 @ m1i
        except np.linalg.LinAlgError:
            cov[i] = np.full((3, 3), np.inf)
    return LatticeResult(True, "", ks, ph, amp, contrast, snr, cov, it)
