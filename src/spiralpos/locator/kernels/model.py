"""Compiled passes of the image-model polish (numba, cached on disk).

The model of a camera pixel's value at pose (x, y, theta, s) is

    M = o + g F(X, Y),    F(X, Y) = sum_ij L[i, j] A(X/p - j) B(Y/p - i),

with (X, Y) the screen point the pixel's centre sees (design notes, section 2), L the
linear light of each LCD pixel, and A, B the blurred aperture profiles of one cell along
the screen's x and y (:mod:`spiralpos.locator.models.screen_response`), tabulated per neighbour cell ("tap") on
``NODES`` nodes per pitch with their derivatives; only the 2-3 cells per axis whose
profile reaches a point are taps.  One pass of
:func:`normal_equations` gives the Gauss-Newton normal equations of (x, y, theta, scale,
g, o) over every pixel not near the clip level; :func:`field_sampled` the model on a sparse grid for
the calibration.

``cache=True``: compiled once per machine, as :mod:`spiralpos.locator.kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["NODES", "normal_equations", "field_sampled", "rounding_bias", "rounding_bias_array"]

NODES = 1 << 10  # per pitch; linear interpolation error (1/1024)^2 / 8 |A''| ~ 4e-6 of the contrast here


# Screen coordinates walk along a row in fixed point: int64 in units of 2^-40 pitch (a
# pixel's coordinate is the row's start plus q steps, exact in integers; rounding the
# step to 2^-40 moves pixel q by q 2^-41 pitch, 1e-9 pitch = 0.1 pm at q = 2448).  The
# cell, the node and the fraction between nodes are then shifts and masks: no floor and
# float-int round trip per pixel and axis (a quarter of the pass's time in floating point).
_FRAC_BITS = 40
_NODE_BITS = 10  # NODES = 2^10
_NODE_SHIFT = _FRAC_BITS - _NODE_BITS
_NODE_MASK = (1 << _NODE_BITS) - 1
_FRAC_MASK = (1 << _NODE_SHIFT) - 1
_FRAC_SCALE = 1.0 / (1 << _NODE_SHIFT)
FIXED_ONE = float(1 << _FRAC_BITS)


@njit(cache=True, inline="always")
def to_fixed(t):
    """A coordinate in pitch units as the fixed-point int64 of the row walks."""
    return np.int64(round(t * FIXED_ONE))


@njit(cache=True, inline="always")
def _taps(pos, tab, out_v, out_d):
    """Cell index of tap 0 and the taps' values / derivatives at fixed-point ``pos``.

    ``pos`` is the screen coordinate minus the table's shift (pitch units, see
    :func:`~spiralpos.locator.models.screen_response.profile_tables`) as :func:`to_fixed` gives
    it.  ``tab[n, 2 m]`` and ``tab[n, 2 m + 1]`` are tap m's value and derivative at node n
    (node-major: one look-up reads one cache line).  The value is interpolated linearly;
    the derivative is that of the nearer node, which only sets the Gauss-Newton step, not
    the fit's solution.
    """
    n = (pos >> _NODE_SHIFT) & _NODE_MASK
    fr = (pos & _FRAC_MASK) * _FRAC_SCALE
    nd = n + ((pos >> (_NODE_SHIFT - 1)) & 1)  # the nearer node
    for m in range(out_v.shape[0]):
        v0 = tab[n, 2 * m]
        out_v[m] = v0 + fr * (tab[n + 1, 2 * m] - v0)
        out_d[m] = tab[nd, 2 * m + 1]
    return pos >> _FRAC_BITS


@njit(cache=True, inline="always")
def _field_sum(light, i0, j0, av, ad, bv, bd):
    """F and its derivatives in tx and ty: the neighbour cells' light times their taps."""
    f = 0.0
    fx = 0.0
    fy = 0.0
    for mb in range(bv.shape[0]):
        rv = 0.0
        rd = 0.0
        for ma in range(av.shape[0]):
            lv = light[i0 + mb, j0 + ma]
            rv += lv * av[ma]
            rd += lv * ad[ma]
        f += rv * bv[mb]
        fx += rd * bv[mb]
        fy += rv * bd[mb]
    return f, fx, fy


