"""The LCD pixel lattice in a camera frame: scale, rotation modulo 90 degrees and phase.

Every lit part of the screen is a square grid of sub-pixel openings with the LCD pitch p.
Seen by the camera, the emitted light is (exactly, for any framebuffer) the framebuffer's
samples times a periodic aperture, so near each lattice fundamental k the image holds the
term ``Re(A(u) e^{i (k . u' + phi)})`` with a real, slowly varying amplitude A >= 0 (zero in
the dark lines and beyond the screen's edge).  Two facts follow, and the estimator uses
them:

* the periodogram ``|F(k)|^2`` of the frame, F(k) = sum W(u) I(u) e^{-i k . u'}, peaks exactly
  at the lattice wave vector whatever the dark lines do to A (A is real), so a Newton
  search on it gives k (hence the camera scale s = p ``|k|`` / 2 pi and the rotation modulo
  90 degrees) without any mask;
* at that k, arg F(k) is the lattice phase at the frame centre u' = 0, that is the
  screen position of the frame centre modulo one pitch.

F and its first two derivatives in k are separable sums, computed as one matrix product
of the frame with a few complex column vectors (BLAS; one pass over the frame).  The
window W is separable: a Hann window for the FFT search, and for the refinement a flat
(Tukey) window times the lit weight, applied to the frame minus its weighted mean, so that
neither the mean level nor the dark lines leak into the lattice peaks (see
:func:`refinement_window` and :func:`measure_lattice`).

Coordinates: u' = (col + 0.5) - W/2, v' = (row + 0.5) - H/2, the camera frame of the design
notes measured from the frame centre.  A wave vector k = (k_u, k_v) is in rad per camera
pixel.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..kernels import lattice as kl
from ..kernels.lattice import sampled_block_mean, sum_columns, sum_rows
from ..kernels.order_stats import median

__all__ = [
    "SAMPLING_LIMIT",
    "JointRefinement",
    "LatticeFine",
    "HARMONICS",
    "refine_joint",
    "pixel_noise_dn",
    "weighted_frame",
    "refinement_window",
    "hann_window",
    "HALF_WIDTH",
    "harmonic_sums",
    "joint_k",
    "joint_objective",
    "gk_hk",
    "EXTRAPOLATE_RAD",
    "MAX_RESIDUAL_RAD",
    "as_float32",
    "extrapolate_phases",
    "drop_inconsistent_harmonics",
    "fine_failed",
    "non_square_ppm",
    "residual_step_rad",
    "worst_inconsistent",
    "harmonic_chi2",
    "axis_offsets",
]


def hann_window(n: int) -> np.ndarray:
    """The Hann window sampled at the centres of ``n`` pixels.

    Parameters
    ----------
    n : int
        The number of samples, px.

    Returns
    -------
    ndarray (n,) float32
        0.5 - 0.5 cos(2 pi (j + 1/2) / n), relative.
    """
    return (0.5 - 0.5 * np.cos(2.0 * math.pi * (np.arange(n) + 0.5) / n)).astype(np.float32)


WINDOW_TAPER = 0.25  # fraction of each side in the cosine tapers of the refinement window


@functools.lru_cache(maxsize=8)
def refinement_window(n: int) -> np.ndarray:
    """The refinement window: flat, with cosine tapers over WINDOW_TAPER of the side (Tukey).

    The Hann window's side lobes were needed to keep the frame's mean level and the dark
    lines out of the lattice peaks; the sums now see the lit-weighted frame minus its
    mean, so what is left to leak is the other lattice harmonics, at least one kappa (about
    90 bins) away, where the tapers' side lobes are below 1e-5.  A flatter window uses the
    frame's pixels more evenly: the phase noise falls by the ratio of
    sqrt(n sum w^2) / sum w per axis, 1.22 (Hann) to 1.05, i.e. 1.36 over both axes
    (measured on 32 twin fixes: RMS 1.53 / 1.19 -> 1.26 / 0.70 nm, scale 7.1e-7 -> 4.8e-7).
    """
    x = (np.arange(n) + 0.5) / n
    a = WINDOW_TAPER / 2.0
    w = np.ones(n)
    lo, hi = x < a, x > 1.0 - a
    w[lo] = 0.5 - 0.5 * np.cos(math.pi * x[lo] / a)
    w[hi] = 0.5 - 0.5 * np.cos(math.pi * (1.0 - x[hi]) / a)
    w = w.astype(np.float32)
    w.setflags(write=False)  # cached: shared by every call
    return w


def _rms_half_width(n: int = 1024) -> float:
    """RMS of u' over the refinement window, as a fraction of its side."""
    w = refinement_window(n).astype(np.float64)
    u = (np.arange(n) + 0.5) / n - 0.5
    return math.sqrt(float(w @ (u * u)) / float(w.sum()))


# for the Taylor-carried sums: the phase that a step dk moves over the window is about
# dk times this fraction of the side (0.26 for the Tukey window; 10 % margin)
HALF_WIDTH = 1.1 * _rms_half_width()
# the largest such phase (rad) at which measure_lattice carries the sums instead of a pass
EXTRAPOLATE_RAD = 0.05
# the largest Newton step (the same phase) left at the end of the refinement: converged
# fixes leave < 5e-5 rad (the Taylor-carried cubic term), unconverged ones 0.4-2 rad
MAX_RESIDUAL_RAD = 1e-3


def as_float32(a: np.ndarray) -> np.ndarray:
    """An integer plane's part that a search reads, as float32; float planes as they are.

    The exact values: no float copy of the whole frame is needed.

    Parameters
    ----------
    a : ndarray
        The plane or a part of it, DN.

    Returns
    -------
    ndarray
        ``a`` as float32 (``a`` itself when it is a float array), DN.
    """
    return a if a.dtype.kind == "f" else a.astype(np.float32)


