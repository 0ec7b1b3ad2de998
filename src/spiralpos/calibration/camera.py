"""The whole camera calibrated from frames at known poses: :func:`calibrate_camera`.

The lattice offset.  The fine position comes from the phase of the LCD lattice, which
marks the centroid of each LCD pixel's light *as this camera sees it*.  With RGB stripes
and a sensor that weighs the three primaries unequally (a mono sensor, say 0.9 / 1 / 0.7),
that centroid sits off the pixel centre by a fraction of the pitch (about 2 um): a fixed
property of the screen-camera pair, calibrated once (:func:`calibrate_lattice_offset`, on
frames at known positions) and stored in camera.json.  :func:`calibrate_camera` also
fits the lens and the tilt (:mod:`.lens`), the harmonics' depth, and with
``screen_response=True`` the polish's image model (:mod:`spiralpos.locator.models.screen_response`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..errors import SpiralposError
from ..locator.frontend import extract_plane
from ..locator.fusion import axis_amplitudes, axis_phases
from ..locator.lattice.core import HARMONICS
from ..locator.lattice.lens import correct_lattice
from ..locator.lattice.readout import chosen_lattice
from ..locator.models.camera import CameraInfo
from .lens import DistortionFit, calibrate_distortion, frame_lattice, significant
from .screen_response import ResponseCalibration, calibrate_screen_response

__all__ = ["calibrate_camera", "fit_camera", "CameraCalibration", "CalibrationReport", "calibrate_lattice_offset"]


def calibrate_lattice_offset(fixes, true_xy_mm, pitch_mm: float):
    """Lattice offset from fixes at known positions.

    Parameters
    ----------
    fixes : sequence of Fix
        Fixes made with a zero lattice offset.
    true_xy_mm : array (n, 2)
        True positions of those frames (from a reference: a twin, an interferometer).
    pitch_mm : float
        LCD pitch.

    Returns
    -------
    (offset_mm (2,), sigma_mm (2,))
        Mean of true minus measured, wrapped to +-pitch/2, and its standard error.
    """
    ok = [i for i, f in enumerate(fixes) if f.ok]
    if len(ok) < 2:
        raise SpiralposError("calibrate_lattice_offset: need at least two ok fixes")
    meas = np.array([[fixes[i].x_mm, fixes[i].y_mm] for i in ok])
    true = np.asarray(true_xy_mm, float)[ok]
    d = true - meas
    d = (d + pitch_mm / 2) % pitch_mm - pitch_mm / 2
    return d.mean(axis=0), d.std(axis=0, ddof=1) / math.sqrt(len(ok))


def _covariance(c):
    """A fitted 2 x 2 covariance as camera.json keeps it (symmetrised; NaN -> 0)."""
    c = np.nan_to_num(np.asarray(c, float))
    c = 0.5 * (c + c.T)
    return tuple(tuple(float(v) for v in r) for r in c)


@dataclass(frozen=True)
class CalibrationReport:
    """What :func:`fit_camera` fitted, why, and how well.

    Attributes
    ----------
    frames : int
        Frames given.
    frames_used : tuple of int
        Indices of the frames whose lattice was resolved (the offsets' data).
    offset_residuals_mm : ndarray, shape (len(frames_used), 2, 3)
        Each used frame's lattice offset minus the calibrated one, per axis (x, y) and
        harmonic (1, 2, 3), mm (on the circle of period p / m); NaN where a harmonic is not
        seen.
    offset_inliers : ndarray of bool, same shape
        Whether that residual entered the mean (outliers beyond 5 robust sigmas did not).
    lens : DistortionFit or None
        The lens's fit (:func:`~spiralpos.calibration.lens.calibrate_distortion`); None if
        not asked for.
    screen_response : ResponseCalibration or None
        The screen response's fit; None if not asked for.
    fitted : tuple of str
        One line per part of the model: what was fitted, what was kept and why.
    """

    frames: int
    frames_used: tuple[int, ...]
    offset_residuals_mm: np.ndarray
    offset_inliers: np.ndarray
    lens: DistortionFit | None
    screen_response: ResponseCalibration | None
    fitted: tuple[str, ...]

    def offset_rms_nm(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """RMS of the inlying residuals per axis and harmonic ((x1, x2, x3), (y1, y2, y3)), nm."""
        out = []
        for ax in range(2):
            row = []
            for j in range(self.offset_residuals_mm.shape[2]):
                r = self.offset_residuals_mm[:, ax, j][self.offset_inliers[:, ax, j]]
                row.append(float(1e6 * np.sqrt(np.mean(r**2))) if r.size else math.nan)
            out.append(tuple(row))
        return tuple(out)

    def summary(self) -> str:
        """A few lines for a person: the parts fitted and the offsets' scatter."""
        rms = self.offset_rms_nm()
        lines = [f"camera calibration: {len(self.frames_used)} of {self.frames} frames used"]
        lines += [f"  {s}" for s in self.fitted]
        lines.append(
            "  offset residuals RMS, nm: x "
            + " / ".join(f"{v:.2f}" for v in rms[0])
            + ", y "
            + " / ".join(f"{v:.2f}" for v in rms[1])
            + " (harmonics 1 / 2 / 3)"
        )
        return "\n".join(lines)


@dataclass(frozen=True)
class CameraCalibration:
    """:func:`fit_camera`'s result: the model and the report of its fit."""

    camera: CameraInfo
    report: CalibrationReport


def calibrate_camera(
    frames,
    poses,
    pattern,
    camera: CameraInfo | None = None,
    *,
    screen_response: bool = False,
    response_step: int = 3,
    vignetting: bool = True,
    distortion: bool = True,
) -> CameraInfo:
    """The camera model alone: :func:`fit_camera`'s ``camera`` (the same parameters).

    Parameters
    ----------
    frames : sequence of ndarray
        Camera frames of lit, lattice-resolved views, DN.
    poses : sequence of Pose
        Their true poses (mm, rad, mm / px).
    pattern : Pattern
        The pattern on the screen.
    camera : CameraInfo, optional
        The camera's other settings (kept).
    screen_response : bool
        Also fit the screen response (the polish's image model) to the frames.
    response_step : int
        That fit reads every ``response_step``-th row and column of each frame, px.
    vignetting : bool
        That fit also takes the lens's vignetting.
    distortion : bool
        First fit the lens's distortion and the view's projection to the frames' lattice.

    Returns
    -------
    CameraInfo
        ``camera`` with the calibration set.

    Raises
    ------
    SpiralposError
        As :func:`fit_camera`.
    """
    return fit_camera(
        frames,
        poses,
        pattern,
        camera,
        screen_response=screen_response,
        response_step=response_step,
        vignetting=vignetting,
        distortion=distortion,
    ).camera


def _fit_lens(cam: CameraInfo, frames, pattern, fitted: list[str]) -> tuple[CameraInfo, DistortionFit]:
    """The lens and the projection fitted to the frames' lattice (no poses needed); each part
    kept where the frames show it.  One line per part appended to ``fitted``."""
    fit = calibrate_distortion(frames, pattern, replace(cam, readout=replace(cam.readout, rolling_shutter=False)))
    if not fit.success:
        fitted.append(f"lens: fit failed ({fit.message}): the given camera's lens kept")
    if fit.success:
        seen = fit.significant
        c_sig = max(fit.sigma_centre_px) if seen and all(math.isfinite(v) for v in fit.sigma_centre_px) else 0.0
        cam = replace(
            cam,
            lens=replace(
                cam.lens,
                k1=fit.k1 if seen else 0.0,
                k2=fit.k2 if seen else 0.0,
                centre_px=fit.centre_px if seen else (0.0, 0.0),
                centre_sigma_px=c_sig,
                covariance=_covariance(fit.covariance) if seen else ((0.0, 0.0), (0.0, 0.0)),
                tangential=fit.tangential,
                tangential_sigma=fit.tangential_sigma,
            ),
        )
        # the view's projection (a tilted camera), each part where the frames show it
        st, ks = fit.stretch_significant, fit.keystone_significant
        sg = fit.projection_sigma
        cam = replace(
            cam,
            projection=replace(
                cam.projection,
                stretch=fit.stretch if st else (0.0, 0.0),
                keystone_per_px=fit.keystone_per_px if ks else (0.0, 0.0),
                sigma=(sg[0] if st else 0.0, sg[1] if st else 0.0, sg[2] if ks else 0.0, sg[3] if ks else 0.0),
            ),
        )
        fitted.append(
            f"lens: k1 = {cam.lens.k1:.3g}, k2 = {cam.lens.k2:.3g}, centre "
            f"{cam.lens.centre_px} px, p1, p2 = {cam.lens.tangential} "
            + ("(beyond chance: kept)" if seen else "(not beyond chance: zero)")
        )
        fitted.append(
            f"projection: stretch {'kept' if st else 'not beyond chance: zero'}, keystone "
            f"{'kept' if ks else 'not beyond chance: zero'} ({fit.frames} frames)"
        )
    return cam, fit


def _fit_response(
    cam: CameraInfo, frames, poses, pattern, fitted: list[str], *, refine: bool, step: int, vignetting: bool
) -> tuple[CameraInfo, ResponseCalibration]:
    """The screen response fitted to every ``step``-th pixel of the frames at known poses;
    with ``refine`` the lens refined on the pixels too.  Raises if the fit fails."""
    cal = calibrate_screen_response(
        [np.asarray(f) for f in frames],
        poses,
        pattern,
        step=step,
        vignetting=vignetting,
        distortion=cam.lens_terms,
        fit_distortion=refine,
    )
    if not cal.success:
        raise SpiralposError(f"calibrate_camera: screen response: {cal.message}")
    fitted.append(
        f"screen response: fitted to {cal.pixels} pixels, reduced chi2 {cal.chi2_reduced:.3f}"
        + ("; the lens refined on the pixels" if refine else "")
    )
    if refine:
        seen = significant(cal.distortion, cal.distortion_covariance)
        k = cal.distortion if seen else (0.0, 0.0)
        cam = replace(
            cam,
            lens=replace(
                cam.lens,
                k1=k[0],
                k2=k[1],
                centre_px=cam.lens.centre_px if seen else (0.0, 0.0),
                centre_sigma_px=cam.lens.centre_sigma_px if seen else 0.0,
                covariance=_covariance(cal.distortion_covariance) if seen else ((0.0, 0.0), (0.0, 0.0)),
            ),
        )
        if np.all(np.isfinite(cal.tangential_covariance)):
            # the tangential terms refined on the pixels too (the tiles found them)
            cam = replace(
                cam,
                lens=replace(
                    cam.lens,
                    tangential=tuple(cal.tangential),
                    tangential_sigma=tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(cal.tangential_covariance)),
                ),
            )
    return cam, cal