@njit(cache=True, inline="always")
def _taps2(pos, tab):
    """:func:`_taps` for a table of two taps, as scalars (registers, not memory)."""
    n = (pos >> _NODE_SHIFT) & _NODE_MASK
    fr = (pos & _FRAC_MASK) * _FRAC_SCALE
    nd = n + ((pos >> (_NODE_SHIFT - 1)) & 1)
    v0 = tab[n, 0] + fr * (tab[n + 1, 0] - tab[n, 0])
    v1 = tab[n, 2] + fr * (tab[n + 1, 2] - tab[n, 2])
    return pos >> _FRAC_BITS, v0, v1, tab[nd, 1], tab[nd, 3]


@njit(cache=True, inline="always")
def _sum2(light, i0, j0, a0, a1, da0, da1, b0, b1, db0, db1):
    """:func:`_field_sum` for two taps along each axis, in scalars."""
    l00 = light[i0, j0]
    l01 = light[i0, j0 + 1]
    l10 = light[i0 + 1, j0]
    l11 = light[i0 + 1, j0 + 1]
    r0 = l00 * a0 + l01 * a1
    r1 = l10 * a0 + l11 * a1
    return r0 * b0 + r1 * b1, (l00 * da0 + l01 * da1) * b0 + (l10 * da0 + l11 * da1) * b1, r0 * db0 + r1 * db1


@njit(cache=True)
def _field_any(light, border, pos_x, a_tab, pos_y, b_tab, av, ad, bv, bd):
    """(inside, F, dF/dtx, dF/dty) for tables of any number of taps (through the scratch
    arrays ``av, ad, bv, bd``); ``inside`` is False where the taps leave ``light``.

    Not inlined: the kernels inline the two-tap case of the default rig (2 x 2 cells, in
    scalars), and this general one beside it in their loops slowed that by ~20 %.
    """
    rows_l, cols_l = light.shape
    j0 = _taps(pos_x, a_tab, av, ad) + border
    i0 = _taps(pos_y, b_tab, bv, bd) + border
    if j0 < 0 or i0 < 0 or j0 + av.shape[0] > cols_l or i0 + bv.shape[0] > rows_l:
        return False, 0.0, 0.0, 0.0
    f, fx, fy = _field_sum(light, i0, j0, av, ad, bv, bd)
    return True, f, fx, fy


@njit(cache=True, inline="always")
def _vignetting(du, dv, inv_half_diag2, vig2, vig4):
    """The lens's relative irradiance 1 - vig2 rho^2 - vig4 rho^4 at offset (du, dv) px from
    the frame's centre, rho = ``|(du, dv)|`` / (half the frame's diagonal)."""
    rho2 = (du * du + dv * dv) * inv_half_diag2
    return 1.0 - rho2 * (vig2 + vig4 * rho2)


_TWO_PI2 = 2.0 * math.pi * math.pi
# sin and cos of 2 pi n / NODES: the rounding term's phase by table (linear interpolation,
# error (2 pi / NODES)^2 / 8 = 5e-6, times the term's 0.32 DN at most)
_SINCOS = np.stack(
    [np.sin(2.0 * np.pi * np.arange(NODES + 1) / NODES), np.cos(2.0 * np.pi * np.arange(NODES + 1) / NODES)], axis=1
)
_SINCOS.flags.writeable = False
# exp(-2 pi^2 sigma^2) on sigma^2 in [0, 1/2] (where the term is kept): error of the linear
# interpolation (1 / 2048)^2 / 8 (2 pi^2)^2 = 1.2e-5 of it
_DAMP = np.exp(-_TWO_PI2 * 0.5 * np.arange(NODES + 1) / NODES)
_DAMP.flags.writeable = False


