"""``locate(frame, pattern, camera=None, prior=None) -> Fix``: the whole pipeline."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import ConfigError, FrameError
from ..geometry import wrap_angle_rad
from ..pattern import PRIMARY_CHANNEL, Pattern, load_pattern
from ..pose import Pose
from .fix import Diagnostics, Fix, no_fix
from .frontend import edge_points, front_end_decimation, line_width_px, saturated_fraction, select_plane
from .fusion import axis_phases, fuse, lattice_candidates
from .integrity import (
    check_agreement,
    check_coarse,
    check_coarse_precision,
    check_depth_loss,
    check_keystone,
    check_lattice_bend,
    check_lattice_consistency,
    check_mask,
    check_quarter_turn_copies,
    check_readout_motion,
    check_saturation,
    check_square,
    check_symmetry,
    mask_agreement,
)
from .lattice.lens import correct_lattice, lattice_bend
from .lattice.readout import chosen_lattice, unshear_px, with_acceleration
from .lattice.square import coarse_lattice, measure_lattice
from .limits import DEFAULT_LIMITS, Limits
from .models.camera import CameraInfo, load_camera
from .models.primary import coarse_shifted, leak_shifts, primary_lattice, with_signs
from .paper_coarse import locate_paper
from .polish import polish
from .spiral_fit import fit_spiral
from .uncertainty import LatticeBudget, lattice_fix_covariance, spiral_only_covariance
from .view import borders_in_view, marker_in_view

__all__ = ["locate", "METHODS", "check_frame"]

METHODS = ("production", "spiral-only", "paper1", "paper2", "paper3")
MIN_SIDE_PX = 64
MAX_PIXELS = 50_000_000


def check_frame(frame) -> np.ndarray:
    """Validate a camera frame; raise :class:`FrameError` with one clear line if unusable.

    Parameters
    ----------
    frame : ndarray
        (H, W) or (H, W, 3) BGR (or (H, W, 1)), uint8 or uint16, DN.

    Returns
    -------
    ndarray
        The frame, (H, W, 1) as (H, W) (a view).

    Raises
    ------
    FrameError
        Not an array, not uint8 / uint16, of another shape, or too small or too large.
    """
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


def _prior_pose(prior) -> Pose | None:
    if prior is None:
        return None
    if isinstance(prior, Pose):
        return prior
    if isinstance(prior, Fix):
        return prior.pose
    raise ConfigError("prior", type(prior).__name__, "None, a Fix or a Pose")


def locate(
    frame,
    pattern,
    camera: CameraInfo | None = None,
    prior=None,
    *,
    method: str = "production",
    limits: Limits | None = None,
) -> Fix:
    """Locate one camera frame on the screen.

    Parameters
    ----------
    frame : ndarray
        (H, W) uint8/uint16 mono, or (H, W, 3) BGR (OpenCV's order).  Pixel (row, col)
        has its centre at camera point (col + 0.5, row + 0.5) px.
    pattern : Pattern or path
        The pattern on the screen, or the path of its pattern.json.
    camera : CameraInfo or path, optional
        What is known about the camera (nominal scale, colour, lattice offset, lens...).
    prior : Fix or Pose, optional
        The last fix (tracking at frame rate): the lattice search and the spiral search
        are skipped and started from it.  It must be within a few pitches of the truth.
    method : str
        ``"production"`` (spiral + lattice), ``"spiral-only"`` (the fallback, forced), or
        the paper's ``"paper1"``, ``"paper2"``, ``"paper3"`` as the coarse stage.
    limits : Limits, optional
        The integrity checks' thresholds; :data:`~spiralpos.locator.limits.DEFAULT_LIMITS`
        if None.

    Returns
    -------
    Fix
        ``status`` ``"ok"`` with the pose (mm, rad, mm/px) and its covariance, or
        ``"no_fix"`` with a reason.

    Raises
    ------
    FrameError
        The frame is not an image the locator can take.
    ConfigError, PatternFileError
        Bad pattern, camera, method or limits.
    """
    if limits is None:
        limits = DEFAULT_LIMITS
    elif not isinstance(limits, Limits):
        raise ConfigError("limits", type(limits).__name__, "None or a Limits")
    fix = _locate(frame, pattern, camera, prior, method, limits)
    if prior is not None and not fix.ok:
        # the prior did not lead to a fix (moved too far, lost the view): start cold
        fix = _locate(frame, pattern, camera, None, method, limits)
    return fix


class _Clock:
    """The stages' laps, ms, for the fix's diagnostics."""

    def __init__(self):
        self.t_start = time.perf_counter()
        self.times: list[tuple[str, float]] = []
        self.t0 = time.perf_counter()

    def lap(self, name: str) -> None:
        t1 = time.perf_counter()
        self.times.append((name, 1e3 * (t1 - self.t0)))
        self.t0 = t1


@dataclass(frozen=True)
class _Frame:
    """One frame as every stage reads it."""

    frame: np.ndarray  # as given (after check_frame)
    plane: np.ndarray  # the colour plane the stages read (uint8 / uint16)
    pattern: Pattern
    camera: CameraInfo
    prior: Pose | None
    method: str
    limits: Limits
    saturated: float  # fraction of pixels at the top code

    @property
    def pitch_mm(self) -> float:
        return self.pattern.screen.pitch_mm

    @property
    def tracked(self) -> bool:
        return self.prior is not None


@dataclass(frozen=True)
class _LatticeReading:
    """The lattice stage's result: the lattice, and what the view's straightness and
    keystone read (NaN where not read)."""

    lat: object  # LatticeFine
    bend: float = math.nan
    keystone: tuple[float, float] = (math.nan, math.nan)
    keystone_model: tuple[float, float] = (math.nan, math.nan)


@dataclass(frozen=True)
class _Hypotheses:
    """What the spiral fit starts from: the scale, the rotations to try, whether theta is free."""

    scale_mm_per_px: float
    thetas: list | None
    fit_theta: bool


@dataclass(frozen=True)
class _Coarse:
    """The coarse stage's result: the spiral fit, the edge points it used, the ink mask's
    agreement and the reason it can not stand ("" if it can)."""

    fit: object  # SpiralFit
    edges: object  # EdgePoints (un-sheared for a rolling-shutter readout)
    agreement: float
    reason: str


def _locate(frame, pattern, camera, prior, method, limits: Limits) -> Fix:
    clock = _Clock()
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
        return locate_paper(frame, pattern, camera, method=method)

    clock.t0 = time.perf_counter()
    # the frame's own plane (uint8 / uint16) is what every stage reads; the FFT search of
    # the lattice converts just the windows it searches (a quarter of the frame) to float32
    plane = select_plane(frame, camera.colour)
    if frame.ndim == 3 and pattern.single_primary:
        # a colour frame of a single-primary pattern: that primary's plane sees its light
        plane = np.ascontiguousarray(frame[:, :, 2 - PRIMARY_CHANNEL[pattern.primary]])
    sat = saturated_fraction(plane)
    fr = _Frame(frame, plane, pattern, camera, ppose, method, limits, sat)
    bad = check_saturation(sat, limits=limits)
    if bad:
        return no_fix(bad, method=method, diagnostics=_diag(fr, None, None, None, clock))
    clock.lap("plane")

    start = _lattice_start(fr, clock) if method == "production" else None
    # the front end needs the lattice period only to blur it away: coarse is enough
    if start is not None:
        period = 2 * math.pi / start[0]
    elif camera.scale_mm_per_px is not None:
        period = fr.pitch_mm / camera.scale_mm_per_px
    else:
        return no_fix(
            "LCD lattice not resolved and no nominal scale in the camera info (the spiral-only fix needs it)",
            method=method,
            diagnostics=_diag(fr, None, None, None, clock),
        )
    edges = _front_end(fr, period)
    clock.lap("front end")
    reading = None
    if start is not None:
        reading = _lattice_stage(fr, edges, start)
        clock.lap("lattice")
    lat = None if reading is None else reading.lat

    hyp = _hypotheses(fr, lat)
    if isinstance(hyp, str):
        return no_fix(hyp, method=method, diagnostics=_diag(fr, lat, edges, None, clock))
    coarse = _coarse_fit(fr, edges, lat, hyp, clock)
    if coarse.reason:
        return no_fix(
            coarse.reason,
            method=method,
            diagnostics=_diag(fr, lat, coarse.edges, coarse.fit, clock, agreement=coarse.agreement),
        )
    if lat is not None and lat.success:
        return _lattice_fix(fr, reading, coarse, clock)
    return _spiral_only_fix(fr, lat, coarse, hyp, clock)


def _lattice_start(fr: _Frame, clock: _Clock):
    """The lattice's (kappa, phi) to refine from: the prior's, or the FFT search's; None if
    no lattice is seen."""
    if fr.prior is not None:
        kk = 2 * math.pi * fr.prior.scale_mm_per_px / fr.pitch_mm
        start = (kk, float(-fr.prior.theta_rad))
    else:
        lo, hi = fr.camera.period_range_px(fr.pitch_mm)
        start = coarse_lattice(fr.plane, period_range_px=(lo, hi))
        if start is not None and not (0.5 * lo <= 2 * math.pi / start[0] <= 2.0 * hi):
            # a "lattice" far outside the range searched (a nearly black frame with a few
            # lit pixels gave a period of 7e23 px, and the front end's blur a kernel no
            # int holds): none
            start = None
    clock.lap("lattice search")
    return start


def _front_end(fr: _Frame, period: float):
    """The line-edge points (and the decimated lit weight) at the lattice period ``period``, px."""
    lw_px = line_width_px(fr.pattern, period)
    decim = front_end_decimation(period, lw_px)
    if fr.prior is None:
        return edge_points(fr.plane, decimation=decim, period_px=period, line_width_px=lw_px, max_points=3000)
    # tracking: the fit from the prior keeps 500 of the 5,000-10,000 crossings, so
    # every 2nd row and column is enough; whether wide ink (marker, bezel) is in view
    # comes from the prior's pose instead of an opening of the ink mask
    return edge_points(
        fr.plane,
        decimation=decim,
        period_px=period,
        line_width_px=lw_px,
        max_points=500,
        line_stride=TRACKING_LINE_STRIDE,
        wide_ink=marker_in_view(fr.pattern, fr.prior, fr.plane.shape)
        or any(borders_in_view(fr.pattern, fr.prior, fr.plane.shape)),
    )


def _lattice_stage(fr: _Frame, edges, start) -> _LatticeReading:
    """The lattice measured from ``start``, seen through camera.json's lens and readout, with
    the view's straightness and keystone read."""
    plane, camera, pitch = fr.plane, fr.camera, fr.pitch_mm
    bend = math.nan
    keystone = keystone_model = (math.nan, math.nan)
    # the decimated lit weight goes in as it is: the lattice stage upsamples it on
    # the fly (as upsample_weight would) inside its one pass that builds W (I - c)
    wsmall = None if edges.lit_weight is None else (edges.lit_weight, edges.decimation)
    work = _work_buffer("weight", plane.shape)
    lat = measure_lattice(
        plane,
        period_range_px=camera.period_range_px(pitch),
        start=start,
        weight_small=wsmall,
        out=work,
        iterations=2,
        refined_start=fr.prior is not None,
        rolling_shutter=camera.readout.rolling_shutter,
    )
    if not lat.success and fr.prior is not None:
        st2 = coarse_lattice(plane, period_range_px=camera.period_range_px(pitch))
        if st2 is not None:
            lat = measure_lattice(
                plane,
                period_range_px=camera.period_range_px(pitch),
                start=st2,
                weight_small=wsmall,
                out=work,
                rolling_shutter=camera.readout.rolling_shutter,
            )
    lensed = camera.distorted or camera.projected
    if lensed and lat.success:
        lat = correct_lattice(
            lat,
            edges.lit_weight,
            edges.decimation,
            plane.shape,
            camera.lens.k1,
            camera.lens.k2,
            centre=camera.lens.centre_px,
            stretch=camera.projection.stretch,
            keystone_per_px=camera.projection.keystone_per_px,
            tangential=camera.lens.tangential,
        )
    if camera.readout.rolling_shutter:
        # the readout corrected where its reading (the lens's share out) stands out of
        # what still views read; else the square lattice's fix
        lat = with_acceleration(chosen_lattice(lat, plane.shape), plane.shape)
    if not lensed and lat.success and wsmall is not None and fr.prior is None:
        # no lens in camera.json: is the view straight?  (W (I - c) is in ``work``.)  On
        # cold fixes only: the lens does not change between the frames of a track
        bend = lattice_bend(work, lat)
    if lat.success:
        # is the view's keystone camera.json's?  A tilt since the calibration, on every
        # fix: a camera knocked during a track is the common case.  The lattice stage read
        # it from its own sums (lattice.curvature); here as the change of the scale across
        # the frame's width and height
        keystone = (lat.scale_gradient_per_px[0] * plane.shape[1], lat.scale_gradient_per_px[1] * plane.shape[0])
        keystone_model = (
            lat.scale_gradient_model_per_px[0] * plane.shape[1],
            lat.scale_gradient_model_per_px[1] * plane.shape[0],
        )
    return _LatticeReading(lat, bend, keystone, keystone_model)


def _hypotheses(fr: _Frame, lat) -> _Hypotheses | str:
    """The spiral fit's scale and rotations: the lattice's, else the camera's nominal scale
    (the spiral-only fallback); a reason if there is neither."""
    camera, ppose = fr.camera, fr.prior
    if lat is not None and lat.success:
        scale, thetas = lattice_candidates(lat, fr.pitch_mm)
        if ppose is not None:
            thetas = [min(thetas, key=lambda t: abs(wrap_angle_rad(t - ppose.theta_rad)))]
        return _Hypotheses(scale, thetas, False)
    if camera.scale_mm_per_px is None:
        reason = "LCD lattice not resolved" if lat is not None else "spiral-only fix"
        return f"{reason} and no nominal scale in the camera info (spiral-only fix needs it)"
    if ppose is not None:
        thetas = [ppose.theta_rad]
    elif camera.rotation.rotation_rad is not None:
        thetas = [camera.rotation.rotation_rad]  # the rig's: one of the N symmetric branches
    else:
        thetas = None
    return _Hypotheses(camera.scale_mm_per_px, thetas, True)


def _coarse_fit(fr: _Frame, edges, lat, hyp: _Hypotheses, clock: _Clock) -> _Coarse:
    """The spiral fit and its checks (a second, wider attempt where a cold fit fails them)."""
    pattern, plane, limits = fr.pattern, fr.plane, fr.limits
    readout = None
    if lat is not None and lat.success and lat.readout_corrected:
        # a rolling-shutter readout while the view moved: the spiral's edge points where the
        # centre row's readout saw them (the fix's time).  Left sheared, 2 px of motion during
        # the readout is +-1 px at the frame's top and bottom, which the spiral model can not
        # follow: 4 of 15 such views were ambiguous fits
        readout = lat.readout_motion_px
        edges = replace(edges, uv_px=unshear_px(edges.uv_px, readout, plane.shape[0]))
    ppose = fr.prior
    fit = fit_spiral(
        pattern,
        edges,
        plane.shape,
        thetas=hyp.thetas,
        scale=hyp.scale_mm_per_px,
        fit_theta=hyp.fit_theta,
        prior_xy=None if ppose is None else (ppose.x_mm, ppose.y_mm),
    )
    clock.lap("spiral fit")
    bad = check_coarse(fit, edges, limits=limits)
    agreement = mask_agreement(pattern, fit, edges, plane.shape, readout_motion_px=readout) if not bad else math.nan
    bad = bad or check_mask(agreement, limits=limits)
    if bad and ppose is None and edges.n >= 20:
        # a second attempt with a wider search around each start (views near the screen's
        # corners leave the direction to the spiral centre less certain); the same checks
        fit2 = fit_spiral(
            pattern,
            edges,
            plane.shape,
            thetas=hyp.thetas,
            scale=hyp.scale_mm_per_px,
            fit_theta=hyp.fit_theta,
            wide=True,
        )
        bad2 = check_coarse(fit2, edges, limits=limits)
        agr2 = mask_agreement(pattern, fit2, edges, plane.shape, readout_motion_px=readout) if not bad2 else math.nan
        bad2 = bad2 or check_mask(agr2, limits=limits)
        if not bad2:
            fit, agreement, bad = fit2, agr2, ""
    clock.lap("integrity")
    return _Coarse(fit, edges, agreement, bad)


def _lattice_fix(fr: _Frame, reading: _LatticeReading, coarse: _Coarse, clock: _Clock) -> Fix:
    """Coarse + lattice -> the absolute fix: fusion, its checks, the covariance budget, and
    the polish where camera.json has a screen response."""
    pattern, plane, camera, limits, pitch = fr.pattern, fr.plane, fr.camera, fr.limits, fr.pitch_mm
    lat, fit, edges = reading.lat, coarse.fit, coarse.edges
    coarse_pose = Pose(fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px)
    bad = check_coarse_precision(fit, pitch, limits=limits) or check_quarter_turn_copies(
        pattern, coarse_pose, plane.shape, limits=limits
    )
    if bad:
        return no_fix(bad, method=fr.method, diagnostics=_diag(fr, lat, edges, fit, clock, agreement=coarse.agreement))
    xy_coarse = (fit.x_mm, fit.y_mm)
    shown = primary_lattice(pattern)
    if shown is not None:
        # a single-primary pattern: its light's centroid is the sub-pixel's centre by the
        # layout, every harmonic known; camera.json's lattice (offsets, floors, depths) is
        # of the white pattern's light and does not apply
        ax = axis_phases(lat, fit.theta_rad)
        camera = replace(camera, lattice=with_signs(shown, (ax.phase_x_rad, ax.phase_y_rad), lat.harmonics, pitch))
        # ... and the whole drawing is that far from the pixel centres the spiral model
        # draws it at (a red pattern's p / 3 = 26 um: more than the coarse fit may differ)
        xy_coarse = coarse_shifted(pattern, xy_coarse)
    fine = fuse(
        lat,
        fit.theta_rad,
        xy_coarse,
        pitch,
        offsets_mm=camera.offsets_mm(),
        offset_sigma_mm=camera.offset_sigma_mm(pitch),
        scatter_mm=camera.lattice.scatter_mm,
        reference_contrast=camera.lattice.contrast,
        leak=leak_shifts(pattern, lat.harmonics),
    )
    # not harmonic_offset_sigma_mm=camera.harmonic_offset_sigmas_mm(): the 3rd
    # harmonic's larger offset sigma covers a 3-5 nm bias that y's 1st and 2nd share at
    # some views (docs/locator.md, "where the information is"); with the smaller sigma
    # the 4630-pose benchmark's largest |error| / sigma would go from 4.1 to 4.6
    clock.lap("fusion")
    diag = _diag(
        fr,
        lat,
        edges,
        fit,
        clock,
        fine.coarse_minus_fine_mm,
        coarse.agreement,
        bend=reading.bend,
        keystone=reading.keystone,
    )
    # the depth before the harmonics' consistency: a harmonic that lost its depth is
    # why they disagree, and the more useful reason
    # squareness after the straightness: a lens not in camera.json bends the view and
    # makes it non-square, and says so; a lens or a tilt in camera.json does the second
    # too (the lens's radial field stretches radially 3 k1 rho^2, tangentially k1 rho^2:
    # 20-36 ppm at k1 = 1e-3), and the lattice's correction has taken what they make of
    # a square lattice out of the measured non-squareness
    bx, by = borders_in_view(pattern, Pose(fine.x_mm, fine.y_mm, fine.theta_rad, fine.scale_mm_per_px), plane.shape)
    bad = (
        check_agreement(fine.coarse_minus_fine_mm, pitch, limits=limits)
        or check_depth_loss(fine, limits=limits)
        or check_lattice_consistency(fine.birge, limits=limits)
        or check_lattice_bend(reading.bend, limits=limits)
        or check_keystone(reading.keystone, reading.keystone_model, bx or by, limits=limits)
        or check_square(lat.non_square_ppm, limits=limits)
        or check_readout_motion(lat.readout_motion_px, limits=limits)
    )
    if bad:
        return no_fix(bad, method=fr.method, diagnostics=diag)
    budget = lattice_fix_covariance(fine, lat, camera, plane.shape, (bx, by), reading.keystone)
    fix = Fix(
        "ok",
        "",
        fine.x_mm,
        fine.y_mm,
        fine.theta_rad,
        fine.scale_mm_per_px,
        budget.covariance,
        method=fr.method,
        source="lattice",
        diagnostics=diag,
    )
    if camera.screen_response is None:
        return fix
    if pattern.single_primary:
        why = f"not polished: the screen response models the white pattern, this one lights {pattern.primary} alone"
        return replace(fix, diagnostics=_with_polish(fix.diagnostics, why, math.nan, clock, time.perf_counter()))
    if lat.readout_corrected:
        # the image model is of a still view: a fix that models the readout's motion
        # stays the lattice fix (below the gate the polish runs, the reading's effect
        # kept in its sigma)
        why = (
            f"not polished: the image moved {math.hypot(*lat.readout_motion_px):.4f} px during the "
            f"rolling-shutter readout (the image model is of a still view)"
        )
        return replace(fix, diagnostics=_with_polish(fix.diagnostics, why, math.nan, clock, time.perf_counter()))
    return _polished(fix, fr, clock, budget)


def _spiral_only_fix(fr: _Frame, lat, coarse: _Coarse, hyp: _Hypotheses, clock: _Clock) -> Fix:
    """The fallback: the spiral fit alone at the camera's nominal scale."""
    fit = coarse.fit
    cov = spiral_only_covariance(fit, fr.pattern, fr.camera, hyp.scale_mm_per_px)
    diag = _diag(fr, lat, coarse.edges, fit, clock, agreement=coarse.agreement)
    if fr.prior is None:
        # without the lattice's direction the fit can not tell the view from its copies
        # turned about the spiral centre; a prior (tracking) or the rig's rotation can
        bad = _spiral_only_rotation(fr.pattern, fit, fr.camera, fr.plane.shape, fr.limits)
        if bad:
            return no_fix(bad, method=fr.method, diagnostics=diag)
    x, y = (fit.x_mm, fit.y_mm) if not fr.pattern.single_primary else coarse_shifted(fr.pattern, (fit.x_mm, fit.y_mm))
    return Fix(
        "ok",
        "",
        x,
        y,
        float(wrap_angle_rad(fit.theta_rad)),
        hyp.scale_mm_per_px,
        cov,
        method=fr.method,
        source="spiral",
        diagnostics=diag,
    )


def _spiral_only_rotation(pattern, fit, camera, shape_hw, limits: Limits) -> str:
    """Why a cold spiral-only fix can not stand ("" if it can): symmetric copies of the
    view on the screen, or a rotation outside the camera's known one."""
    pose = Pose(fit.x_mm, fit.y_mm, fit.theta_rad, fit.scale_mm_per_px)
    if camera.rotation.rotation_rad is None:
        return check_symmetry(pattern, pose, shape_hw, limits=limits)
    # the fit's theta carries the told scale's error along the self-similarity: ln(s) + b
    # theta is what the spiral fixes, so a scale off by e turns the fit by e / b
    slack = camera.rotation.tolerance_rad + camera.scale_tolerance / abs(pattern.design.b)
    off = float(wrap_angle_rad(fit.theta_rad - camera.rotation.rotation_rad))
    if abs(off) > slack:
        return (
            f"spiral-only fix turned {1e3 * off:+.1f} mrad from camera.json's rotation_rad (allowed "
            f"{1e3 * slack:.1f} mrad: rotation_tolerance_rad plus scale_tolerance / b)"
        )
    return check_symmetry(
        pattern, pose, shape_hw, rotation_rad=camera.rotation.rotation_rad, rotation_slack_rad=slack, limits=limits
    )


# crossings along every n-th decimated row and column when tracking (edge_points)
TRACKING_LINE_STRIDE = 2


# The polish must agree with the lattice fix it starts from: a disagreement beyond this
# many combined sigmas means one of them is not what it claims (the largest |error| /
# sigma of the lattice fixes in the 10,008-pose benchmark was 4.7); the lattice fix stays.
POLISH_AGREEMENT_SIGMAS = 6.0


def _polished(fix: Fix, fr: _Frame, clock: _Clock, budget: LatticeBudget) -> Fix:
    """The lattice fix polished by the image model, or the lattice fix with the reason why not."""
    camera = fr.camera
    t0 = time.perf_counter()

    def keep(why: str, chi2=math.nan) -> Fix:
        return replace(fix, diagnostics=_with_polish(fix.diagnostics, why, chi2, clock, t0))

    if fr.frame.ndim == 3:
        return keep("not polished: the screen response models a mono sensor, this is a colour frame")
    # (the tangential terms' calibration error goes into the polish's covariance through the
    # fix's own sensitivity to them: an even field, it moves every fix; tan_var, the lattice
    # fix's bound for it, is not added again)
    res = polish(
        fr.plane,
        fr.pattern,
        camera.screen_response,
        fix.pose,
        distortion=camera.lens_terms,
        tangential_sigma=camera.lens.tangential_sigma,
    )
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
        why = (
            f"the image model and the lattice fix disagree by ({1e6 * d[0]:.1f}, {1e6 * d[1]:.1f}) nm, more "
            f"than {POLISH_AGREEMENT_SIGMAS:g} sigma: the camera's screen response or its lens does not "
            "match camera.json (recalibrate it, the lens's distortion included)"
        )
        return no_fix(
            why,
            method=fix.method,
            diagnostics=_with_polish(fix.diagnostics, f"not polished: {why}", res.chi2_reduced, clock, t0),
        )
    cov = res.covariance.copy()
    cov[3, 3] += budget.lens_scale_variance * res.pose.scale_mm_per_px**2
    cov[0, 0] += budget.position_variance_mm2
    cov[1, 1] += budget.position_variance_mm2
    return Fix(
        "ok",
        "",
        res.pose.x_mm,
        res.pose.y_mm,
        res.pose.theta_rad,
        res.pose.scale_mm_per_px,
        cov,
        method=fix.method,
        source="model",
        diagnostics=_with_polish(fix.diagnostics, res.message, res.chi2_reduced, clock, t0),
    )


def _with_polish(diag: Diagnostics, message: str, chi2: float, clock: _Clock, t0: float) -> Diagnostics:
    t1 = time.perf_counter()
    laps = list(clock.times) + [("polish", 1e3 * (t1 - t0)), ("total", 1e3 * (t1 - clock.t_start))]
    return replace(diag, polish=message, polish_chi2_reduced=float(chi2), timings_ms=tuple(laps))


def _diag(
    fr: _Frame,
    lat,
    edges,
    fit,
    clock: _Clock,
    cmf=(math.nan, math.nan),
    agreement=math.nan,
    *,
    bend=math.nan,
    keystone=(math.nan, math.nan),
) -> Diagnostics:
    times = list(clock.times) + [("total", 1e3 * (time.perf_counter() - clock.t_start))]
    pattern, shape_hw, tracked, saturated = fr.pattern, fr.plane.shape, fr.tracked, fr.saturated
    marker = False
    if fit is not None and math.isfinite(fit.x_mm):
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
        readout_motion_px=(math.nan, math.nan)
        if lat is None or not lat.rolling_shutter
        else tuple(lat.readout_motion_px),
        readout_corrected=bool(lat is not None and lat.readout_corrected),
        readout_speed_change_px=(math.nan, math.nan)
        if lat is None or not lat.readout_corrected or shape_hw is None
        else tuple(float(a) * shape_hw[0] ** 2 for a in lat.readout_acceleration_per_px),
        readout_accel_corrected=bool(lat is not None and lat.readout_accel_corrected),
        coarse_minus_fine_um=(1e3 * cmf[0], 1e3 * cmf[1]),
        marker_in_view=marker,
        mask_agreement=float(agreement),
        saturated_fraction=float(saturated),
        tracked=bool(tracked),
        timings_ms=tuple(times),
    )