def _columns(n: int, kx: np.ndarray, hw: np.ndarray):
    """Window times e^{-i k u'} u'^m for m = 0, 1, 2 (one block of columns per k)."""
    u = (np.arange(n) + 0.5) - n / 2.0
    cols = []
    for k in kx:
        e = hw * np.exp(-1j * k * u)
        cols += [e, e * u, e * u * u]
    return np.stack(cols, axis=1), u


def _sums_numpy(image, k, hw_u, hw_v):
    """F and its k-derivatives for each wave vector in k (rows): the NumPy reference."""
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


def harmonic_sums(image, k, hw_u, hw_v):
    """F and its k-derivatives for each wave vector in k (rows).

    The same sums as :func:`_sums_numpy`: the column block and the sums over the rows are
    compiled loops (:mod:`spiralpos.locator.kernels.lattice`), the pass over the frame is still one float32
    BLAS product (it beats any scalar loop).

    Parameters
    ----------
    image : ndarray (H, W) float32
        The weighted, mean-removed plane, DN.
    k : array_like (n, 2)
        The wave vectors, rad / px.
    hw_u : ndarray (W,)
        The window along the columns, relative.
    hw_v : ndarray (H,)
        The window along the rows, relative.

    Returns
    -------
    list of (complex, ndarray (2,), ndarray (2, 2))
        Per wave vector (F, dF / dk, d2F / dk2), complex: DN, DN px, DN px^2.
    """

    k = np.asarray(k, dtype=np.float64)
    cols = sum_columns(np.ascontiguousarray(k[:, 0]), np.ascontiguousarray(hw_u, dtype=np.float64))
    g = image @ cols
    f, grad, hess = sum_rows(g, np.ascontiguousarray(k[:, 1]), np.ascontiguousarray(hw_v, dtype=np.float64))
    return [(f[i], grad[i], hess[i]) for i in range(k.shape[0])]


def _readable(image: np.ndarray) -> np.ndarray:
    """``image`` as the compiled passes read it: the frame's uint8 / uint16 plane or float32,
    C-contiguous (a float32 copy only for other dtypes or layouts)."""
    if image.dtype in (np.uint8, np.uint16, np.float32) and image.flags.c_contiguous:
        return image
    return np.ascontiguousarray(image, np.float32)


def _brightest_window(image: np.ndarray, n: int) -> tuple[int, int]:

    h, w = image.shape
    best, r0, c0 = -1.0, (h - n) // 2, (w - n) // 2
    im = _readable(image)
    for rr in np.linspace(0, h - n, 3).astype(int):
        for cc in np.linspace(0, w - n, 3).astype(int):
            m = sampled_block_mean(im, int(rr), int(cc), n, 4)  # float64 sum (NumPy's was float32)
            if m > best * 1.02:
                best, r0, c0 = m, int(rr), int(cc)
    return r0, c0


def pixel_noise_dn(image: np.ndarray, window_px: int = 128) -> float:
    """Per-pixel temporal noise (DN, RMS) in the lit part of the frame.

    From the power spectrum of a lit window near the corner of the frequency plane
    (``|f_u|``, ``|f_v|`` > 0.4 cycles/px), where the optics' blur leaves no scene content (the
    lattice and its stripes live below 0.3 cycles/px) and white sensor noise is all
    there is.  The median of ``|X|^2`` of complex Gaussian noise is ln 2 E|X|^2.  A sharp
    (unblurred) image makes the estimate larger: conservative.

    Parameters
    ----------
    image : ndarray (H, W)
        The plane, DN.
    window_px : int
        The side of the lit window, px (at most the frame's, made even).

    Returns
    -------
    float
        The noise, DN RMS (at least 0.29, 8-bit quantisation).
    """
    h, w = image.shape
    n = int(min(window_px, h, w))
    n -= n % 2
    r0, c0 = _brightest_window(image, n)
    tile = image[r0 : r0 + n, c0 : c0 + n].astype(np.float64)
    e_r, e_c, hw, sw2 = _corner_dft(n)
    # the corner bins only, as two small matrix products (a partial DFT: ~1/20 of the
    # plane's bins; the same values as the FFT's to rounding)
    x = (tile - tile.mean()) * hw[:, None] * hw[None, :]
    p_med = float(median(np.abs(e_r @ ((x @ e_c[0]) + 1j * (x @ e_c[1]))) ** 2))
    return max(math.sqrt(p_med / math.log(2.0) / sw2), 0.29)  # >= 8-bit quantisation


@functools.lru_cache(maxsize=4)
def _corner_dft(n: int):
    """DFT rows / columns of the bins with ``|f|`` > 0.4 cycles/px, the Hann window, (sum w^2)^2."""
    f = np.fft.fftfreq(n)
    idx = np.flatnonzero(np.abs(f) > 0.4)
    t = np.arange(n)
    e = np.exp(-2j * math.pi * np.outer(idx, t) / n)  # (bins, n)
    hw = hann_window(n).astype(np.float64)
    # the columns' DFT as real and imaginary parts: two real products of the real tile
    e_c = (np.ascontiguousarray(e.T.real), np.ascontiguousarray(e.T.imag))
    return e, e_c, hw, float((hw**2).sum()) ** 2


HARMONICS = (1, 2, 3)


def joint_k(kappa, phi):
    """The square lattice's two wave vectors and their directions.

    Parameters
    ----------
    kappa : float
        ``|k|`` of the fundamental, rad / px.
    phi : float
        The lattice's rotation, rad.

    Returns
    -------
    k_a, k_b : ndarray (2,)
        The wave vectors of axes a and b (b is a turned by 90 degrees), rad / px.
    e_a, e_b : ndarray (2,)
        Their unit directions.
    """
    ea = np.array([math.cos(phi), math.sin(phi)])
    eb = np.array([-math.sin(phi), math.cos(phi)])
    return kappa * ea, kappa * eb, ea, eb