def _frame_offsets(cam: CameraInfo, frames, poses, pattern) -> tuple[list, list, list, list]:
    """Each frame's lattice offset (per axis and harmonic, an angle on the circle of period
    p / m), its noise variance (mm^2) and depth; and the indices of the frames used."""
    p = pattern.screen.pitch_mm
    rows, noise_var, depth, used = [], [], [], []
    for index, (frame, pose) in enumerate(zip(frames, poses)):
        plane = extract_plane(np.asarray(frame), cam.colour)
        found = frame_lattice(plane, pattern, cam)
        if found is None or not found[0].success:
            continue
        lat, e, _ = found
        if cam.distorted or cam.projected:
            lat = correct_lattice(
                lat,
                e.lit_weight,
                e.decimation,
                plane.shape,
                cam.lens.k1,
                cam.lens.k2,
                centre=cam.lens.centre_px,
                stretch=cam.projection.stretch,
                keystone_per_px=cam.projection.keystone_per_px,
                tangential=cam.lens.tangential,
            )
        if cam.readout.rolling_shutter:
            # the lattice the fixes will rest on: for these still frames mostly the square one

            lat = chosen_lattice(lat, plane.shape)
        phx, vx, phy, vy, _ = axis_phases(lat, pose.theta_rad)
        depth.append(np.array(axis_amplitudes(lat, pose.theta_rad)) / lat.lit_level_dn)
        row, nv = [], []
        for ph, var, true in ((phx, vx, pose.x_mm), (phy, vy, pose.y_mm)):
            for j, m in enumerate(HARMONICS):
                per_m = p / m
                xm = p * (ph[j] / (2 * math.pi) + m / 2.0) / m
                row.append(((true - xm) % per_m) * 2 * math.pi / per_m)  # angle on the circle
                nv.append((per_m / (2 * math.pi)) ** 2 * var[j])  # its noise variance, mm^2
        rows.append(row)
        noise_var.append(nv)
        used.append(index)
    if len(rows) < 2:
        raise SpiralposError("calibrate_camera: fewer than two frames with a resolved lattice")
    return rows, noise_var, depth, used


