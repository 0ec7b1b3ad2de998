"""Compiled full-frame passes of the lattice stage (numba, cached on disk).

:func:`spiralpos.locator.lattice.measure_lattice` needs, before its BLAS sums, the frame
minus its lit-weighted mean times the lit weight, ``W (I - c)``, and the window sums
``sum hv hu W`` and ``sum (hv hu W)^2``.  In NumPy that is five full-frame passes with two
frame-sized temporaries (plus one more to upsample the decimated weight with OpenCV);
here it is one pass that writes the single output array, reading the frame's own
uint8 / uint16 plane (or float32) without a float copy of it, with the weight interpolated on
the fly from the decimated grid exactly as ``cv2.resize(..., INTER_LINEAR)`` does it
(half-pixel centres, edge replication; the same float32 products and sums, so the weight
agrees bit for bit on whole blocks, see the tests).  The window sums are accumulated in
float64 (the NumPy reference used float32 BLAS: they agree to ~1e-7 relative).

``cache=True``: compiled once per machine, as :mod:`spiralpos.locator.kernels`.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numba import njit

_TLS = threading.local()

__all__ = [
    "linear_taps",
    "rows_h",
    "weighted_mean_sampled",
    "weighted_mean_small",
    "demean_weight",
    "demean_weight_small",
    "upsample_small",
]


def linear_taps(n_out: int, n_in: int, n_used: int | None = None):
    """OpenCV's INTER_LINEAR taps for resizing ``n_in`` samples to ``n_used`` (<= ``n_out``).

    Output sample j is ``(1 - alpha[j]) s[index[j]] + alpha[j] s[index[j] + 1]`` (index + 1
    is clamped to the last sample, where alpha is 0).  Outputs beyond ``n_used`` repeat the
    last one (edge replication of a resize to whole blocks).

    Parameters
    ----------
    n_out : int
        The number of output samples, px.
    n_in : int
        The number of input samples, px.
    n_used : int, optional
        The size the resize is to (default ``n_out``), px.

    Returns
    -------
    index : ndarray (n_out,) int64
        The input sample left of each output sample.
    alpha : ndarray (n_out,) float32
        The weight of the sample right of it, 0 .. 1.
    """
    if n_used is None:
        n_used = n_out
    scale = 1.0 / (n_used / n_in)  # as OpenCV: the inverse of the double ratio
    j = np.arange(n_out)
    j = np.minimum(j, n_used - 1)
    f = ((j + 0.5) * scale - 0.5).astype(np.float32)
    s = np.floor(f).astype(np.int64)
    a = (f - s).astype(np.float32)
    lo = s < 0
    a[lo], s[lo] = 0.0, 0
    hi = s >= n_in - 1
    a[hi], s[hi] = 0.0, n_in - 1
    return s, a


@njit(cache=True)
def weighted_mean_sampled(image, weight, step):
    """``sum(I W) / sum(W)`` over every ``step``-th row and column (float64 sums)."""
    h, w = image.shape
    s_iw = 0.0
    s_w = 0.0
    for r in range(0, h, step):
        for c in range(0, w, step):
            wt = weight[r, c]
            s_iw += np.float32(image[r, c]) * wt
            s_w += wt
    return s_iw / max(s_w, 1e-12)


def rows_h(small, cx, ax):
    """Every row of ``small`` interpolated along the columns (OpenCV's first, horizontal step).

    Written into a per-thread buffer kept between frames (a fresh 1.3 MB array costs more
    in first-touch page faults than the interpolation): valid until the next call.

    Parameters
    ----------
    small : ndarray (hs, ws) float32
        The decimated weight, relative.
    cx : array_like (W,) int
        The left input column of each output column (:func:`linear_taps`).
    ax : array_like (W,) float32
        The weight of the column right of it, 0 .. 1.

    Returns
    -------
    ndarray (hs, W) float32
        The rows interpolated to the full width (the per-thread buffer).
    """
    hs, ws = small.shape
    cx = np.asarray(cx, np.int64)
    ax = np.asarray(ax, np.float32)
    shape = (hs, cx.shape[0])
    buf = getattr(_TLS, "rows", None)
    if buf is None or buf.shape != shape:
        buf = np.empty(shape, np.float32)
        if buf.size <= 4_000_000:
            _TLS.rows = buf
    # unsigned indices: numba then needs no negative-index wrap-around test per look-up,
    # and the loop runs ~1.8x faster (the same values)
    x0 = cx.astype(np.uint32)
    x1 = np.minimum(cx + 1, ws - 1).astype(np.uint32)
    return _rows_h(small, x0, x1, np.float32(1.0) - ax, ax, buf)


@njit(cache=True)
def _rows_h(small, x0, x1, a0, a1, out):
    hs = small.shape[0]
    w = x0.shape[0]
    for y in range(hs):
        s = small[y]
        o = out[y]
        for c in range(w):
            o[c] = s[x0[c]] * a0[c] + s[x1[c]] * a1[c]
    return out


@njit(cache=True)
def _row_v(hrows, sy, ay, row):
    """One output row: the vertical step between two horizontally interpolated rows."""
    sy1 = min(sy + 1, hrows.shape[0] - 1)
    by0 = np.float32(1.0) - ay
    r0 = hrows[sy]
    r1 = hrows[sy1]
    for c in range(row.shape[0]):
        row[c] = r0[c] * by0 + r1[c] * ay


@njit(cache=True, fastmath=True)
def _demean_row(img_row, wt_row, cf, hu32, out_row):
    """out = (I - c) W along one row; returns (sum hu W, sum (hu W)^2, sum I) (float32 lanes)."""
    a1 = np.float32(0.0)
    a2 = np.float32(0.0)
    a3 = np.float32(0.0)
    for col in range(img_row.shape[0]):
        wt = wt_row[col]
        im = np.float32(img_row[col])  # exact for uint8 / uint16 frames
        out_row[col] = (im - cf) * wt
        x = hu32[col] * wt
        a1 += x
        a2 += x * x
        a3 += im
    return a1, a2, a3


@njit(cache=True)
def weighted_mean_small(image, hrows, cy, ay, step):
    """As :func:`weighted_mean_sampled` with the weight upsampled on the fly.

    ``hrows``: the decimated weight's rows interpolated along the columns
    (:func:`rows_h`); ``cy, ay``: the row taps of :func:`linear_taps`.
    """
    h, w = image.shape
    hs = hrows.shape[0]
    s_iw = 0.0
    s_w = 0.0
    for r in range(0, h, step):
        sy = cy[r]
        sy1 = min(sy + 1, hs - 1)
        a_y = ay[r]
        by0 = np.float32(1.0) - a_y
        for c in range(0, w, step):
            wt = hrows[sy, c] * by0 + hrows[sy1, c] * a_y
            s_iw += np.float32(image[r, c]) * wt
            s_w += wt
    return s_iw / max(s_w, 1e-12)


@njit(cache=True)
def demean_weight(image, weight, c, hu, hv, out):
    """``out = (image - c) * weight`` (float32, as NumPy).

    Returns (sum hv hu W, sum (hv hu W)^2, sum I): the window sums of the weight and the
    frame's sum (for its mean level).

    The row sums run in float32 lanes (vectorised), the sum over rows in float64: ~1e-7
    relative, as the float32 BLAS products they replace.
    """
    h, w = image.shape
    cf = np.float32(c)
    hu32 = hu.astype(np.float32)
    sw1 = 0.0
    sw2 = 0.0
    s_im = 0.0
    for r in range(h):
        a1, a2, a3 = _demean_row(image[r], weight[r], cf, hu32, out[r])
        sw1 += hv[r] * a1
        sw2 += hv[r] * hv[r] * a2
        s_im += a3
    return sw1, sw2, s_im


@njit(cache=True)
def demean_weight_small(image, hrows, cy, ay, c, hu, hv, out):
    """As :func:`demean_weight`, the weight upsampled on the fly from ``hrows``.

    ``hrows``: the decimated weight's rows interpolated along the columns
    (:func:`rows_h`); ``cy, ay``: the row taps of :func:`linear_taps`.
    """
    h, w = image.shape
    cf = np.float32(c)
    hu32 = hu.astype(np.float32)
    row = np.empty(w, np.float32)
    sw1 = 0.0
    sw2 = 0.0
    s_im = 0.0
    for r in range(h):
        _row_v(hrows, cy[r], ay[r], row)
        a1, a2, a3 = _demean_row(image[r], row, cf, hu32, out[r])
        sw1 += hv[r] * a1
        sw2 += hv[r] * hv[r] * a2
        s_im += a3
    return sw1, sw2, s_im


def upsample_small(small, cy, ay, cx, ax, out):
    """The upsampled weight itself (the reference for the tests; the passes above inline it).

    Parameters
    ----------
    small : ndarray (hs, ws) float32
        The decimated weight, relative.
    cy, ay : ndarray (H,)
        The rows' taps (:func:`linear_taps`): int index and float32 weight.
    cx, ax : ndarray (W,)
        The columns' taps: int index and float32 weight.
    out : ndarray (H, W) float32
        Where to write the weight.

    Returns
    -------
    ndarray (H, W) float32
        ``out``, the weight on the full frame.
    """
    return _upsample_rows(rows_h(small, cx, ax), cy, ay, out)


@njit(cache=True)
def _upsample_rows(hrows, cy, ay, out):
    for r in range(out.shape[0]):
        _row_v(hrows, cy[r], ay[r], out[r])
    return out


_PHASOR_BLOCK = 64


@njit(cache=True)
def _phasors(k, n, out_r, out_i):
    """cos and sin of -k (j + 1/2 - n / 2) for j = 0 .. n - 1, into out_r, out_i.

    In blocks: the exact value at each block's start times a table of the offsets within a
    block (angle addition: 4 products), so n + 2 n / 64 sines and cosines become 128 + 2 n
    / 64; within a few 1e-16 of the direct values (whose own argument, -k u at ``|k u|`` of up to
    ~10^3 rad, is rounded to ~1e-13 rad).  The direct sines and cosines were 30 % of a pass
    of the lattice sums.
    """
    b = _PHASOR_BLOCK
    tr = np.empty(b)
    ti = np.empty(b)
    for j in range(b):
        tr[j] = math.cos(-k * j)
        ti[j] = math.sin(-k * j)
    for j0 in range(0, n, b):
        ph = -k * ((j0 + 0.5) - n / 2.0)
        br = math.cos(ph)
        bi = math.sin(ph)
        for j in range(min(b, n - j0)):
            out_r[j0 + j] = br * tr[j] - bi * ti[j]
            out_i[j0 + j] = br * ti[j] + bi * tr[j]


@njit(cache=True)
def sum_columns(ku, hw_u):
    """The real (w, 6 n) float32 column block of the lattice sums, for n wave vectors.

    Column 3 i + j is Re(hw e^{-i k_i u'} u'^j) (j = 0, 1, 2), column 3 n + 3 i + j its
    imaginary part; u' = col + 0.5 - w / 2 (as :func:`spiralpos.locator.lattice.core._columns`).
    """
    w = hw_u.shape[0]
    n = ku.shape[0]
    out = np.empty((w, 6 * n), np.float32)
    cr = np.empty((n, w))
    ci = np.empty((n, w))
    for i in range(n):
        _phasors(ku[i], w, cr[i], ci[i])
    for c in range(w):
        u = (c + 0.5) - w / 2.0
        for i in range(n):
            er = hw_u[c] * cr[i, c]
            ei = hw_u[c] * ci[i, c]
            out[c, 3 * i] = er
            out[c, 3 * n + 3 * i] = ei
            out[c, 3 * i + 1] = er * u
            out[c, 3 * n + 3 * i + 1] = ei * u
            out[c, 3 * i + 2] = (er * u) * u
            out[c, 3 * n + 3 * i + 2] = (ei * u) * u
    return out


@njit(cache=True)
def sum_rows(g, kv, hw_v):
    """F, dF/dk and d2F/dk2 from the row sums ``g`` (h, 6 n) of :func:`sum_columns`.

    Returns (F (n,), G (n, 2), H (n, 2, 2)) complex128, the sums of
    :func:`spiralpos.locator.lattice.harmonic_sums` (float64 accumulation over the rows).
    """
    h = g.shape[0]
    n = kv.shape[0]
    f = np.zeros(n, np.complex128)
    s1 = np.zeros(n, np.complex128)  # ev @ g1
    s2 = np.zeros(n, np.complex128)  # (ev v) @ g0
    s3 = np.zeros(n, np.complex128)  # ev @ g2
    s4 = np.zeros(n, np.complex128)  # (ev v) @ g1
    s5 = np.zeros(n, np.complex128)  # (ev v v) @ g0
    cr = np.empty((n, h))
    ci = np.empty((n, h))
    for i in range(n):
        _phasors(kv[i], h, cr[i], ci[i])
    for r in range(h):
        v = (r + 0.5) - h / 2.0
        for i in range(n):
            ev = complex(hw_v[r] * cr[i, r], hw_v[r] * ci[i, r])
            g0 = complex(g[r, 3 * i], g[r, 3 * n + 3 * i])
            g1 = complex(g[r, 3 * i + 1], g[r, 3 * n + 3 * i + 1])
            g2 = complex(g[r, 3 * i + 2], g[r, 3 * n + 3 * i + 2])
            evv = ev * v
            f[i] += ev * g0
            s1[i] += ev * g1
            s2[i] += evv * g0
            s3[i] += ev * g2
            s4[i] += evv * g1
            s5[i] += evv * v * g0
    grad = np.empty((n, 2), np.complex128)
    hess = np.empty((n, 2, 2), np.complex128)
    for i in range(n):
        grad[i, 0] = -1j * s1[i]
        grad[i, 1] = -1j * s2[i]
        hess[i, 0, 0] = -s3[i]
        hess[i, 0, 1] = -s4[i]
        hess[i, 1, 0] = -s4[i]
        hess[i, 1, 1] = -s5[i]
    return f, grad, hess


@njit(cache=True)
def sampled_block_mean(image, r0, c0, n, step):
    """Mean of ``image[r0:r0 + n:step, c0:c0 + n:step]`` (float64 sum)."""
    s = 0.0
    cnt = 0
    for r in range(r0, min(r0 + n, image.shape[0]), step):
        for c in range(c0, min(c0 + n, image.shape[1]), step):
            s += image[r, c]
            cnt += 1
    return s / max(cnt, 1)