def _objective_numpy(res, used, kappa, phi):
    """Gradient and Hessian in (kappa, phi) of P = sum over ``used`` of ``|F(m k)|^2`` (NumPy reference)."""
    _, _, ea, eb = joint_k(kappa, phi)
    grad = np.zeros(2)
    hp = np.zeros((2, 2))
    for ax, m in used:
        f, g, hh = res[(ax, m)]
        gk = 2.0 * np.real(np.conj(f) * g)  # d|F|^2 / dk at m k
        hk = 2.0 * np.real(np.outer(np.conj(g), g) + np.conj(f) * hh)
        e1, e2 = (ea, eb) if ax == 0 else (eb, -ea)  # dk/dkappa, dk/dphi / kappa
        jk = m * np.stack([e1, kappa * e2], axis=1)  # d(m k) / d(kappa, phi)
        grad += jk.T @ gk
        hp += jk.T @ hk @ jk
        # second derivatives of m k in (kappa, phi)
        hp[0, 1] += m * (gk @ e2)
        hp[1, 0] += m * (gk @ e2)
        hp[1, 1] += m * (gk @ (-kappa * e1))
    return grad, hp


def _extrapolate_numpy(res, kappa0, phi0, kappa1, phi1):
    """The sums moved from (kappa0, phi0) to (kappa1, phi1) by their Taylor series.

    F(k + dk) = F + dF . dk + dk' d2F dk / 2 + O((dk u)^3): with dk u a few hundredths of a
    radian over the window the cubic term is far below the noise, and one pass over the
    frame is saved.
    """
    ka0, kb0, _, _ = joint_k(kappa0, phi0)
    ka1, kb1, _, _ = joint_k(kappa1, phi1)
    out = {}
    for (ax, m), (f, g, hh) in res.items():
        dk = m * ((ka1 - ka0) if ax == 0 else (kb1 - kb0))
        out[(ax, m)] = (f + g @ dk + 0.5 * dk @ hh @ dk, g + hh @ dk, hh)
    return out


# The lattice's fundamental must lie below this share of the Nyquist frequency along the
# sensor's axes (refine_joint leaves out every harmonic beyond it): an LCD pitch of at
# least 2 / 0.9 = 2.2 camera px.  Below it the refinement had no harmonic left and raised
# (issue 26: an IndexError at pitches of 1.8-1.9 px); now the lattice is not resolved and
# the fix is the spiral's alone.
SAMPLING_LIMIT = 0.9


class JointRefinement(NamedTuple):
    """:func:`refine_joint`'s result (unpacks as the 5-tuple it was)."""

    kappa: float  # |k| of the fundamental, rad / px
    phi: float  # the lattice's rotation, rad (modulo 90 degrees)
    sums: dict  # (axis, m) -> (F, dF / dk, d2F / dk2) at the last pass
    hessian: np.ndarray  # of the objective in (kappa, phi) at the solution
    used: list  # the (axis, m) harmonics in the objective


def refine_joint(
    image: np.ndarray,
    kappa: float,
    phi: float,
    *,
    harmonics=HARMONICS,
    iterations: int = 4,
    min_rel: float = 0.02,
    extrapolate_rad: float = 0.0,
    last_pass: dict | None = None,
):
    """Newton on P(kappa, phi) = sum over both axes and harmonics m of ``|F(m k)|^2.``

    The square lattice has two parameters only: k_a = kappa (cos phi, sin phi) and k_b
    = k_a turned by 90 degrees.  Every harmonic of both axes pulls on them, so the stripe
    direction's weak fundamental is carried by its strong third harmonic and by the other
    axis.  Harmonics weaker than ``min_rel`` of the strongest are left out (noise only).

    ``extrapolate_rad`` > 0 (tracking from a good start): when a Newton step moves every
    used m k by less than that phase (radians) over the window's RMS half-width, the sums
    are carried to the solution by their Taylor series instead of another pass (at the
    first step from a good start; else at the next one, after a pass at the nearer point).

    Returns (kappa, phi, sums, hessian, used) where sums[(axis, m)] = (F, dF, d2F) at the
    solution and used lists the (axis, m) pairs in the objective.  ``last_pass``, a dict,
    gets the (kappa, phi) of the last pass over the image under ``"kappa_phi"``: the sums
    carried from there by Taylor series keep that pass's d2F, and moving them back by
    :func:`extrapolate_phases` gives that pass's sums exactly.

    Parameters
    ----------
    image : ndarray (H, W) float32
        The weighted, mean-removed plane, DN.
    kappa : float
        Start ``|k|`` of the fundamental, rad / px.
    phi : float
        Start rotation of the lattice, rad.
    harmonics : tuple of int
        The harmonic orders m.
    iterations : int
        At most this many Newton steps.
    min_rel : float
        Harmonics weaker than this share of the strongest are left out, relative.
    extrapolate_rad : float
        The largest phase move the sums are carried by Taylor series instead of a pass,
        rad (0: never).
    last_pass : dict, optional
        Gets the (kappa, phi) of the last pass over the image under ``"kappa_phi"``.

    Returns
    -------
    JointRefinement
        (kappa rad / px, phi rad, sums, hessian, used).
    """
    h, w = image.shape
    hw_u = refinement_window(w).astype(np.float64)
    hw_v = refinement_window(h).astype(np.float64)
    pairs = [(ax, m) for ax in (0, 1) for m in harmonics]
    nyq = math.pi * SAMPLING_LIMIT
    hp = np.zeros((2, 2))
    used = pairs
    res = {}
    for it in range(iterations + 1):
        ka, kb, ea, eb = joint_k(kappa, phi)
        pairs_ok = [(ax, m) for ax, m in pairs if m * kappa * max(abs(math.cos(phi)), abs(math.sin(phi))) < nyq]
        if not pairs_ok:
            # every harmonic at or beyond 0.9 of the Nyquist frequency (an LCD pitch below
            # about 2.2 camera px): nothing to refine; NaN, which the callers refuse
            return JointRefinement(math.nan, math.nan, {}, np.full((2, 2), np.nan), [])
        kvec = np.array([m * (ka if ax == 0 else kb) for ax, m in pairs_ok])
        out = harmonic_sums(image, kvec, hw_u, hw_v)
        if last_pass is not None:
            last_pass["kappa_phi"] = (kappa, phi)
        res = dict(zip(pairs_ok, out))
        amp = {pm: abs(o[0]) for pm, o in res.items()}
        top = max(amp.values())
        used = [pm for pm in pairs_ok if amp[pm] >= min_rel * top or pm[1] == 1]
        grad, hp = joint_objective(res, used, kappa, phi)
        if it == iterations:
            break
        try:
            step = -np.linalg.solve(hp, grad)
        except np.linalg.LinAlgError:
            break
        concave = np.all(np.isfinite(step)) and not np.any(np.linalg.eigvalsh(hp) >= 0)
        # from the second pass on, a converged step still ends the loop as before (the
        # sums are final); otherwise a small step is carried by Taylor, saving the last
        # pass: the same (kappa, phi) as that pass would start from, and sums that differ
        # by the cubic term only (the step is a few 1e-3 rad over the window by then)
        tiny = abs(step[0]) < 1e-9 and abs(step[1]) < 1e-9 / kappa
        if concave and extrapolate_rad > 0 and (it == 0 or not tiny):
            m_max = max(m for _, m in used)
            move = m_max * math.hypot(step[0], kappa * step[1]) * HALF_WIDTH * max(h, w)
            if move < extrapolate_rad:
                k1, p1 = kappa + step[0], phi + step[1]
                res = extrapolate_phases(res, kappa, phi, k1, p1)
                grad, hp = joint_objective(res, used, k1, p1)
                return JointRefinement(k1, p1, res, hp, used)
        if not concave:
            # not yet where P is concave: a quarter-bin step uphill in each parameter
            q = 0.25 * 2 * math.pi / max(h, w)
            step = np.array([q * np.sign(grad[0]), q / kappa * np.sign(grad[1])])
        step[0] = float(np.clip(step[0], -0.5 * 2 * math.pi / max(h, w), 0.5 * 2 * math.pi / max(h, w)))
        step[1] = float(np.clip(step[1], -0.5 * 2 * math.pi / max(h, w) / kappa, 0.5 * 2 * math.pi / max(h, w) / kappa))
        if abs(step[0]) < 1e-9 and abs(step[1]) < 1e-9 / kappa:
            # converged: the sums at this point are final (the step is far below their
            # precision), no need for another pass over the frame
            break
        kappa += step[0]
        phi += step[1]
    return JointRefinement(kappa, phi, res, hp, used)