def _offset_statistics(rows, noise_var, p: float):
    """The circular mean of each harmonic's offsets (outliers out), its standard error, its
    scatter beyond the frames' noise, and each frame's residual and whether it was kept."""
    a = np.array(rows)
    nh = len(HARMONICS)
    off = np.zeros((2, nh))
    sig = np.zeros((2, nh))
    scat = np.zeros((2, nh))
    resid = np.full((len(rows), 2, nh), math.nan)
    kept = np.zeros((len(rows), 2, nh), bool)
    for ax in range(2):
        for j, m in enumerate(HARMONICS):
            ang = a[:, ax * nh + j]
            per_m = p / m
            if not np.all(np.isfinite(ang)):
                # a frame without this harmonic (beyond the Nyquist limit at its scale, as
                # the low-magnification rig's 2nd and 3rd): not calibrated, not used
                off[ax, j], sig[ax, j], scat[ax, j] = math.nan, math.inf, math.inf
                continue
            keep = np.ones(len(ang), bool)
            for _ in range(3):  # circular mean with outliers (a failed frame) left out
                z = np.mean(np.exp(1j * ang[keep]))
                dev = np.angle(np.exp(1j * (ang - np.angle(z))))
                mad = 1.4826 * np.median(np.abs(dev[keep])) + 1e-12
                keep = np.abs(dev) <= 5.0 * mad
            mean = float(np.angle(z)) % (2 * math.pi) * per_m / (2 * math.pi)
            mean = (mean + per_m / 2) % per_m - per_m / 2
            resid[:, ax, j] = dev * per_m / (2 * math.pi)
            kept[:, ax, j] = keep
            dev = dev[keep] * per_m / (2 * math.pi)
            sig[ax, j] = float(np.std(dev, ddof=1) / math.sqrt(len(dev))) if len(dev) > 1 else math.inf
            # the systematic part of the scatter: what the noise of each frame does not explain
            nvar = np.array(noise_var)[:, ax * nh + j][keep]
            nvar = nvar[np.isfinite(nvar)]
            tot = float(np.var(dev, ddof=1)) if len(dev) > 1 else math.inf
            scat[ax, j] = (
                math.sqrt(max(tot - (float(nvar.mean()) if len(nvar) else 0.0), 0.0))
                if math.isfinite(tot)
                else math.inf
            )
            off[ax, j] = mean
    return off, sig, scat, resid, kept


