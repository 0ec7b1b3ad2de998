"""``locate(frame, pattern, camera=None, prior=None) -> Fix``: the whole pipeline."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError, FrameError
from ..geometry import wrap_angle_rad
from ..pattern import Pattern, load_pattern
from ..pose import Pose
from .camera import CameraInfo, load_camera
from .distortion import (centre_variance_mm2, correct_lattice, lattice_bend, lens_scale_variance,
                         projection_variance_mm2, tangential_variance_mm2)
from .fix import Diagnostics, Fix, no_fix
from .frontend import edge_points, saturated_fraction, select_plane
from .fusion import fuse, lattice_candidates
from .integrity import (check_agreement, check_coarse, check_coarse_precision, check_depth_loss, check_keystone,
                        check_lattice_bend, check_lattice_consistency, check_mask, check_quarter_turn_copies,
                        check_readout_motion, check_saturation, check_square, check_symmetry, mask_agreement)
from .lattice import coarse_lattice, measure_lattice
from .phase_curvature import unexplained_keystone_variance_mm2
from .spiral_fit import fit_spiral

__all__ = ["locate", "METHODS", "check_frame", "front_end_decimation", "line_width_px"]

METHODS = ("production", "spiral-only", "paper1", "paper2", "paper3")
MIN_SIDE_PX = 64
MAX_PIXELS = 50_000_000


def check_frame(frame) -> np.ndarray:
    """Validate a camera frame; raise :class:`FrameError` with one clear line if unusable."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"frame is a {type(frame).__name__}, not a numpy image array")
    if frame.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"frame dtype is {frame.dtype}: must be uint8 or uint16")
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[:, :, 0]
    if not (frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] == 3)):
        raise FrameError(f"frame shape is {frame.shape}: must be (H, W) or (H, W, 3) BGR")
    h, w = frame.shape[:2]
    if min(h, w) < MIN_SIDE_PX:
        raise FrameError(f"frame is {w} x {h} px: at least {MIN_SIDE_PX} x {MIN_SIDE_PX} needed")
    if h * w > MAX_PIXELS:
        raise FrameError(f"frame is {w} x {h} px: more than {MAX_PIXELS} pixels")
    return frame


def upsample_weight(small: np.ndarray, shape_hw, decimation: int, out: np.ndarray | None = None) -> np.ndarray:
    """The decimated lit weight back on the full frame, block-aligned (see frontend).

    ``out`` (float32, ``shape_hw``): a work buffer to write into (reused between frames).
    """
    import cv2

    h, w = shape_hw
    hs, ws = small.shape
    if out is not None and (out.shape != (h, w) or out.dtype != small.dtype):
        out = None
    if (hs * decimation, ws * decimation) == (h, w):  # whole blocks (1280 x 1024 at d = 4): no copy
        return cv2.resize(small, (w, h), dst=out, interpolation=cv2.INTER_LINEAR)
    full = cv2.resize(small, (ws * decimation, hs * decimation), interpolation=cv2.INTER_LINEAR)
    # edge replication (as np.pad mode="edge")
    return cv2.copyMakeBorder(full, 0, h - full.shape[0], 0, w - full.shape[1], cv2.BORDER_REPLICATE, dst=out)


# Work arrays reused between frames, one set per thread: a fresh full-frame array costs
# its page faults on first touch, which on a virtual machine were 1-5 ms per 5 MB array,
# more than the arithmetic done in it
_WORK = threading.local()


_WORK_MAX_PIXELS = 8_000_000  # larger frames get fresh arrays (no 100s of MB kept per thread)


def _work_buffer(name: str, shape_hw, dtype=np.float32) -> np.ndarray:
    if int(np.prod(shape_hw)) > _WORK_MAX_PIXELS:
        return np.empty(shape_hw, dtype)
    bufs = getattr(_WORK, "bufs", None)
    if bufs is None:
        bufs = _WORK.bufs = {}
    b = bufs.get(name)
    if b is None or b.shape != tuple(shape_hw) or b.dtype != dtype:
        b = bufs[name] = np.empty(shape_hw, dtype)
    return b