MAX_HARMONIC_CHI2 = 12.0  # a harmonic's own peak vs the joint lattice (2 dof; p = 0.25 %)


def harmonic_chi2_numpy(res, used, noise_f2: float) -> dict:
    """How far each harmonic's own periodogram peak lies from the joint lattice.

    At the joint solution every harmonic (a, m) still has its own gradient g and Hessian H
    of ``|F(m k)|^2``; one Newton step, d = -H^-1 g, is where its own peak is, and
    chi2 = d' (-H) d / E|F_noise|^2 is that offset in units of its noise (the same
    scaling as the lattice covariance).  Returns {(axis, m): chi2}, NaN where the
    harmonic's own ``|F|^2`` is not concave there (too weak to tell).
    """
    out = {}
    for pm in used:
        f, g, hh = res[pm]
        gk = 2.0 * np.real(np.conj(f) * g)
        hk = 2.0 * np.real(np.outer(np.conj(g), g) + np.conj(f) * hh)
        try:
            if np.any(np.linalg.eigvalsh(hk) >= 0):
                raise np.linalg.LinAlgError
            d = -np.linalg.solve(hk, gk)
        except np.linalg.LinAlgError:
            out[pm] = math.nan
            continue
        out[pm] = float(d @ (-hk) @ d) / max(noise_f2, 1e-300)
    return out


# The Newton loops below evaluate the objective, the Taylor moves and the per-harmonic
# checks a dozen times per fix on six 2-vectors: NumPy's per-call overhead (tens of us per
# tiny array op) was ~5 ms per tracking fix, more than the arithmetic.  These are the same
# formulas in Python scalars (the *_numpy functions above are the references the tests
# compare against, to ~1e-15 relative).


def gk_hk(f, g, hh):
    """(gk, hk) of ``|F|^2`` at one harmonic: 2 Re(F* dF), 2 Re(dF* dF' + F* d2F), as Python floats.

    Parameters
    ----------
    f : complex
        F, DN.
    g : array_like (2,) complex
        The derivative dF / dk, DN px.
    hh : array_like (2, 2) complex
        The second derivative d2F / dk2, DN px^2.

    Returns
    -------
    tuple of float
        (gk0, gk1, hk00, hk01, hk10, hk11): the gradient (DN^2 px) and the Hessian
        (DN^2 px^2) of ``|F|^2`` in k.
    """
    f = complex(f)
    g0, g1 = complex(g[0]), complex(g[1])
    h00, h01, h11 = complex(hh[0, 0]), complex(hh[0, 1]), complex(hh[1, 1])
    fc = f.conjugate()
    gk0 = 2.0 * (fc * g0).real
    gk1 = 2.0 * (fc * g1).real
    k00 = 2.0 * (g0.conjugate() * g0 + fc * h00).real
    k01 = 2.0 * (g0.conjugate() * g1 + fc * h01).real
    k10 = 2.0 * (g1.conjugate() * g0 + fc * complex(hh[1, 0])).real
    k11 = 2.0 * (g1.conjugate() * g1 + fc * h11).real
    return gk0, gk1, k00, k01, k10, k11