@njit(cache=True, inline="always")
def rounding_bias(mu, sigma2):
    """E[round(mu + n)] - mu for Gaussian n of variance sigma2 (DN), and its slope in mu.

    The Fourier series of the rounding error, two terms: below sigma = 0.7 DN the mean of a
    quantised pixel differs from mu by up to 1/pi exp(-2 pi^2 sigma^2) DN (0.14 DN at
    0.2 DN of read noise: the dark lines of the default 8-bit sensor); above it by < 2e-5.
    """
    if sigma2 >= 0.5:
        return 0.0, 0.0
    if sigma2 < 0.0:
        sigma2 = 0.0
    fs = sigma2 * (2 * NODES)
    ns = int(fs)
    fs -= ns
    e1 = _DAMP[ns] + fs * (_DAMP[ns + 1] - _DAMP[ns])
    e4 = e1 * e1 * e1 * e1
    fr = (mu - math.floor(mu)) * NODES
    n = int(fr)
    if n > NODES - 1:
        n = NODES - 1
    fr -= n
    sn = _SINCOS[n, 0] + fr * (_SINCOS[n + 1, 0] - _SINCOS[n, 0])
    cs = _SINCOS[n, 1] + fr * (_SINCOS[n + 1, 1] - _SINCOS[n, 1])
    # sin 2a = 2 sin a cos a, cos 2a = cos^2 a - sin^2 a
    bias = -e1 * sn / math.pi + e4 * sn * cs / math.pi
    slope = -2.0 * e1 * cs + 2.0 * e4 * (cs * cs - sn * sn)
    return bias, slope


@njit(cache=True, inline="always")
def _bend(du, dv, inv_hd2, dist1, dist2, dist_cu, dist_cv, proj_a, proj_s, proj_pu, proj_pv, dist_p1, dist_p2):
    """What the pixel at offset (du, dv) sees minus (du, dv), px: the lens's radial and
    tangential field, then the view's projection
    (:func:`~spiralpos.locator.models.lens.view_displacement_px`)."""
    xu = du
    xv = dv
    if dist1 != 0.0 or dist2 != 0.0 or dist_p1 != 0.0 or dist_p2 != 0.0:
        uc = du - dist_cu
        vc = dv - dist_cv
        rho2 = (uc * uc + vc * vc) * inv_hd2
        fac = rho2 * (dist1 + dist2 * rho2)
        xu += uc * fac
        xv += vc * fac
        if dist_p1 != 0.0 or dist_p2 != 0.0:
            inv_r = math.sqrt(inv_hd2)
            xu += (2.0 * dist_p1 * uc * vc + dist_p2 * (3.0 * uc * uc + vc * vc)) * inv_r
            xv += (dist_p1 * (uc * uc + 3.0 * vc * vc) + 2.0 * dist_p2 * uc * vc) * inv_r
    if proj_a != 0.0 or proj_s != 0.0 or proj_pu != 0.0 or proj_pv != 0.0:
        q = 1.0 / (1.0 + proj_pu * xu + proj_pv * xv)
        yu = ((1.0 + proj_a) * xu + proj_s * xv) * q
        xv = (proj_s * xu + (1.0 - proj_a) * xv) * q
        xu = yu
    return xu - du, xv - dv