def fit_camera(
    frames,
    poses,
    pattern,
    camera: CameraInfo | None = None,
    *,
    screen_response: bool = False,
    response_step: int = 3,
    vignetting: bool = True,
    distortion: bool = True,
) -> CameraCalibration:
    """Calibrate the lens's distortion and the lattice offsets (all harmonics) from frames at
    known poses, with a report of the fit.

    Parameters
    ----------
    frames : sequence of ndarray
        Camera frames of lit, lattice-resolved views.
    poses : sequence of Pose
        Their true poses (a reference measurement, or the twin's truth).
    pattern : Pattern
    camera : CameraInfo, optional
        The camera's other settings (kept).
    screen_response : bool
        Also fit the screen response (the polish's image model) to the frames (mono
        frames only; keyword only).  A poor fit raises: the caller asked for it.
    response_step : int
        That fit reads every ``response_step``-th row and column of each frame (keyword
        only; 3: about 80 s for 12 frames of 1.3 MP on one core).
    vignetting : bool
        That fit also takes the lens's vignetting (keyword only, default True; see
        :func:`~spiralpos.calibration.screen_response.calibrate_screen_response`).
    distortion : bool
        First fit the lens's radial distortion to the frames' lattice
        (:func:`~spiralpos.calibration.lens.calibrate_distortion`; keyword only, default
        True): kept where the frames show it (beyond chance), else zero; the offsets and the
        screen response are then calibrated through it.  The same fit gives the view's
        projection (a camera tilted against the screen: stretch and keystone), kept where
        significant, from 6 frames on.  False: ``camera``'s own lens and projection are kept.
        The frames are still: for a camera with ``rolling_shutter`` this fit reads their
        lattice as a global shutter's (the readout's two slopes would take up the
        projection's stretch).

    Returns
    -------
    CameraCalibration
        ``camera``: ``camera`` with ``distortion_k1`` / ``_k2``, ``lattice_offset_mm``,
        ``lattice_offset_sigma_mm`` and ``harmonic_offsets_mm`` set: for every axis and
        harmonic m the circular mean (period p / m) of the true position minus what the
        lattice phase alone says; ``report``: what was fitted and why, each frame's
        residuals (:class:`CalibrationReport`).

    Raises
    ------
    SpiralposError
        Fewer than two frames with a resolved lattice, or a failed screen-response fit
        that was asked for.
    """
    cam = camera or CameraInfo()
    fitted: list[str] = []
    lens_fit = response_fit = None
    if not distortion:
        fitted.append("lens: not fitted (distortion=False): the given camera's lens and projection kept")
    else:
        cam, lens_fit = _fit_lens(cam, frames, pattern, fitted)
    response = cam.screen_response
    if screen_response:
        # before the offsets: with a distortion seen, the pixels at known poses refine it
        # (the model the polish uses is then consistent with it), and the offsets are
        # measured through the refined lens
        cam, response_fit = _fit_response(
            cam,
            frames,
            poses,
            pattern,
            fitted,
            refine=distortion and cam.distorted,
            step=response_step,
            vignetting=vignetting,
        )
        response = response_fit.response
    p = pattern.screen.pitch_mm
    rows, noise_var, depth, used = _frame_offsets(cam, frames, poses, pattern)
    if len(rows) < 2:
        raise SpiralposError("calibrate_camera: fewer than two frames with a resolved lattice")
    off, sig, scat, resid, kept = _offset_statistics(rows, noise_var, p)
    # lattice_offset_sigma_mm (for readers of the per-harmonic field's absence): the
    # highest harmonic's; the fusion uses every harmonic's own (harmonic_offset_sigma_mm)
    # with the weight it gives that harmonic
    fitted.append(
        f"lattice offsets: harmonics {', '.join(str(m) for m in HARMONICS)} of both axes from "
        f"{len(rows)} of {len(frames)} frames (the others' lattice not resolved)"
    )
    model = replace(
        cam,
        screen_response=response,
        lattice=replace(
            cam.lattice,
            offset_mm=(float(off[0, 0]), float(off[1, 0])),
            offset_sigma_mm=(float(sig[0, -1]), float(sig[1, -1])),
            harmonic_offset_sigma_mm=tuple(tuple(float(v) for v in sig[i]) for i in range(2)),
            harmonic_offsets_mm=((float(off[0, 1]), float(off[0, 2])), (float(off[1, 1]), float(off[1, 2]))),
            scatter_mm=tuple(tuple(float(v) for v in scat[i]) for i in range(2)),
            contrast=tuple(
                tuple(float(v) if v > 0 else math.nan for v in row) for row in np.median(np.array(depth), axis=0)
            ),
        ),
    )
    report = CalibrationReport(
        frames=len(frames),
        frames_used=tuple(used),
        offset_residuals_mm=resid,
        offset_inliers=kept,
        lens=lens_fit,
        screen_response=response_fit,
        fitted=tuple(fitted),
    )
    return CameraCalibration(camera=model, report=report)