def joint_objective(res, used, kappa, phi):
    """Gradient and Hessian in (kappa, phi) of P = sum over ``used`` of ``|F(m k)|^2.``

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2): the lattice sums at the current solution, DN,
        DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    kappa : float
        ``|k|`` of the fundamental, rad / px.
    phi : float
        The lattice's rotation, rad.

    Returns
    -------
    gradient : ndarray (2,)
        dP / d(kappa, phi), DN^2 px and DN^2 / rad.
    hessian : ndarray (2, 2)
        d2P / d(kappa, phi)^2.
    """
    c, s = math.cos(phi), math.sin(phi)
    g0 = g1 = 0.0
    p00 = p01 = p10 = p11 = 0.0
    for ax, m in used:
        gk0, gk1, k00, k01, k10, k11 = gk_hk(*res[(ax, m)])
        # dk/dkappa = e1, dk/dphi = kappa e2 (times m)
        if ax == 0:
            e10, e11, e20, e21 = c, s, -s, c
        else:
            e10, e11, e20, e21 = -s, c, -c, -s
        j00, j10 = m * e10, m * e11
        j01, j11 = m * kappa * e20, m * kappa * e21
        g0 += j00 * gk0 + j10 * gk1
        g1 += j01 * gk0 + j11 * gk1
        # jk' hk jk
        a0 = k00 * j00 + k01 * j10
        a1 = k10 * j00 + k11 * j10
        b0 = k00 * j01 + k01 * j11
        b1 = k10 * j01 + k11 * j11
        p00 += j00 * a0 + j10 * a1
        p01 += j00 * b0 + j10 * b1
        p10 += j01 * a0 + j11 * a1
        p11 += j01 * b0 + j11 * b1
        # second derivatives of m k in (kappa, phi)
        t = m * (gk0 * e20 + gk1 * e21)
        p01 += t
        p10 += t
        p11 += m * (gk0 * (-kappa * e10) + gk1 * (-kappa * e11))
    return np.array([g0, g1]), np.array([[p00, p01], [p10, p11]])


def extrapolate_phases(res, kappa0, phi0, kappa1, phi1):
    """The sums moved from (kappa0, phi0) to (kappa1, phi1) by their Taylor series.

    As :func:`_extrapolate_numpy` (the reasoning is there), in Python scalars.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at (kappa0, phi0), DN, DN px, DN px^2.
    kappa0, phi0 : float
        Where the sums are: ``|k|`` in rad / px, rotation in rad.
    kappa1, phi1 : float
        Where to move them to: rad / px, rad.

    Returns
    -------
    dict
        The sums at (kappa1, phi1), keyed as ``res`` (d2F kept).
    """
    ka0, kb0, _, _ = joint_k(kappa0, phi0)
    ka1, kb1, _, _ = joint_k(kappa1, phi1)
    da = (float(ka1[0] - ka0[0]), float(ka1[1] - ka0[1]))
    db = (float(kb1[0] - kb0[0]), float(kb1[1] - kb0[1]))
    out = {}
    for (ax, m), (f, g, hh) in res.items():
        d0, d1 = da if ax == 0 else db
        d0, d1 = m * d0, m * d1
        g0, g1 = complex(g[0]), complex(g[1])
        h00, h01, h10, h11 = complex(hh[0, 0]), complex(hh[0, 1]), complex(hh[1, 0]), complex(hh[1, 1])
        hd0 = h00 * d0 + h01 * d1
        hd1 = h10 * d0 + h11 * d1
        f1 = complex(f) + (g0 * d0 + g1 * d1) + 0.5 * (d0 * hd0 + d1 * hd1)
        out[(ax, m)] = (f1, np.array([g0 + hd0, g1 + hd1]), hh)
    return out


def harmonic_chi2(res, used, noise_f2: float) -> dict:
    """How far each harmonic's own periodogram peak lies from the joint lattice.

    As :func:`harmonic_chi2_numpy` (the definition is there), in Python scalars; a 2 x 2
    symmetric Hessian is negative definite when its first element is negative and its
    determinant positive.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2): the lattice sums at the current solution, DN,
        DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    noise_f2 : float
        E|F_noise|^2, DN^2.

    Returns
    -------
    dict
        (axis, m) -> chi2, relative (NaN where the harmonic's ``|F|^2`` is not concave).
    """
    out = {}
    den = max(noise_f2, 1e-300)
    for pm in used:
        gk0, gk1, k00, k01, k10, k11 = gk_hk(*res[pm])
        det = k00 * k11 - k01 * k10
        if not (k00 < 0.0 and k11 < 0.0 and det > 0.0):
            out[pm] = math.nan
            continue
        d0 = -(k11 * gk0 - k01 * gk1) / det
        d1 = -(-k10 * gk0 + k00 * gk1) / det
        out[pm] = -(d0 * (k00 * d0 + k01 * d1) + d1 * (k10 * d0 + k11 * d1)) / den
    return out


def axis_offsets(res, used):
    """Per lattice axis its own wave vector's offset from the joint (square) one, rad/px.

    Each harmonic's own periodogram peak lies d from m k of the joint lattice; per axis the
    d / m of its harmonics, weighted by their Hessians, give that axis's offset.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2): the lattice sums at the current solution, DN,
        DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.

    Returns
    -------
    ((float, float), (float, float)) or None
        ((da_u, da_v), (db_u, db_v)), rad / px, or None where an axis has no concave peak.
    """
    # per axis sum W and sum W d / m (W = -m^2 times the harmonic's symmetrised Hessian), in
    # Python scalars: the 2 x 2 arrays and solves of NumPy cost ~0.1 ms a fix
    acc = {0: [0.0] * 5, 1: [0.0] * 5}  # w00, w01, w11, (W d)0, (W d)1
    for ax, m in used:
        gk0, gk1, k00, k01, k10, k11 = gk_hk(*res[(ax, m)])
        det = k00 * k11 - k01 * k10
        if not (k00 < 0.0 and k11 < 0.0 and det > 0.0):
            continue
        d0, d1 = -(k11 * gk0 - k01 * gk1) / det / m, -(-k10 * gk0 + k00 * gk1) / det / m
        w00, w01, w11 = -k00 * m * m, -0.5 * (k01 + k10) * m * m, -k11 * m * m
        a = acc[ax]
        a[0] += w00
        a[1] += w01
        a[2] += w11
        a[3] += w00 * d0 + w01 * d1
        a[4] += w01 * d0 + w11 * d1
    off = []
    for ax in (0, 1):
        w00, w01, w11, b0, b1 = acc[ax]
        det = w00 * w11 - w01 * w01
        if not det > 0.0:
            return None
        off.append(((w11 * b0 - w01 * b1) / det, (w00 * b1 - w01 * b0) / det))
    return tuple(off)