@njit(cache=True, fastmath=True)
def normal_equations(
    img,
    saturation,
    light,
    border,
    a_tab,
    a_shift,
    b_tab,
    b_shift,
    x0,
    y0,
    theta,
    k,
    g,
    o,
    noise_gain,
    noise_floor,
    jj_step,
    quantised,
    vig2=0.0,
    vig4=0.0,
    dist1=0.0,
    dist2=0.0,
    dist_cu=0.0,
    dist_cv=0.0,
    proj_a=0.0,
    proj_s=0.0,
    proj_pu=0.0,
    proj_pv=0.0,
    dist_p1=0.0,
    dist_p2=0.0,
):
    """The weighted normal equations of one Gauss-Newton pass over the frame's pixels.

    Parameters (pitch units: x0 = x / p, y0 = y / p, k = s / p)
    ----------
    img : 2-D uint8 / uint16 / float32 array, the frame's plane (H, W).
    saturation : pixels at or above it are left out (clipped values carry no model), and so
        are those whose model is within 4 sigma of it: leaving out only the clipped values
        would bias the kept ones low there (the decision rests on the model, not the data).
    light : (rows, cols) float64, the linear light with a zero border.
    border : int, the border's width (the row / column of ``light`` of LCD cell 0).
    a_tab, b_tab : (NODES + 1, 2 taps) float64 profile tables along x / y, and
    a_shift, b_shift : their shifts (:func:`~spiralpos.locator.models.screen_response.profile_tables`).
    g, o : the model's brightness and offset at this pass.
    noise_gain, noise_floor : the noise before the ADC, variance noise_gain g F + noise_floor
        (DN^2); the weights are one over it (plus 1/12 for the rounding of a quantised frame).
    jj_step : the normal matrix is summed over every ``jj_step``-th row and column only
        (times jj_step^2): it sets the step, not the solution, which is where the
        gradient over every pixel vanishes.
    quantised : the frame holds integers from an ADC: the model is the mean of the rounded
        value (:func:`rounding_bias`), which differs from o + g F where the noise is
        below ~0.7 DN (the dark lines of an 8-bit frame).
    vig2, vig4 : the lens's vignetting, F times 1 - vig2 rho^2 - vig4 rho^4 (rho: the
        distance from the frame's centre over half its diagonal); zero for none.
    dist1, dist2, dist_cu, dist_cv : the lens's radial distortion k1, k2 about its centre c =
        (dist_cu, dist_cv) px from the frame's (:mod:`spiralpos.locator.models.lens`): the pixel at offset d
        sees the screen point of d + (d - c)(k1 rho^2 + k2 rho^4), rho = ``|d - c|`` over half
        the diagonal; zero for none.
    proj_a, proj_s, proj_pu, proj_pv : the view's projection (a tilted camera, :mod:`spiralpos.locator.models.lens`):
        what the lens images at x is seen at ((I + N) x / (1 + p . x)), N = [[a, s], [s, -a]];
        zero for none.
    dist_p1, dist_p2 : the lens's tangential terms about the same centre
        (:func:`~spiralpos.locator.models.lens.displacement_px`); zero for none.

    Returns
    -------
    (JJ (6, 6), Jr (6,), chi2, n): sums of w J J^T, w J r, w r^2 and the pixel count, for
    r = I - o - g F (minus the rounding bias) and the columns J = d(model) / d(x0, y0, theta,
    k, g, o).
    Pixels whose taps fall outside ``light`` are left out.
    """
    h, w = img.shape
    vignetted = vig2 != 0.0 or vig4 != 0.0
    distorted = dist1 != 0.0 or dist2 != 0.0 or dist_p1 != 0.0 or dist_p2 != 0.0
    projected = proj_a != 0.0 or proj_s != 0.0 or proj_pu != 0.0 or proj_pv != 0.0
    bent = distorted or projected
    inv_hd2 = 4.0 / (h * h + w * w)
    c = math.cos(theta)
    s = math.sin(theta)
    na = a_tab.shape[1] // 2
    nb = b_tab.shape[1] // 2
    av = np.empty(na)
    ad = np.empty(na)
    bv = np.empty(nb)
    bd = np.empty(nb)
    # the 21 distinct entries of JJ and the 6 of Jr as scalars (registers, not memory)
    s00 = s01 = s02 = s03 = s04 = s05 = 0.0
    s11 = s12 = s13 = s14 = s15 = 0.0
    s22 = s23 = s24 = s25 = 0.0
    s33 = s34 = s35 = 0.0
    s44 = s45 = 0.0
    s55 = 0.0
    r0 = r1 = r2 = r3 = r4 = r5 = 0.0
    chi2 = 0.0
    n = 0
    rows_l, cols_l = light.shape
    two = na == 2 and nb == 2
    step_x = to_fixed(k * c)
    step_y = to_fixed(k * s)
    du0 = 0.5 - w / 2.0
    for r in range(h):
        dv = r + 0.5 - h / 2.0
        pos_x = to_fixed(x0 - a_shift + k * (c * du0 - s * dv))
        pos_y = to_fixed(y0 - b_shift + k * (s * du0 + c * dv))
        row_jj = (r % jj_step) == 0
        col_jj = 0  # a counter, not q % jj_step: an integer division per pixel costs
        for q in range(w):
            take_jj = row_jj and col_jj == 0
            col_jj += 1
            if col_jj == jj_step:
                col_jj = 0
            v = float(img[r, q])
            if v >= saturation:
                continue
            du = q + 0.5 - w / 2.0
            ex = c * du - s * dv
            ey = s * du + c * dv
            px = pos_x + q * step_x
            py = pos_y + q * step_y
            if bent:
                # the walk's straight row bent by the lens (what the pixel sees moves
                # radially by d (k1 rho^2 + k2 rho^4)) and the view's projection, added to
                # the walk in fixed point
                ddu, ddv = _bend(
                    du, dv, inv_hd2, dist1, dist2, dist_cu, dist_cv, proj_a, proj_s, proj_pu, proj_pv, dist_p1, dist_p2
                )
                bx = k * (c * ddu - s * ddv)
                by = k * (s * ddu + c * ddv)
                px += to_fixed(bx)
                py += to_fixed(by)
                ex += bx / k
                ey += by / k
            if two:
                j0, a0, a1, da0, da1 = _taps2(px, a_tab)
                i0, b0, b1, db0, db1 = _taps2(py, b_tab)
                j0 += border
                i0 += border
                if j0 < 0 or i0 < 0 or j0 + 2 > cols_l or i0 + 2 > rows_l:
                    continue
                f, fx, fy = _sum2(light, i0, j0, a0, a1, da0, da1, b0, b1, db0, db1)
            else:
                inside, f, fx, fy = _field_any(light, border, px, a_tab, py, b_tab, av, ad, bv, bd)
                if not inside:
                    continue
            if vignetted:
                vf = _vignetting(du, dv, inv_hd2, vig2, vig4)
                f *= vf
                fx *= vf
                fy *= vf
            gf = g * f
            var = noise_gain * gf + noise_floor  # before the ADC's rounding
            res = v - o - gf
            dm = 1.0  # d(model) / d(o + g F)
            if quantised:
                bias, slope = rounding_bias(o + gf, var)
                res -= bias
                dm += slope
                var += 1.0 / 12.0
            if var < 1e-3:
                var = 1e-3
            room = saturation - o - gf
            if room <= 0.0 or room * room < 16.0 * var:
                continue
            wt = 1.0 / var
            c0 = dm * g * fx
            c1 = dm * g * fy
            c2 = k * (ey * -c0 + ex * c1)
            c3 = ex * c0 + ey * c1
            c4 = dm * f
            c5 = dm
            wr = wt * res
            r0 += c0 * wr
            r1 += c1 * wr
            r2 += c2 * wr
            r3 += c3 * wr
            r4 += c4 * wr
            r5 += c5 * wr
            chi2 += res * wr
            n += 1
            if take_jj:
                w0 = wt * c0
                w1 = wt * c1
                w2 = wt * c2
                w3 = wt * c3
                w4 = wt * c4
                s00 += w0 * c0
                s01 += w0 * c1
                s02 += w0 * c2
                s03 += w0 * c3
                s04 += w0 * c4
                s05 += w0 * c5
                s11 += w1 * c1
                s12 += w1 * c2
                s13 += w1 * c3
                s14 += w1 * c4
                s15 += w1 * c5
                s22 += w2 * c2
                s23 += w2 * c3
                s24 += w2 * c4
                s25 += w2 * c5
                s33 += w3 * c3
                s34 += w3 * c4
                s35 += w3 * c5
                s44 += w4 * c4
                s45 += w4 * c5
                s55 += wt * c5 * c5
    m = float(jj_step * jj_step)
    jj = np.empty((6, 6))
    vals = (s00, s01, s02, s03, s04, s05, s11, s12, s13, s14, s15, s22, s23, s24, s25, s33, s34, s35, s44, s45, s55)
    idx = 0
    for a in range(6):
        for b in range(a, 6):
            jj[a, b] = vals[idx] * m
            jj[b, a] = vals[idx] * m
            idx += 1
    jr = np.array([r0, r1, r2, r3, r4, r5])
    return jj, jr, chi2, n


