"""The polish: the pose by a weighted least-squares fit of the image model to every pixel.

Given a fix good to well under a sub-pixel stripe (the lattice fix: nanometres), the
model of :mod:`spiralpos.locator.models.screen_response` is fitted to the frame's own plane by Gauss-Newton in
(x, y, theta, scale) with the brightness g and the offset o, one pass of
:func:`~spiralpos.locator.kernels.model.normal_equations` per step: its gradient is summed
over every pixel not within 4 sigma of the clip level, so the solution is where the
gradient over all of them vanishes.  With the noise model's weights this is the maximum-likelihood
estimate of the Gaussian-noise approximation, whose covariance is the Cramer-Rao bound
of the same model: what the lattice estimator's subset of harmonics and lit pixels could
not reach (docs/locator.md).

One pass is enough when its step is small: the model's curvature over a 10 nm step
leaves below 0.02 nm.  A larger step (a lattice fix with an uncalibrated offset is up to
~10 um off) is followed by more passes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from ..geometry import wrap_angle_rad
from ..pose import Pose
from .kernels.model import normal_equations
from .models.lens import check_coefficients
from .models.screen_response import LENS_FORMS, LIGHT_BORDER_PX, ScreenResponse, lens_tuple, linear_light

__all__ = ["PolishResult", "polish", "ACCEPT_STEP_MM", "MAX_CHI2_REDUCED"]

ACCEPT_STEP_MM = 1e-5  # a pass whose step moves no pixel by more than 10 nm ends the fit
MAX_CHI2_REDUCED = 3.0  # above it the model does not describe the frame: no polish
MIN_PIXELS = 10_000
JJ_STEP = 2  # the normal matrix from every 2nd row and column (it sets the step only)


@dataclass(frozen=True)
class PolishResult:
    """The outcome of :func:`polish` (never raised: ``success`` False with the reason).

    Attributes
    ----------
    success : bool
    message : str
    pose : Pose or None
    covariance : ndarray (4, 4)
        Of (x_mm, y_mm, theta_rad, scale_mm_per_px), scaled by the reduced chi2 when
        it is above 1 (a model slightly short of the frame is not claimed as exact).
    brightness_dn, offset_dn : float
        The fitted g and o.
    chi2_reduced : float
        Weighted residual per pixel at the last pass (1 for a perfect model).
    pixels : int
    passes : int
    last_step_mm : float
        The largest move of a frame corner in the last pass, mm.
    """

    success: bool
    message: str
    pose: Pose | None = None
    covariance: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan), repr=False)
    brightness_dn: float = math.nan
    offset_dn: float = math.nan
    chi2_reduced: float = math.nan
    pixels: int = 0
    passes: int = 0
    last_step_mm: float = math.nan


def polish(
    plane: np.ndarray,
    pattern,
    response: ScreenResponse,
    start: Pose,
    *,
    max_passes: int = 5,
    distortion=(0.0, 0.0),
    tangential_sigma=(0.0, 0.0),
) -> PolishResult:
    """Fit the image model to ``plane`` starting at ``start``.

    Parameters
    ----------
    plane : (H, W) uint8 / uint16 / float32
        The mono plane of the frame (origin at the top-left pixel's corner, design notes).
    pattern : Pattern
    response : ScreenResponse
        The calibrated model of this screen and camera.
    start : Pose
        A pose good to a fraction of a stripe (the lattice fix).
    max_passes : int
        Keyword only.
    distortion : (float, float), (float, float, float, float), 8 or 10 floats
        The lens's radial distortion (k1, k2[, centre u, v px]), the view's projection
        (a, s, p_u, p_v) and the lens's tangential terms (p1, p2)
        (:mod:`spiralpos.locator.models.lens`; keyword only, default none).
    tangential_sigma : (float, float)
        Standard errors of the lens's tangential terms (p1, p2) (keyword only): the
        covariance takes them through the fix's own sensitivity to each, measured by one
        more pass at the solution with the term moved by its sigma.  Unlike the radial
        field (odd about the centre) they move the mean of what the view sees.

    Returns
    -------
    PolishResult
    """
    plane = np.asarray(plane)
    if plane.ndim != 2 or not (np.issubdtype(plane.dtype, np.integer) or plane.dtype in (np.float32, np.float64)):
        raise ConfigError("plane", f"{plane.shape} {plane.dtype}", "a 2-D integer or float32/float64 array")
    if not isinstance(response, ScreenResponse):
        raise ConfigError("response", type(response).__name__, "a ScreenResponse")
    if (
        not isinstance(start, Pose)
        or not all(math.isfinite(v) for v in (start.x_mm, start.y_mm, start.theta_rad, start.scale_mm_per_px))
        or start.scale_mm_per_px <= 0
    ):
        raise ConfigError("start", start, "a Pose with finite values and a positive scale")
    if not isinstance(max_passes, int) or not 1 <= max_passes <= 50:
        raise ConfigError("max_passes", max_passes, "an integer in 1 .. 50")
    try:
        lens = lens_tuple(distortion)
    except (TypeError, ValueError):
        raise ConfigError("distortion", distortion, LENS_FORMS) from None
    check_coefficients(*lens[:2], name="distortion")
    if not all(math.isfinite(c) for c in lens[2:4]):
        raise ConfigError("distortion", distortion, "a finite centre")
    if not (
        all(math.isfinite(c) and abs(c) <= 0.05 for c in lens[4:6])
        and all(math.isfinite(c) and abs(c) <= 1e-3 for c in lens[6:8])
    ):
        raise ConfigError("distortion", distortion, "a projection with |a|, |s| <= 0.05 and |p| <= 1e-3 per px")
    if not all(math.isfinite(c) and abs(c) <= 0.05 for c in lens[8:]):
        raise ConfigError("distortion", distortion, "tangential terms with |p1|, |p2| <= 0.05")
    p = float(pattern.screen.pitch_mm)
    h, w = plane.shape
    half_diag_px = 0.5 * math.hypot(h, w)
    light = linear_light(pattern.framebuffer, response.black_level, response.gamma)
    g, o = response.brightness_dn, response.offset_dn
    x, y, th, s = start.x_mm, start.y_mm, start.theta_rad, start.scale_mm_per_px
    step_mm = math.inf
    # an ADC's integers: the model is the mean of the rounded value (dark pixels of a
    # low-noise 8-bit frame are biased by up to 0.14 DN otherwise)
    quantised = bool(np.issubdtype(plane.dtype, np.integer))
    for n_pass in range(1, max_passes + 1):
        (sa, at), (sb, bt) = response.profiles(s, p)
        jj, jr, chi2_sum, n = normal_equations(
            plane,
            response.saturation_dn,
            light,
            LIGHT_BORDER_PX,
            at,
            sa,
            bt,
            sb,
            x / p,
            y / p,
            th,
            s / p,
            g,
            o,
            response.noise_gain_dn,
            response.noise_floor_dn2,
            JJ_STEP,
            quantised,
            response.vignetting_rho2,
            response.vignetting_rho4,
            *lens,
        )
        if n < MIN_PIXELS:
            return PolishResult(False, f"only {n} unsaturated pixels see the screen model", passes=n_pass)
        d = np.sqrt(np.diag(jj))
        if not np.all(np.isfinite(d)) or np.any(d <= 0):
            return PolishResult(False, "the view does not determine the pose (a flat or dark frame)", passes=n_pass)
        try:
            inv = np.linalg.inv(jj / np.outer(d, d)) / np.outer(d, d)
        except np.linalg.LinAlgError:
            return PolishResult(False, "singular normal equations", passes=n_pass)
        dp = inv @ jr  # x, y, k in pitch units, theta in rad, then g and o in DN
        chi2 = float(chi2_sum) / max(n - 6, 1)
        g_new = g + float(dp[4])
        if not (math.isfinite(g_new) and g_new > 0):
            return PolishResult(False, f"fitted brightness {g_new:.3g} DN is not positive", passes=n_pass)
        x += dp[0] * p
        y += dp[1] * p
        th += dp[2]
        s += dp[3] * p
        step_mm = max(abs(dp[0]), abs(dp[1]), half_diag_px * abs(dp[3])) * p + half_diag_px * s * abs(dp[2])
        # the pose columns carry the brightness of this pass: a step taken with a brightness
        # 1 % off is 1 % off itself, so such a pass is followed by another
        bright_ok = abs(dp[4]) <= 0.01 * g_new
        g, o = g_new, o + float(dp[5])
        if not (math.isfinite(step_mm) and s > 0):
            return PolishResult(False, "the fit diverged", passes=n_pass)
        if step_mm <= ACCEPT_STEP_MM and bright_ok:
            break
    else:
        return PolishResult(
            False,
            f"not converged in {max_passes} passes (last step {1e6 * step_mm:.1f} nm)",
            passes=max_passes,
            chi2_reduced=chi2,
            last_step_mm=step_mm,
        )
    if chi2 > MAX_CHI2_REDUCED:
        return PolishResult(
            False,
            f"the screen model does not describe this frame (reduced chi2 {chi2:.2f})",
            chi2_reduced=chi2,
            pixels=n,
            passes=n_pass,
            last_step_mm=step_mm,
        )
    units = np.array([p, p, 1.0, p])
    cov = inv[:4, :4] * np.outer(units, units) * max(chi2, 1.0)
    sig_t = tuple(float(v) for v in tangential_sigma)
    if any(v > 0.0 for v in sig_t):
        # the pose's step from the solution with a tangential term moved by its sigma (less the
        # step with it as it is, ~0): that term's share of the position error
        def step(lens_now):
            (sa, at), (sb, bt) = response.profiles(s, p)
            jj_, jr_, _, _ = normal_equations(
                plane,
                response.saturation_dn,
                light,
                LIGHT_BORDER_PX,
                at,
                sa,
                bt,
                sb,
                x / p,
                y / p,
                th,
                s / p,
                g,
                o,
                response.noise_gain_dn,
                response.noise_floor_dn2,
                JJ_STEP,
                quantised,
                response.vignetting_rho2,
                response.vignetting_rho4,
                *lens_now,
            )
            d_ = np.sqrt(np.diag(jj_))
            return (np.linalg.inv(jj_ / np.outer(d_, d_)) / np.outer(d_, d_) @ jr_)[:4] * units

        base = step(lens)
        for i, sig in zip((8, 9), sig_t):
            if sig > 0.0:
                moved = list(lens)
                moved[i] += sig
                dv = step(tuple(moved)) - base
                cov = cov + np.outer(dv, dv)
    return PolishResult(
        True,
        f"{n_pass} pass(es), reduced chi2 {chi2:.3f}",
        Pose(x, y, float(wrap_angle_rad(th)), s),
        cov,
        g,
        o,
        chi2,
        n,
        n_pass,
        step_mm,
    )