def non_square_ppm(res, used, kappa, phi) -> tuple[float, float]:
    """How far the image of the lattice is from square: (anisotropy, shear), ppm.

    Each harmonic's own periodogram peak lies d from m k of the joint (square) lattice;
    per axis the d / m of its harmonics, weighted by their Hessians, give that axis's own
    wave vector offset da, db.  Anisotropy (db . e_b - da . e_a) / kappa, shear
    (da . e_b + db . e_a) / kappa (the antisymmetric part is a turn, which phi takes).
    The LCD is square; its image is not when the camera moves during a rolling-shutter
    readout (0.2 px over the frame: 100-200 ppm), which the locator does not model, or
    looks at the screen askew (1 - cos of the tilt: 150 ppm at 1 degree), which camera.json's
    projection accounts for (:func:`~spiralpos.locator.lattice.lens.correct_lattice`).  Still
    views of the twin: within +-10 ppm (20 views).  NaN where an axis has no concave peak.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2): the lattice sums at the current solution, DN,
        DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    kappa : float
        ``|k|`` of the fundamental, rad / px.
    phi : float
        The lattice's rotation, rad.

    Returns
    -------
    (float, float)
        (anisotropy, shear), ppm.
    """
    off = axis_offsets(res, used)
    if off is None:
        return (math.nan, math.nan)
    (da0, da1), (db0, db1) = off
    c, s = math.cos(phi), math.sin(phi)  # e_a = (c, s), e_b = (-s, c)
    aniso = (-db0 * s + db1 * c) - (da0 * c + da1 * s)
    shear = (-da0 * s + da1 * c) + (db0 * c + db1 * s)
    return (float(1e6 * aniso / kappa), float(1e6 * shear / kappa))


def residual_step_rad(res, used, kappa, phi, side_px) -> float:
    """How far (kappa, phi) still is from the peak of P, rad.

    The phase that the Newton step from the sums ``res`` would move the highest used
    harmonic by over the window's RMS half-width (inf where P is not concave there).

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2): the lattice sums at the current solution, DN,
        DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    kappa : float
        ``|k|`` of the fundamental, rad / px.
    phi : float
        The lattice's rotation, rad.
    side_px : float
        The refinement window's side, px.

    Returns
    -------
    float
        The phase, rad.
    """
    grad, hp = joint_objective(res, used, kappa, phi)
    # the 2 x 2 solve and concavity test in Python scalars (np.linalg's ~0.1 ms a fix)
    h00, h11, h01 = float(hp[0, 0]), float(hp[1, 1]), 0.5 * float(hp[0, 1] + hp[1, 0])
    det = h00 * h11 - h01 * h01
    if not (h00 < 0.0 and det > 0.0):
        return math.inf
    g0, g1 = float(grad[0]), float(grad[1])
    s0, s1 = -(h11 * g0 - h01 * g1) / det, -(h00 * g1 - h01 * g0) / det
    m_max = max(m for _, m in used)
    return float(m_max * math.hypot(s0, kappa * s1) * HALF_WIDTH * side_px)


def worst_inconsistent(res, keep, noise_f2):
    """The harmonic of ``keep`` whose own peak disagrees most with the lattice the sums are at.

    Only if its chi2 exceeds MAX_HARMONIC_CHI2 and more than three are kept; else None.

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2) at the lattice, DN, DN px, DN px^2.
    keep : list of (int, int)
        The (axis, m) harmonics in the objective.
    noise_f2 : float
        E|F_noise|^2, DN^2.

    Returns
    -------
    (int, int) or None
        The (axis, m) to leave out, or None.
    """
    if len(keep) <= 3:
        return None
    chi = harmonic_chi2(res, keep, noise_f2)
    worst = max(keep, key=lambda pm: chi[pm] if math.isfinite(chi[pm]) else -1.0)
    return worst if chi[worst] > MAX_HARMONIC_CHI2 else None