@njit(cache=True)
def field_sampled(
    h,
    w,
    step,
    light,
    border,
    a_tab,
    a_shift,
    b_tab,
    b_shift,
    x0,
    y0,
    theta,
    k,
    vig2=0.0,
    vig4=0.0,
    dist1=0.0,
    dist2=0.0,
    dist_cu=0.0,
    dist_cv=0.0,
    proj_a=0.0,
    proj_s=0.0,
    proj_pu=0.0,
    proj_pv=0.0,
    dist_p1=0.0,
    dist_p2=0.0,
):
    """F at the centres of every ``step``-th row and column of an (h, w) frame (starting at
    row and column ``step // 2``), float64 (ceil((h - step // 2) / step), ...), times the
    vignetting, through the lens's distortion and the view's projection (see
    :func:`normal_equations`)."""
    c = math.cos(theta)
    s = math.sin(theta)
    na = a_tab.shape[1] // 2
    nb = b_tab.shape[1] // 2
    av = np.empty(na)
    ad = np.empty(na)
    bv = np.empty(nb)
    bd = np.empty(nb)
    r0 = step // 2
    out = np.zeros(((h - r0 + step - 1) // step, (w - r0 + step - 1) // step))
    rows_l, cols_l = light.shape
    two = na == 2 and nb == 2
    step_x = to_fixed(k * c * step)
    step_y = to_fixed(k * s * step)
    du0 = r0 + 0.5 - w / 2.0
    bent = (
        dist1 != 0.0
        or dist2 != 0.0
        or proj_a != 0.0
        or proj_s != 0.0
        or proj_pu != 0.0
        or proj_pv != 0.0
        or dist_p1 != 0.0
        or dist_p2 != 0.0
    )
    inv_hd2 = 4.0 / (h * h + w * w)
    for ri in range(out.shape[0]):
        dv = r0 + ri * step + 0.5 - h / 2.0
        pos_x = to_fixed(x0 - a_shift + k * (c * du0 - s * dv))
        pos_y = to_fixed(y0 - b_shift + k * (s * du0 + c * dv))
        for qi in range(out.shape[1]):
            px = pos_x + qi * step_x
            py = pos_y + qi * step_y
            if bent:
                ddu, ddv = _bend(
                    du0 + qi * step,
                    dv,
                    inv_hd2,
                    dist1,
                    dist2,
                    dist_cu,
                    dist_cv,
                    proj_a,
                    proj_s,
                    proj_pu,
                    proj_pv,
                    dist_p1,
                    dist_p2,
                )
                px += to_fixed(k * (c * ddu - s * ddv))
                py += to_fixed(k * (s * ddu + c * ddv))
            if two:
                j0, a0, a1, da0, da1 = _taps2(px, a_tab)
                i0, b0, b1, db0, db1 = _taps2(py, b_tab)
                j0 += border
                i0 += border
                if j0 >= 0 and i0 >= 0 and j0 + 2 <= cols_l and i0 + 2 <= rows_l:
                    out[ri, qi] = _sum2(light, i0, j0, a0, a1, da0, da1, b0, b1, db0, db1)[0]
            else:
                inside, f, fx, fy = _field_any(light, border, px, a_tab, py, b_tab, av, ad, bv, bd)
                if inside:
                    out[ri, qi] = f
    if vig2 != 0.0 or vig4 != 0.0:
        for ri in range(out.shape[0]):
            dv = r0 + ri * step + 0.5 - h / 2.0
            for qi in range(out.shape[1]):
                out[ri, qi] *= _vignetting(du0 + qi * step, dv, inv_hd2, vig2, vig4)
    return out


@njit(cache=True)
def rounding_bias_array(mu, sigma2):
    """:func:`rounding_bias` (the bias only) over arrays of the same shape."""
    out = np.empty(mu.shape)
    fm = mu.ravel()
    fs = sigma2.ravel()
    fo = out.ravel()
    for i in range(fm.size):
        fo[i] = rounding_bias(fm[i], fs[i])[0]
    return out
