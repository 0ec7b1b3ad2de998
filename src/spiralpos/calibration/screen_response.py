"""The screen response calibrated from frames at known poses: the image model the polish fits.

The model itself (a stripe LCD seen through a lens, the sensor's offset, gain and noise)
is :class:`spiralpos.locator.models.screen_response.ScreenResponse`; this module fits its
parameters (stripe openings, blur, gamma, vignetting, noise) to every pixel of the
calibration's frames (:func:`calibrate_screen_response`) and reports how well
(:class:`ResponseCalibration`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError, SpiralposError
from ..locator.kernels.model import rounding_bias_array
from ..locator.models.screen_response import (
    PARAMETER_NAMES,
    VIGNETTING_NAMES,
    ScreenResponse,
    lens_tuple,
    linear_light,
    model_field,
    pack_parameters,
    unpack_parameters,
)
from ..locator.polish import polish

__all__ = ["ResponseCalibration", "calibrate_screen_response"]


@dataclass(frozen=True)
class ResponseCalibration:
    """The result of :func:`calibrate_screen_response`.

    Attributes
    ----------
    success : bool
    message : str
    response : ScreenResponse
    chi2_reduced : float
        Weighted residual per sampled pixel at the solution (1 for a perfect model).
    frame_chi2_reduced : tuple of float
        The same per frame.
    sigma : dict
        Standard error of each fitted parameter (from the Jacobian at the solution).
    pixels : int
        Sampled pixels used.
    distortion : (float, float)
        The lens's (k1, k2) the model was seen through: fitted with ``fit_distortion``,
        else the one given.
    distortion_covariance : ndarray (2, 2)
        Of the fitted (k1, k2) (NaN when not fitted).
    distortion_centre_px : (float, float)
        The distortion's centre the model was seen through (the one given).
    tangential : (float, float)
        The lens's tangential terms (p1, p2) the model was seen through: fitted with
        ``fit_distortion`` where ``distortion`` has them, else the ones given.
    tangential_covariance : ndarray (2, 2)
        Of the fitted (p1, p2) (NaN when not fitted).
    """

    success: bool
    message: str
    response: ScreenResponse
    chi2_reduced: float
    frame_chi2_reduced: tuple
    sigma: dict = field(default_factory=dict)
    pixels: int = 0
    distortion: tuple = (0.0, 0.0)
    distortion_covariance: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan), repr=False)
    distortion_centre_px: tuple = (0.0, 0.0)
    tangential: tuple = (0.0, 0.0)
    tangential_covariance: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan), repr=False)


# function evaluations: the unweighted fit from the default start (the paper rig converges
# in ~30; a 12-bit camera with a 1.8 px blur needed more than 60), then each reweighted one
_MAX_NFEV = (300, 150)


def _line_fit(x, y, wv):
    """(g, o) of the (weighted) least-squares line y = g x + o."""
    wv = np.ones_like(x) if wv is None else wv
    a = np.array([[np.sum(wv * x * x), np.sum(wv * x)], [np.sum(wv * x), np.sum(wv)]])
    b = np.array([np.sum(wv * x * y), np.sum(wv * y)])
    g, o = np.linalg.solve(a, b)
    return float(g), float(o)


def calibrate_screen_response(
    frames,
    poses,
    pattern,
    *,
    start: ScreenResponse | None = None,
    step: int = 3,
    saturation_dn: float | None = None,
    vignetting: bool = True,
    distortion=(0.0, 0.0),
    fit_distortion: bool = False,
) -> ResponseCalibration:
    """Fit the screen response to mono frames at known poses.

    Parameters
    ----------
    frames : sequence of 2-D uint8 / uint16 arrays
        Mono frames of views on the screen (the lattice resolved); float32 / float64 for
        noise-free model frames (no rounding, no clipping).
    poses : sequence of Pose
        Their true poses (a reference measurement, or the twin's truth).
    pattern : Pattern
        What the screen shows (its framebuffer).
    start : ScreenResponse, optional
        First guess; default an RGB stripe panel with equal stripes, 75 % x fill, 80 % y
        fill, gamma from the pattern's screen.
    step : int
        Every ``step``-th row and column of each frame is used (keyword only).
    saturation_dn : float, optional
        The clip level; default the smallest 2^k - 1 (k = 8, 10, 12, 14, 16) at or above
        every value in the frames.
    vignetting : bool
        Also fit the lens's vignetting (two coefficients, see :class:`ScreenResponse`;
        keyword only, default True); with False the start's are kept (zero by default).
        Left out, a lens that loses 10 % of its light in the corners is not seen in the
        calibration's chi2 (0.69 on twin frames: the noise model takes the misfit) but in
        every fix: sigmas twice the bound (1.2 / 0.8 nm against 0.6 / 0.4 nm fitted).
    distortion : (float, float), (float, float, float, float), 8 or 10 floats
        The lens's radial distortion (k1, k2[, centre u, v px[, the view's projection a, s,
        p_u, p_v[, the lens's tangential p1, p2]]]), known (keyword only; from
        :func:`~spiralpos.calibration.lens.calibrate_distortion`): the model is seen
        through it.
    fit_distortion : bool
        Also fit (k1, k2), and (p1, p2) where ``distortion`` has them, starting from
        ``distortion`` (keyword only; its centre is kept): the model the polish uses is then
        consistent with the lens it is seen through.  On 8 twin frames through five lenses
        both this and the lattice's tiles found k1 and k2 to 1-3e-6 (``benchmarks/lens.py``);
        the tiles' p1, p2 are good to ~4e-7, which through the polish's absolute model (no
        offsets calibrated after it) is ~3 nm: the pixels pin them further.

    Returns
    -------
    ResponseCalibration
        Never raises on a poor fit: ``success`` False with the reason.
    """
    from dataclasses import replace

    from scipy.optimize import least_squares

    if len(frames) != len(poses) or len(frames) < 2:
        raise SpiralposError("calibrate_screen_response: need two or more frames, one pose each")
    planes = [np.asarray(f) for f in frames]
    for f in planes:
        if f.ndim != 2 or f.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
            raise SpiralposError(
                "calibrate_screen_response: frames must be 2-D mono planes (uint8 / uint16, or "
                "float for noise-free model frames)"
            )
    quantised = bool(np.issubdtype(planes[0].dtype, np.integer))
    if not isinstance(step, int) or not 1 <= step <= 32:
        raise ConfigError("step", step, "an integer in 1 .. 32")
    if saturation_dn is None:
        # an ADC's full scale, 2^k - 1, the smallest at or above every value seen (a 12-bit
        # camera delivers uint16 frames that clip at 4095, not 65535)
        top = max(int(f.max()) for f in planes) if quantised else 0
        saturation_dn = float(next(2**k - 1 for k in (8, 10, 12, 14, 16) if 2**k - 1 >= top)) if quantised else 1e9
    sat = float(saturation_dn)
    r0 = start or ScreenResponse(gamma=float(pattern.screen.gamma), saturation_dn=sat)
    p = float(pattern.screen.pitch_mm)
    samples = [f[step // 2 :: step, step // 2 :: step].astype(np.float64) for f in planes]
    use = [s < sat for s in samples]
    # the noise before the ADC: variance noise[0] * signal + noise[1]; flat until measured.
    # For a quantised frame the floor (the read noise) also sets how far the mean of a
    # rounded dark pixel is from its value, and it is fitted with the shape in round 2.
    noise = [0.0, 1.0]
    lo = np.array([0.0, 0.01, 0.0, 0.01, 0.01, 0.0, 0.0, 0.01, 0.05, 0.0, 0.2] + ([-0.5, -1.0] if vignetting else []))
    hi = np.array(
        [1.0, 1 / 3, 10.0, 1 / 3, 1 / 3, 10.0, 1.0, 1.0, 20.0, 0.5, 8.0] + ([0.95, 1.0] if vignetting else [])
    )
    n_shape = len(lo)  # the response's own parameters; then (k1, k2) if fitted
    dist0 = lens_tuple(distortion)
    fit_tan = fit_distortion and any(c != 0.0 for c in dist0[8:])
    if fit_distortion:
        lo = np.append(lo, [-0.5, -0.5] + ([-0.05, -0.05] if fit_tan else []))
        hi = np.append(hi, [0.5, 0.5] + ([0.05, 0.05] if fit_tan else []))
    rounding = [False]
    weights = [None] * len(samples)  # per frame, fixed within a round (see below)

    def lens(v):
        # the centre stays the given one: fitted here too, it came out no better than the
        # lattice's tiles place it (0.2-0.3 px: the openings' position takes most of its
        # effect) and the polished fixes were worse (twin, k1 = 1e-3)
        if not fit_distortion:
            return dist0
        tan = (float(v[n_shape + 2]), float(v[n_shape + 3])) if fit_tan else dist0[8:]
        return (float(v[n_shape]), float(v[n_shape + 1])) + dist0[2:8] + tan

    def per_frame(v):
        resp = unpack_parameters(v[:n_shape], r0)
        floor = float(v[len(lo)]) if rounding[0] else noise[1]
        dist = lens(v)
        out, go = [], []
        for fi, (s, u, pose) in enumerate(zip(samples, use, poses)):
            light = linear_light(pattern.framebuffer, resp.black_level, resp.gamma)
            f = model_field(resp, light, p, planes[0].shape, pose, step, dist)
            y, x = s[u], f[u]
            # g, o by linear least squares (variable projection: they are per frame)
            g, o = _line_fit(x, y, weights[fi])
            if rounding[0]:
                # the mean of a rounded value is not the value (kernels_model.rounding_bias):
                # taken off the data, at this frame's g and o, with the fitted read-noise floor
                y = y - rounding_bias_array(g * x + o, noise[0] * np.maximum(g * x, 0.0) + floor)
                g, o = _line_fit(x, y, weights[fi])
            wv = 1.0 if weights[fi] is None else weights[fi]
            out.append((y - g * x - o) * np.sqrt(wv))
            go.append((g, o, x, y))
        return out, go

    def reweight(v):
        """Weights from the model at v, then held fixed: weights that moved with the
        parameters inside the fit would bias it (the cost could fall by shrinking them)."""
        _, go = per_frame(v)
        for fi, (g, o, x, _y) in enumerate(go):
            var = np.maximum(noise[0] * np.maximum(g * x, 0.0) + noise[1] + (1.0 / 12.0 if quantised else 0.0), 1e-3)
            wv = 1.0 / var
            # near the clip level the kept values are biased low: out by the model, as in the polish
            wv[sat - o - g * x < 4.0 * np.sqrt(var)] = 0.0
            weights[fi] = wv

    def residual(v):
        return np.concatenate(per_frame(v)[0])

    v0 = np.clip(
        np.append(
            pack_parameters(r0, vignetting), (dist0[:2] + (dist0[8:] if fit_tan else ())) if fit_distortion else []
        ),
        lo,
        hi,
    )
    try:
        sol = least_squares(residual, v0, bounds=(lo, hi), x_scale="jac", diff_step=1e-6, max_nfev=_MAX_NFEV[0])
        # the noise from this unweighted fit's residuals
        _, go = per_frame(sol.x)
        sig_all = np.concatenate([g * x for g, o, x, y in go])
        r2 = np.concatenate([(y - g * x - o) ** 2 for g, o, x, y in go])
        a = np.vstack([sig_all, np.ones_like(sig_all)]).T
        coef = np.linalg.lstsq(a, r2, rcond=None)[0]
        floor = max(float(coef[1]) - (1.0 / 12.0 if quantised else 0.0), 1e-3)
        noise[:] = [max(float(coef[0]), 0.0), floor]
        v, lo2, hi2 = sol.x, lo, hi
        if quantised:
            rounding[0] = True
            v = np.append(sol.x, floor)
            lo2, hi2 = np.append(lo, 1e-3), np.append(hi, 100.0)
        # then weighted fits, the weights from the previous fit's model (twice: converged)
        for _ in range(2):
            reweight(v)
            sol = least_squares(residual, v, bounds=(lo2, hi2), x_scale="jac", diff_step=1e-6, max_nfev=_MAX_NFEV[1])
            v = sol.x
            if quantised:
                noise[1] = float(v[-1])
    except (np.linalg.LinAlgError, ValueError) as exc:
        return ResponseCalibration(
            False, f"the fit failed: {exc}", r0, math.nan, (), distortion=dist0[:2], tangential=dist0[8:]
        )
    res, go = per_frame(sol.x)
    n = sum(len(r) for r in res)
    chi2 = float(sum(np.sum(r * r) for r in res)) / max(n - len(sol.x) - 2 * len(res), 1)
    frame_chi2 = tuple(float(np.mean(r * r)) for r in res)
    try:
        jac = sol.jac
        cov = np.linalg.pinv(jac.T @ jac) * chi2
        names = (
            PARAMETER_NAMES
            + (VIGNETTING_NAMES if vignetting else ())
            + (("k1", "k2") if fit_distortion else ())
            + (("p1", "p2") if fit_tan else ())
            + (("noise_floor_dn2",) if quantised else ())
        )
        sig = {k: float(math.sqrt(max(cov[i, i], 0.0))) for i, k in enumerate(names)}
        cov_k = cov[n_shape : n_shape + 2, n_shape : n_shape + 2].copy() if fit_distortion else np.full((2, 2), np.nan)
        cov_t = cov[n_shape + 2 : n_shape + 4, n_shape + 2 : n_shape + 4].copy() if fit_tan else np.full((2, 2), np.nan)
    except (np.linalg.LinAlgError, ValueError):
        sig = {}
        cov_k = cov_t = np.full((2, 2), np.nan)
    lens_fit = lens(sol.x)
    dist = lens_fit[:2]
    centre = lens_fit[2:4]
    tan_fit = lens_fit[8:]
    resp = replace(
        unpack_parameters(sol.x[:n_shape], r0),
        noise_gain_dn=noise[0],
        noise_floor_dn2=noise[1],
        brightness_dn=float(np.median([g for g, *_ in go])),
        offset_dn=float(np.median([o for _, o, *_ in go])),
        saturation_dn=sat,
    )
    if not sol.success:
        return ResponseCalibration(
            False,
            f"the fit did not converge ({sol.message}; reduced chi2 {chi2:.2f})",
            resp,
            chi2,
            frame_chi2,
            sig,
            n,
            dist,
            cov_k,
            centre,
            tan_fit,
            cov_t,
        )
    if chi2 >= 4.0:
        return ResponseCalibration(
            False,
            f"the model does not describe these frames (reduced chi2 {chi2:.2f})",
            resp,
            chi2,
            frame_chi2,
            sig,
            n,
            dist,
            cov_k,
            centre,
            tan_fit,
            cov_t,
        )
    # The absolute reference, from every pixel: the sparse grid pins the openings' common
    # position to about 1 nm (the Cramer-Rao bound of a 16th of each frame); a polish of
    # each whole frame at its known pose measures what is left, and the openings move by it.
    resp, shift, shift_sig = _centre_on_full_frames(resp, planes, poses, pattern, lens_fit)
    if resp is None:
        return ResponseCalibration(False, shift, r0, chi2, frame_chi2, sig, n, dist, cov_k, centre, tan_fit, cov_t)
    sig["x shift mm"], sig["y shift mm"] = shift_sig
    return ResponseCalibration(
        True,
        f"fitted to {n} pixels of {len(res)} frames, reduced chi2 {chi2:.3f}; "
        f"openings moved by ({1e6 * shift[0]:.2f}, {1e6 * shift[1]:.2f}) nm "
        f"+- ({1e6 * shift_sig[0]:.2f}, {1e6 * shift_sig[1]:.2f}) nm on whole frames",
        resp,
        chi2,
        frame_chi2,
        sig,
        n,
        dist,
        cov_k,
        centre,
        tan_fit,
        cov_t,
    )


def _centre_on_full_frames(resp: ScreenResponse, planes, poses, pattern, distortion=(0.0, 0.0, 0.0, 0.0)):
    """Move the openings by the mean of (true - polished) position over whole frames.

    Returns (response, (dx, dy) mm, (sigma_x, sigma_y) mm), or (None, message, None).
    """
    from dataclasses import replace

    p = float(pattern.screen.pitch_mm)
    d = []
    for plane, pose in zip(planes, poses):
        res = polish(plane, pattern, resp, pose, distortion=distortion)
        if res.success:
            d.append((pose.x_mm - res.pose.x_mm, pose.y_mm - res.pose.y_mm))
    if len(d) < 2:
        return None, "the polish failed on the calibration frames", None
    d = np.array(d)
    shift = d.mean(axis=0)
    sig = d.std(axis=0, ddof=1) / math.sqrt(len(d))
    # a model whose openings sit at +delta (pitch units) reads every position +delta p
    stripes = tuple((c + shift[0] / p, w, a) for c, w, a in resp.stripes_pitch)
    y_opening = (resp.y_opening_pitch[0] + shift[1] / p, resp.y_opening_pitch[1])
    return replace(resp, stripes_pitch=stripes, y_opening_pitch=y_opening), tuple(shift), tuple(sig)