def drop_inconsistent_harmonics(res, used, kappa, phi, noise_f2, side_px):
    """(kappa, phi) again without the harmonics whose own peak disagrees with the lattice.

    Across a line edge the optics turn the amplitude step into a phase excursion, and a
    weak harmonic made of nearly cancelling sub-pixels (the fundamental and 2nd harmonic
    across RGB stripes) turns it into a large one: over the frame that reads as a phase
    slope, i.e. a wrong wave vector, 1e-5 to 1e-4 of kappa off on its own at some views
    (measured on twin frames), where the other harmonics agree to 1e-7.  Such a
    harmonic pulls the joint scale by a few 1e-6.  So, one at a time, the worst harmonic
    with chi2 above MAX_HARMONIC_CHI2 is left out of (kappa, phi) and the lattice solved
    again (keeping at least three harmonics); the sums are carried to each new solution
    by their Taylor series (the moves are ~1e-6 of kappa: no pass over the frame).

    Parameters
    ----------
    res : dict
        (axis, m) -> (F, dF / dk, d2F / dk2): the lattice sums at the current solution, DN,
        DN px, DN px^2.
    used : list of (int, int)
        The (axis, m) harmonics in the objective.
    kappa : float
        ``|k|`` of the fundamental, rad / px.
    phi : float
        The lattice's rotation, rad.
    noise_f2 : float
        E|F_noise|^2, DN^2.
    side_px : float
        The refinement window's side, px.

    Returns
    -------
    kappa : float
        ``|k|`` of the fundamental, rad / px.
    phi : float
        The lattice's rotation, rad.
    sums : dict
        The sums at the solution, keyed as ``res``.
    hessian : ndarray (2, 2)
        Of the objective in (kappa, phi) at the solution.
    used : list of (int, int)
        The harmonics kept.
    rejected : list of (int, int)
        The harmonics left out.
    """
    keep = list(used)
    bad = []
    for _ in range(3):
        worst = worst_inconsistent(res, keep, noise_f2)
        if worst is None:
            break
        trial = [pm for pm in keep if pm != worst]
        k1, p1, r1 = kappa, phi, res
        ok = True
        for _ in range(2):  # Newton on the rest, from the current solution
            grad, hp = joint_objective(r1, trial, k1, p1)
            try:
                step = -np.linalg.solve(hp, grad)
            except np.linalg.LinAlgError:
                ok = False
                break
            m_max = max(m for _, m in trial)
            if (
                not (np.all(np.isfinite(step)) and np.all(np.linalg.eigvalsh(hp) < 0))
                or m_max * math.hypot(step[0], k1 * step[1]) * HALF_WIDTH * side_px > 0.05
            ):
                ok = False  # not a small move: keep the joint solution
                break
            r1 = extrapolate_phases(r1, k1, p1, k1 + step[0], p1 + step[1])
            k1, p1 = k1 + step[0], p1 + step[1]
        if not ok:
            break
        kappa, phi, res, keep = k1, p1, r1, trial
        bad.append(worst)
    _, hp = joint_objective(res, keep, kappa, phi)
    return kappa, phi, res, hp, keep, bad


@dataclass(frozen=True)
class LatticeFine:
    """The refined square lattice.

    Attributes
    ----------
    success, message
    kappa_rad_per_px : float
        ``|k|``, rad per camera pixel (period 2 pi / kappa).
    phi_rad : float
        Direction of axis a's wave vector in camera coordinates, in (-pi/4, pi/4].
    cov_kappa_phi : ndarray (2, 2)
    phase_rad : ndarray (2, M)
        arg F(m k) at the frame centre for axis a (row 0) and b (row 1), harmonics m.
    phase_var : ndarray (2, M)
        Their variances (inf where a harmonic was not used).
    amplitude_dn : ndarray (2, M)
        Amplitude of each harmonic, DN.
    harmonics : tuple of int
    contrast, snr : float
        Fundamental amplitude over mean level; strongest peak over noise (amplitude).
    noise_dn : float
        Per-pixel noise estimate.
    fit_pairs : tuple of (axis, m)
        The harmonics whose peaks (kappa, phi) rest on (the others disagreed with the
        square lattice, see ``drop_inconsistent_harmonics``); axes as the rows of ``phase_rad``.
    lens_scale_gradient : (float, float)
        After a lens correction (:func:`~spiralpos.locator.lattice.lens.correct_lattice`):
        d ln(kappa) / d(k1, k2) of that correction (how an error of the lens's calibration
        moves the scale); (0, 0) otherwise.
    lit_level_dn : float
        Mean level of the lit part of the frame (the weighted mean the lattice sums take
        out; the plain mean without a weight), DN: ``amplitude_dn / lit_level_dn`` is each
        harmonic's modulation depth, which depends on the optics (defocus, motion blur),
        not on the view.
    non_square_ppm : (float, float)
        How far the image of the lattice is from square (:func:`non_square_ppm`):
        (``|k_b|`` - ``|k_a|``) / kappa and the shear, ppm, for the axes as the rows of
        ``phase_rad``; after :func:`~spiralpos.locator.lattice.lens.correct_lattice`, less
        what the known lens and projection make of a square lattice.
    weight_moments_px : (float, float, float, float, float)
        The lit weight's (times the window's) centroid (u, v), px, and its second moments
        uu, uv, vv about the frame centre, px^2 (NaN without a lit weight; ``correct_lattice``
        without one takes a uniform weight).
    scale_gradient_per_px : (float, float)
        How the lattice's ``|k|`` changes across the frame, relative per px along u' and v', from
        the curvature of its phase (:mod:`~spiralpos.locator.lattice.curvature`; a keystone shows
        here); after ``correct_lattice``, less what the known lens and projection make of it
        (NaN without a lit weight).
    scale_gradient_model_per_px : (float, float)
        After ``correct_lattice``: what the lens and projection make of it ((0, 0) otherwise).
    rolling_shutter : bool
        Measured for a rolling-shutter camera (:mod:`spiralpos.locator.lattice.readout`): the readout's
        motion was read (``readout_motion_px``).
    readout_motion_px : (float, float)
        Then: how far the image of the screen moved from the first row's readout to the
        last's, (u, v) px; (0, 0) otherwise.
    readout_motion_cov_px2 : ((float, float), (float, float))
        Its covariance, px^2.
    readout_centre_var_px2 : float
        The variance the readout's slopes add to the position at the frame centre, px^2
        (:func:`~spiralpos.locator.lattice.readout.centre_variance_px2`).
    square_kappa_phi : (float, float)
        The square lattice's (kappa, phi) before the rolling-shutter refinement (the same as
        ``kappa_rad_per_px``, ``phi_rad`` up to a quarter turn without it).
    square_fit : LatticeFine or None
        With ``rolling_shutter``: the same frame's square lattice (a global shutter's
        measurement), for views whose readout reading is within what still views read
        (:func:`~spiralpos.locator.lattice.readout.chosen_lattice`).
    readout_corrected : bool
        The phases, kappa and phi are the rolling-shutter lattice's (False: the square
        lattice's; with ``rolling_shutter`` the readout's reading is then kept as a
        diagnostic).
    readout_acceleration_per_px : (float, float)
        A rolling-shutter lattice's: how the image's speed changed during the readout, the
        second derivative in v' of its displacement, (u, v) px / px^2
        (:func:`~spiralpos.locator.lattice.curvature.readout_acceleration`; after ``correct_lattice``, less what
        the known lens and projection make of it); NaN otherwise.
    readout_lever_px2 : float
        Where the plane the lattice's phases are read with puts v'^2 at the frame centre, px^2
        (:func:`~spiralpos.locator.lattice.curvature.regression_lever_px2`): an acceleration A moves the phases'
        image there by A times this over 2.
    readout_accel_corrected : bool
        The phases were moved to the centre row's for that acceleration
        (:func:`~spiralpos.locator.lattice.readout.with_acceleration`), and ``scale_gradient_per_px`` is then
        the joint reading below.
    scale_gradient_joint_per_px, scale_gradient_joint_model_per_px : (float, float)
        A rolling-shutter lattice's keystone read jointly with the acceleration
        (:func:`~spiralpos.locator.lattice.curvature.keystone_and_acceleration`), and what the lens and
        projection make of it (after ``correct_lattice``; the first less that).
    """

    success: bool
    message: str
    kappa_rad_per_px: float
    phi_rad: float
    cov_kappa_phi: np.ndarray
    phase_rad: np.ndarray
    phase_var: np.ndarray
    amplitude_dn: np.ndarray
    harmonics: tuple
    contrast: float
    snr: float
    noise_dn: float
    fit_pairs: tuple = ()
    lens_scale_gradient: tuple = (0.0, 0.0)
    lit_level_dn: float = math.nan
    non_square_ppm: tuple = (math.nan, math.nan)
    weight_moments_px: tuple = (math.nan,) * 5
    scale_gradient_per_px: tuple = (math.nan, math.nan)
    scale_gradient_model_per_px: tuple = (0.0, 0.0)
    rolling_shutter: bool = False
    readout_motion_px: tuple = (0.0, 0.0)
    readout_motion_cov_px2: tuple = ((0.0, 0.0), (0.0, 0.0))
    readout_centre_var_px2: float = 0.0
    square_kappa_phi: tuple = (math.nan, math.nan)
    square_fit: LatticeFine | None = None
    readout_corrected: bool = False
    readout_acceleration_per_px: tuple = (math.nan, math.nan)
    readout_lever_px2: float = math.nan
    readout_accel_corrected: bool = False
    scale_gradient_joint_per_px: tuple = (math.nan, math.nan)
    scale_gradient_joint_model_per_px: tuple = (0.0, 0.0)

    @property
    def period_px(self) -> float:
        return 2.0 * math.pi / self.kappa_rad_per_px

    @property
    def k_rad_per_px(self) -> np.ndarray:
        ka, kb, _, _ = joint_k(self.kappa_rad_per_px, self.phi_rad)
        return np.array([ka, kb])