def line_width_px(pattern, period_px: float) -> float:
    """The pattern's line width in camera pixels at the lattice period ``period_px``."""
    pitch = pattern.screen.pitch_mm
    # as the scale (mm per px) times: the same float as the locator has always used
    return pattern.design.line_width_px * pitch / (pitch / period_px)


def front_end_decimation(period_px: float, line_width_px: float) -> int:
    """The front end's decimation: ~1/4 of the lattice period (the lattice stage's lit
    weight needs no finer grid), at most 8, and the lines >= 3 decimated px wide (the
    coarse stage's crossings)."""
    d = int(np.clip(round(period_px / 4.0), 1, 8))
    if line_width_px / d < 3:
        d = max(1, int(line_width_px // 3))
    return d


def _prior_pose(prior) -> Pose | None:
    if prior is None:
        return None
    if isinstance(prior, Pose):
        return prior
    if isinstance(prior, Fix):
        return prior.pose
    raise ConfigError("prior", type(prior).__name__, "None, a Fix or a Pose")


def locate(frame, pattern, camera: CameraInfo | None = None, prior=None, *,
           method: str = "production") -> Fix:
    """Locate one camera frame on the screen.

    Parameters
    ----------
    frame : ndarray
        (H, W) uint8/uint16 mono, or (H, W, 3) BGR (OpenCV's order).
    pattern : Pattern or path
        The pattern on the screen, or the path of its pattern.json.
    camera : CameraInfo or path, optional
        What is known about the camera (nominal scale, colour, lattice offset).
    prior : Fix or Pose, optional
        The last fix (tracking at frame rate): the lattice search and the spiral search
        are skipped and started from it.  It must be within a few pitches of the truth.
    method : str
        ``"production"`` (spiral + lattice), ``"spiral-only"`` (the fallback, forced), or
        the paper's ``"paper1"``, ``"paper2"``, ``"paper3"`` as the coarse stage.

    Returns
    -------
    Fix
        ``status`` ``"ok"`` with the pose and its covariance, or ``"no_fix"`` with a reason.

    Raises
    ------
    FrameError
        The frame is not an image the locator can take.
    ConfigError, PatternFileError
        Bad pattern, camera or method.
    """
    fix = _locate(frame, pattern, camera, prior, method)
    if prior is not None and not fix.ok:
        # the prior did not lead to a fix (moved too far, lost the view): start cold
        fix = _locate(frame, pattern, camera, None, method)
    return fix


def _locate(frame, pattern, camera, prior, method) -> Fix:
    t_start = time.perf_counter()
    if method not in METHODS:
        raise ConfigError("method", method, f"one of {', '.join(METHODS)}")
    frame = check_frame(frame)
    if not isinstance(pattern, Pattern):
        pattern = load_pattern(Path(pattern))
    if camera is None:
        camera = CameraInfo()
    elif not isinstance(camera, CameraInfo):
        camera = load_camera(camera)
    ppose = _prior_pose(prior)
    if method.startswith("paper"):
        from .paper_coarse import locate_paper

        return locate_paper(frame, pattern, camera, method=method)

    times = []

    def lap(name, t0):
        t1 = time.perf_counter()
        times.append((name, 1e3 * (t1 - t0)))
        return t1

    t0 = time.perf_counter()
    # the frame's own plane (uint8 / uint16) is what every stage reads; the FFT search of
    # the lattice converts just the windows it searches (a quarter of the frame) to float32
    plane = select_plane(frame, camera.colour)
    pitch = pattern.screen.pitch_mm

    sat = saturated_fraction(plane)
    bad = check_saturation(sat)
    if bad:
        return no_fix(bad, method=method, diagnostics=_diag(None, None, None, times, t_start,
                                                              tracked=ppose is not None, saturated=sat))
    t0 = lap("plane", t0)

    lat = None
    start = None
    bend = math.nan
    keystone = keystone_model = (math.nan, math.nan)
    if method == "production":
        if ppose is not None:
            kk = 2 * math.pi * ppose.scale_mm_per_px / pitch
            start = (kk, float(-ppose.theta_rad))
        else:
            lo, hi = camera.period_range_px(pitch)
            start = coarse_lattice(plane, period_range_px=(lo, hi))
            if start is not None and not (0.5 * lo <= 2 * math.pi / start[0] <= 2.0 * hi):
                # a "lattice" far outside the range searched (a nearly black frame with a few
                # lit pixels gave a period of 7e23 px, and the front end's blur a kernel no
                # int holds): none
                start = None
        t0 = lap("lattice search", t0)
    # the front end needs the lattice period only to blur it away: coarse is enough
    if start is not None:
        period = 2 * math.pi / start[0]
    elif camera.scale_mm_per_px is not None:
        period = pitch / camera.scale_mm_per_px
    else:
        return no_fix("LCD lattice not resolved and no nominal scale in the camera info "
                      "(the spiral-only fix needs it)", method=method,
                      diagnostics=_diag(None, None, None, times, t_start, tracked=ppose is not None, saturated=sat))
    lw_px = line_width_px(pattern, period)
    decim = front_end_decimation(period, lw_px)
    if ppose is None:
        edges = edge_points(plane, decimation=decim, period_px=period, line_width_px=lw_px, max_points=3000)
    else:
        # tracking: the fit from the prior keeps 500 of the 5,000-10,000 crossings, so
        # every 2nd row and column is enough; whether wide ink (marker, bezel) is in view
        # comes from the prior's pose instead of an opening of the ink mask
        edges = edge_points(plane, decimation=decim, period_px=period, line_width_px=lw_px, max_points=500,
                            line_stride=TRACKING_LINE_STRIDE,
                            wide_ink=marker_in_view(pattern, ppose, plane.shape)
                            or any(borders_in_view(pattern, ppose, plane.shape)))
    t0 = lap("front end", t0)
    if start is not None:
        # the decimated lit weight goes in as it is: the lattice stage upsamples it on
        # the fly (as upsample_weight would) inside its one pass that builds W (I - c)
        wsmall = None if edges.lit_weight is None else (edges.lit_weight, edges.decimation)
        work = _work_buffer("weight", plane.shape)
        lat = measure_lattice(plane, period_range_px=camera.period_range_px(pitch), start=start,
                              weight_small=wsmall, out=work, iterations=2,
                              refined_start=ppose is not None, rolling_shutter=camera.rolling_shutter)
        if not lat.success and ppose is not None:
            st2 = coarse_lattice(plane, period_range_px=camera.period_range_px(pitch))
            if st2 is not None:
                lat = measure_lattice(plane, period_range_px=camera.period_range_px(pitch), start=st2,
                                      weight_small=wsmall, out=work, rolling_shutter=camera.rolling_shutter)
        lensed = camera.distorted or camera.projected
        if lensed and lat.success:
            lat = correct_lattice(lat, edges.lit_weight, edges.decimation, plane.shape,
                                  camera.distortion_k1, camera.distortion_k2, centre=camera.distortion_centre_px,
                                  stretch=camera.projection_stretch,
                                  keystone_per_px=camera.projection_keystone_per_px,
                                  tangential=camera.distortion_tangential)
        if camera.rolling_shutter:
            # the readout corrected where its reading (the lens's share out) stands out of
            # what still views read; else the square lattice's fix
            from .rolling_shutter import chosen_lattice, with_acceleration

            lat = with_acceleration(chosen_lattice(lat, plane.shape), plane.shape)
        if not lensed and lat.success and wsmall is not None and ppose is None:
            # no lens in camera.json: is the view straight?  (W (I - c) is in ``work``.)  On
            # cold fixes only: the lens does not change between the frames of a track
            bend = lattice_bend(work, lat)
        if lat.success:
            # is the view's keystone camera.json's?  A tilt since the calibration, on every
            # fix: a camera knocked during a track is the common case.  The lattice stage read
            # it from its own sums (phase_curvature); here as the change of the scale across
            # the frame's width and height
            keystone = (lat.scale_gradient_per_px[0] * plane.shape[1], lat.scale_gradient_per_px[1] * plane.shape[0])
            keystone_model = (lat.scale_gradient_model_per_px[0] * plane.shape[1],
                              lat.scale_gradient_model_per_px[1] * plane.shape[0])
        t0 = lap("lattice", t0)

    if lat is not None and lat.success:
        scale, thetas = lattice_candidates(lat, pitch)
        if ppose is not None:
            thetas = [min(thetas, key=lambda t: abs(wrap_angle_rad(t - ppose.theta_rad)))]
        fit_theta = False
    else:
        if camera.scale_mm_per_px is None:
            reason = "LCD lattice not resolved" if lat is not None else "spiral-only fix"
            return no_fix(f"{reason} and no nominal scale in the camera info (spiral-only fix needs it)",
                          method=method, diagnostics=_diag(lat, edges, None, times, t_start,
                                                           tracked=ppose is not None, saturated=sat))
        scale = camera.scale_mm_per_px
        if ppose is not None:
            thetas = [ppose.theta_rad]
        elif camera.rotation_rad is not None:
            thetas = [camera.rotation_rad]   # the rig's: one of the N symmetric branches
        else:
            thetas = None
        fit_theta = True
    readout = None
    if lat is not None and lat.success and lat.readout_corrected:
        # a rolling-shutter readout while the view moved: the spiral's edge points where the
        # centre row's readout saw them (the fix's time).  Left sheared, 2 px of motion during
        # the readout is +-1 px at the frame's top and bottom, which the spiral model can not
        # follow: 4 of 15 such views were ambiguous fits
        from .rolling_shutter import unshear_px

        readout = lat.readout_motion_px
        edges = replace(edges, uv_px=unshear_px(edges.uv_px, readout, plane.shape[0]))
    fit = fit_spiral(pattern, edges, plane.shape, thetas=thetas, scale=scale, fit_theta=fit_theta,
                     prior_xy=None if ppose is None else (ppose.x_mm, ppose.y_mm))
    t0 = lap("spiral fit", t0)
    bad = check_coarse(fit, edges)
    agreement = mask_agreement(pattern, fit, edges, plane.shape, readout_motion_px=readout) if not bad else math.nan
    bad = bad or check_mask(agreement)
    if bad and ppose is None and edges.n >= 20:
        # a second attempt with a wider search around each start (views near the screen's
        # corners leave the direction to the spiral centre less certain); the same checks
        fit2 = fit_spiral(pattern, edges, plane.shape, thetas=thetas, scale=scale, fit_theta=fit_theta, wide=True)
        bad2 = check_coarse(fit2, edges)
        agr2 = mask_agreement(pattern, fit2, edges, plane.shape, readout_motion_px=readout) if not bad2 else math.nan
        bad2 = bad2 or check_mask(agr2)
        if not bad2:
            fit, agreement, bad = fit2, agr2, ""
    t0 = lap("integrity", t0)
    if bad:
        return no_fix(bad, method=method, diagnostics=_diag(lat, edges, fit, times, t_start, agreement=agreement,
                                                              pattern=pattern, shape_hw=plane.shape,
                                                              tracked=ppose is not None, saturated=sat))

    if lat is not None and lat.success:
        coarse_pose = Pose(fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px)
        bad = check_coarse_precision(fit, pitch) or check_quarter_turn_copies(pattern, coarse_pose, plane.shape)
        if bad:
            return no_fix(bad, method=method, diagnostics=_diag(lat, edges, fit, times, t_start, agreement=agreement,
                                                                  pattern=pattern, shape_hw=plane.shape,
                                                                  tracked=ppose is not None, saturated=sat))
        fine = fuse(lat, fit.theta_rad, (fit.x_mm, fit.y_mm), pitch,
                    offsets_mm=camera.offsets_mm(), offset_sigma_mm=camera.offset_sigma_mm(pitch),
                    scatter_mm=camera.lattice_scatter_mm, reference_contrast=camera.harmonic_contrast)
        # not harmonic_offset_sigma_mm=camera.harmonic_offset_sigmas_mm(): the 3rd
        # harmonic's larger offset sigma covers a 3-5 nm bias that y's 1st and 2nd share at
        # some views (docs/locator.md, "where the information is"); with the smaller sigma
        # the 4630-pose benchmark's largest |error| / sigma would go from 4.1 to 4.6
        t0 = lap("fusion", t0)
        diag = _diag(lat, edges, fit, times, t_start, fine.coarse_minus_fine_mm, agreement,
                     pattern=pattern, shape_hw=plane.shape, bend=bend, tracked=ppose is not None, saturated=sat,
                     keystone=keystone)
        # the depth before the harmonics' consistency: a harmonic that lost its depth is
        # why they disagree, and the more useful reason
        # squareness after the straightness: a lens not in camera.json bends the view and
        # makes it non-square, and says so; a lens or a tilt in camera.json does the second
        # too (the lens's radial field stretches radially 3 k1 rho^2, tangentially k1 rho^2:
        # 20-36 ppm at k1 = 1e-3), and the lattice's correction has taken what they make of
        # a square lattice out of the measured non-squareness
        bx, by = borders_in_view(pattern, Pose(fine.x_mm, fine.y_mm, fine.theta_rad, fine.scale_mm_per_px),
                                 plane.shape)
        bad = (check_agreement(fine.coarse_minus_fine_mm, pitch) or check_depth_loss(fine)
               or check_lattice_consistency(fine.birge)
               or check_lattice_bend(bend)
               or check_keystone(keystone, keystone_model, bx or by)
               or check_square(lat.non_square_ppm)
               or check_readout_motion(lat.readout_motion_px))
        if bad:
            return no_fix(bad, method=method, diagnostics=diag)
        cov = fine.covariance.copy()
        cov[0, 0] += BORDER_SYSTEMATIC_MM ** 2 if bx else 0.0
        cov[1, 1] += BORDER_SYSTEMATIC_MM ** 2 if by else 0.0
        lens_var = lens_scale_variance(lat, camera, plane.shape)   # relative: times scale^2
        cov[3, 3] += lens_var * fine.scale_mm_per_px ** 2
        cov[0, 0] += centre_variance_mm2(camera)
        cov[1, 1] += centre_variance_mm2(camera)
        proj_var = projection_variance_mm2(lat, camera, fine.scale_mm_per_px)
        tan_var = tangential_variance_mm2(lat, camera, plane.shape, fine.scale_mm_per_px)
        # a keystone reading beyond its noise, but within the test's limit: what it does to
        # the position (a tilt changed by 0.015 degree at 50 mm: ~19 nm) is in the sigma
        ks_var = unexplained_keystone_variance_mm2(keystone, lat.weight_moments_px, plane.shape,
                                                   fine.scale_mm_per_px)
        # a rolling-shutter camera: the corrected fix's slopes carry its phases from the lit
        # weight's centroid to the frame centre, with their noise and systematic; a square
        # fix (the reading within the still views') has what that reading can do
        rs_var = lat.readout_centre_var_px2 * fine.scale_mm_per_px ** 2
        cov[0, 0] += proj_var + ks_var + rs_var + tan_var
        cov[1, 1] += proj_var + ks_var + rs_var + tan_var
        fix = Fix("ok", "", fine.x_mm, fine.y_mm, fine.theta_rad, fine.scale_mm_per_px, cov,
                  method=method, source="lattice", diagnostics=diag)
        if camera.screen_response is None:
            return fix
        if lat.readout_corrected:
            # the image model is of a still view: a fix that models the readout's motion
            # stays the lattice fix (below the gate the polish runs, the reading's effect
            # kept in its sigma, rs_var)
            why = (f"not polished: the image moved {math.hypot(*lat.readout_motion_px):.4f} px during the "
                   f"rolling-shutter readout (the image model is of a still view)")
            return replace(fix, diagnostics=_with_polish(fix.diagnostics, why, math.nan, times, time.perf_counter(),
                                                         t_start))
        return _polished(fix, frame, plane, pattern, camera.screen_response, times, t_start,
                         camera.lens, lens_var, centre_variance_mm2(camera) + ks_var + rs_var,
                         camera.distortion_tangential_sigma)

    # spiral-only: the scale is the camera's nominal one; its uncertainty moves the whole
    # solution along the spiral's self-similarity (rotate by e/b, scale by 1 + e about the
    # centre), which dominates the covariance away from the centre
    cov = np.zeros((4, 4))
    cov[:3, :3] = fit.cov if fit.cov.shape == (3, 3) else np.pad(fit.cov, ((0, 1), (0, 1)))
    b = pattern.design.b
    cx, cy = pattern.design.centre_mm
    rx, ry = fit.x_mm - cx, fit.y_mm - cy
    sig_e = camera.scale_tolerance / 2.0
    jv = np.array([rx - ry / b, ry + rx / b, 1.0 / b, scale])
    cov += np.outer(jv, jv) * sig_e ** 2
    # ... and the turn's curvature, which the line above leaves out: turned by phi = e / b
    # the view moves r (1 - cos phi) ~ r phi^2 / 2 towards the centre, of variance
    # r^2 sigma_phi^4 / 2 (phi Gaussian).  0.1 rad for a scale told to 1 %: a fix 11.8 mm from
    # the centre of the low-magnification rig was 7.3 um off in x at 5.5 of the linear sigmas
    rr = math.hypot(rx, ry)
    if rr > 0.0:
        er = np.array([rx, ry]) / rr
        cov[:2, :2] += np.outer(er, er) * 0.5 * rr ** 2 * (sig_e / b) ** 4
    diag = _diag(lat, edges, fit, times, t_start, agreement=agreement, pattern=pattern, shape_hw=plane.shape,
                 tracked=ppose is not None, saturated=sat)
    if ppose is None:
        # without the lattice's direction the fit can not tell the view from its copies
        # turned about the spiral centre; a prior (tracking) or the rig's rotation can
        bad = _spiral_only_rotation(pattern, fit, camera, plane.shape)
        if bad:
            return no_fix(bad, method=method, diagnostics=diag)
    return Fix("ok", "", fit.x_mm, fit.y_mm, float(wrap_angle_rad(fit.theta_rad)), scale, cov,
               method=method, source="spiral", diagnostics=diag)


def _spiral_only_rotation(pattern, fit, camera, shape_hw) -> str:
    """Why a cold spiral-only fix can not stand ("" if it can): symmetric copies of the
    view on the screen, or a rotation outside the camera's known one."""
    pose = Pose(fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px)
    if camera.rotation_rad is None:
        return check_symmetry(pattern, pose, shape_hw)
    # the fit's theta carries the told scale's error along the self-similarity: ln(s) + b
    # theta is what the spiral fixes, so a scale off by e turns the fit by e / b
    slack = camera.rotation_tolerance_rad + camera.scale_tolerance / abs(pattern.design.b)
    off = float(wrap_angle_rad(fit.theta_rad - camera.rotation_rad))
    if abs(off) > slack:
        return (f"spiral-only fix turned {1e3 * off:+.1f} mrad from camera.json's rotation_rad (allowed "
                f"{1e3 * slack:.1f} mrad: rotation_tolerance_rad plus scale_tolerance / b)")
    return check_symmetry(pattern, pose, shape_hw, rotation_rad=camera.rotation_rad, rotation_slack_rad=slack)


# crossings along every n-th decimated row and column when tracking (edge_points)
TRACKING_LINE_STRIDE = 2


# The polish must agree with the lattice fix it starts from: a disagreement beyond this
# many combined sigmas means one of them is not what it claims (the largest |error| /
# sigma of the lattice fixes in the 10,008-pose benchmark was 4.7); the lattice fix stays.
POLISH_AGREEMENT_SIGMAS = 6.0


def _polished(fix: Fix, frame, plane, pattern, response, times, t_start, distortion=(0.0, 0.0, 0.0, 0.0),
              lens_var: float = 0.0, position_var: float = 0.0, tangential_sigma=(0.0, 0.0)) -> Fix:
    """The lattice fix polished by the image model, or the lattice fix with the reason why not."""
    from .polish import polish

    t0 = time.perf_counter()

    def keep(why: str, chi2=math.nan) -> Fix:
        return replace(fix, diagnostics=_with_polish(fix.diagnostics, why, chi2, times, t0, t_start))

    if frame.ndim == 3:
        return keep("not polished: the screen response models a mono sensor, this is a colour frame")
    # (the tangential terms' calibration error goes into the polish's covariance through the
    # fix's own sensitivity to them: an even field, it moves every fix; tan_var, the lattice
    # fix's bound for it, is not added again)
    res = polish(plane, pattern, response, fix.pose, distortion=distortion, tangential_sigma=tangential_sigma)
    if not res.success:
        return keep(f"not polished: {res.message}", res.chi2_reduced)
    d = np.array([res.pose.x_mm - fix.x_mm, res.pose.y_mm - fix.y_mm])
    tol = POLISH_AGREEMENT_SIGMAS * np.sqrt(np.diag(fix.covariance)[:2] + np.diag(res.covariance)[:2])
    if np.any(np.abs(d) > tol):
        # Two estimators of one frame that disagree: one of them is wrong and the frame can
        # not say which.  A lens distortion not in camera.json (k1 = 1e-3, 0.8 px in the
        # corners, twin frames) makes the lattice fix wrong by up to 110 nm at 115 sigma
        # while the model fit moves it; a response of another camera makes the model fit
        # wrong.  Either way camera.json does not describe this camera: no fix, with the
        # reason.
        why = (f"the image model and the lattice fix disagree by ({1e6 * d[0]:.1f}, {1e6 * d[1]:.1f}) nm, more "
               f"than {POLISH_AGREEMENT_SIGMAS:g} sigma: the camera's screen response or its lens does not "
               "match camera.json (recalibrate it, the lens's distortion included)")
        return no_fix(why, method=fix.method,
                      diagnostics=_with_polish(fix.diagnostics, f"not polished: {why}", res.chi2_reduced, times, t0,
                                               t_start))
    cov = res.covariance.copy()
    cov[3, 3] += lens_var * res.pose.scale_mm_per_px ** 2
    cov[0, 0] += position_var
    cov[1, 1] += position_var
    return Fix("ok", "", res.pose.x_mm, res.pose.y_mm, res.pose.theta_rad, res.pose.scale_mm_per_px,
               cov, method=fix.method, source="model",
               diagnostics=_with_polish(fix.diagnostics, res.message, res.chi2_reduced, times, t0, t_start))


def _with_polish(diag: Diagnostics, message: str, chi2: float, times, t0: float, t_start: float) -> Diagnostics:
    t1 = time.perf_counter()
    laps = list(times) + [("polish", 1e3 * (t1 - t0)), ("total", 1e3 * (t1 - t_start))]
    return replace(diag, polish=message, polish_chi2_reduced=float(chi2), timings_ms=tuple(laps))


# The screen's edge in view biases the lattice phase across it by a few nm that the noise
# model does not see (the optics smear the lit/bezel step into the kept area).  Measured on
# 4616 benchmark fixes (docs/performance.md): views crossing the top or bottom edge had an
# RMS y error of 2.19 nm against a reported sigma of 1.24 nm and errors up to 8.4 nm (6.7
# sigma); views crossing the left or right edge were honest (normalised RMS 0.98).  The
# term below, added to the axis normal to a border in view, makes the worst of them < 4 sigma.
BORDER_SYSTEMATIC_MM = 2.5e-6


def borders_in_view(pattern, pose: Pose, shape_hw) -> tuple[bool, bool]:
    """Whether a vertical (x) or horizontal (y) edge of the screen lies in the view at ``pose``."""
    from ..pose import camera_to_screen_mm

    h, w = shape_hw
    c = camera_to_screen_mm(pose, np.array([[0, 0], [w, 0], [0, h], [w, h]], float), (h, w))
    bx = bool(np.any((c[:, 0] < 0) | (c[:, 0] > pattern.screen.width_mm)))
    by = bool(np.any((c[:, 1] < 0) | (c[:, 1] > pattern.screen.height_mm)))
    return bx, by


def marker_in_view(pattern, pose: Pose, shape_hw) -> bool:
    """Whether the central marker disk overlaps the camera's view at ``pose``.

    Decided from the pose, not from the image: wide ink in the frame is also the dark bezel
    beyond the screen's edge, so a dark blob alone does not mean the marker is seen.
    """
    from ..pose import screen_to_camera_px

    h, w = shape_hw
    r_px = pattern.design.marker_radius_mm / pose.scale_mm_per_px
    if not (r_px > 0 and math.isfinite(r_px)):
        return False
    u, v = screen_to_camera_px(pose, np.asarray(pattern.design.centre_mm, float), (h, w))
    # distance from the marker centre to the nearest point of the frame rectangle
    du = max(0.0, -u, u - w)
    dv = max(0.0, -v, v - h)
    return bool(math.hypot(du, dv) < r_px)


def _diag(lat, edges, fit, times, t_start, cmf=(math.nan, math.nan), agreement=math.nan, *,
          pattern=None, shape_hw=None, bend=math.nan, tracked=False, saturated=math.nan,
          keystone=(math.nan, math.nan)) -> Diagnostics:
    times = list(times) + [("total", 1e3 * (time.perf_counter() - t_start))]
    marker = False
    if fit is not None and pattern is not None and shape_hw is not None and math.isfinite(fit.x_mm):
        marker = marker_in_view(pattern, Pose(fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px), shape_hw)
    return Diagnostics(
        edge_points=0 if edges is None else edges.n,
        arms_used=0 if fit is None else fit.arms_seen,
        spiral_rms_um=math.nan if fit is None else fit.rms_um,
        spiral_inlier_fraction=math.nan if fit is None else fit.inliers / max(fit.n_points, 1),
        spiral_ambiguity=math.nan if fit is None else fit.ambiguity,
        lattice_contrast=0.0 if lat is None else lat.contrast,
        lattice_snr=0.0 if lat is None else lat.snr,
        lattice_bend_ppm=1e6 * bend,
        lattice_keystone_ppm=(1e6 * keystone[0], 1e6 * keystone[1]),
        lattice_non_square_ppm=(math.nan, math.nan) if lat is None else tuple(lat.non_square_ppm),
        readout_motion_px=(math.nan, math.nan) if lat is None or not lat.rolling_shutter
        else tuple(lat.readout_motion_px),
        readout_corrected=bool(lat is not None and lat.readout_corrected),
        readout_speed_change_px=(math.nan, math.nan) if lat is None or not lat.readout_corrected or shape_hw is None
        else tuple(float(a) * shape_hw[0] ** 2 for a in lat.readout_acceleration_per_px),
        readout_accel_corrected=bool(lat is not None and lat.readout_accel_corrected),
        coarse_minus_fine_um=(1e3 * cmf[0], 1e3 * cmf[1]),
        marker_in_view=marker,
        mask_agreement=float(agreement),
        saturated_fraction=float(saturated),
        tracked=bool(tracked),
        timings_ms=tuple(times),
    )