def fine_failed(message: str, contrast=0.0, snr=0.0) -> LatticeFine:
    """A failed lattice result: NaN lattice, infinite phase variances.

    Parameters
    ----------
    message : str
        Why it failed.
    contrast : float
        The fundamental's amplitude over the mean level, relative.
    snr : float
        The strongest peak over the noise (amplitude), relative.

    Returns
    -------
    LatticeFine
        With ``success`` False.
    """
    m = len(HARMONICS)
    return LatticeFine(
        False,
        message,
        math.nan,
        math.nan,
        np.full((2, 2), np.nan),
        np.full((2, m), np.nan),
        np.full((2, m), np.inf),
        np.zeros((2, m)),
        HARMONICS,
        contrast,
        snr,
        math.nan,
    )


def weighted_frame(
    image: np.ndarray,
    hu: np.ndarray,
    hv: np.ndarray,
    *,
    weight: np.ndarray | None = None,
    weight_small: tuple[np.ndarray, int] | None = None,
    out: np.ndarray | None = None,
):
    """W (I - c): the frame minus its lit-weighted mean level c, times the lit weight W.

    One compiled pass (:mod:`spiralpos.locator.kernels.lattice`) that also sums the window times the weight;
    c from every 4th row and column (good to << 1 % of the level, which is all the leak
    suppression of :func:`measure_lattice` needs, at 1/16 of a pass).

    Parameters
    ----------
    image : ndarray (H, W)
        The frame's uint8 / uint16 plane, or float32.
    hu, hv : ndarray
        The window along the columns (W,) and the rows (H,).
    weight, weight_small
        The full-frame weight, or the decimated one and its decimation (upsampled on the
        fly, see :func:`measure_lattice`); exactly one of them.
    out : ndarray (H, W) float32, optional
        Where to write W (I - c).

    Returns
    -------
    (ndarray (H, W) float32, (sum hv hu W, sum (hv hu W)^2, sum I), float)
        W (I - c), the window sums and the frame's sum, and c (DN).
    """

    if (weight is None) == (weight_small is None):
        raise ValueError("give weight or weight_small, one of them")
    h, w = image.shape
    img = np.empty((h, w), np.float32) if out is None else out
    im = _readable(image)
    if weight_small is not None:
        small, d = weight_small
        small = np.ascontiguousarray(small, dtype=np.float32)
        hs, ws_ = small.shape
        cy, ay = kl.linear_taps(h, hs, min(hs * int(d), h))
        cx, ax = kl.linear_taps(w, ws_, min(ws_ * int(d), w))
        hrows = kl.rows_h(small, cx, ax)
        c = kl.weighted_mean_small(im, hrows, cy, ay, 4)
        sw = kl.demean_weight_small(im, hrows, cy, ay, c, hu, hv, img)
    else:
        wt32 = np.ascontiguousarray(weight, dtype=np.float32)
        c = kl.weighted_mean_sampled(im, wt32, 4)
        sw = kl.demean_weight(im, wt32, c, hu, hv, img)
    return img, sw, float(c)
