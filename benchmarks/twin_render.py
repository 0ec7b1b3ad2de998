"""Benchmark of the digital twin: speed, integration accuracy, the alternatives, the CRLB.

Run:  .venv/bin/python benchmarks/twin_render.py [--quick] [--no-images]

Writes the ``twin`` section of docs/performance.md and (unless --no-images) the figures
docs/img/twin-*.png used by docs/twin.md and the README.

What is measured (all in this one process, single thread as far as numpy allows):

* render time per frame for the rigs, as a ratio to one cv2.GaussianBlur 5 x 5 of a uint8
  frame of the same size, and to a float64 GaussianBlur with the optics' sigma;
* the residual of the pixel-area integration (n x n Gauss-Legendre nodes) against 8 x 8;
* the error of the tabulated blurred apertures against direct erf evaluation;
* two alternatives: (a) a screen-space raster oversampled q times per pitch with exact
  box pre-filter, blurred by cv2.GaussianBlur, sampled bilinearly; (b) point-sampling the
  sharp screen at the pixel centres and blurring afterwards (what aliases near axis
  alignment);
* the Cramer-Rao bound at representative views and the time to compute it.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from spiralpos.pose import Pose
from spiralpos.presets import pattern_preset, rig_preset
from spiralpos.twin import CameraModel, ScreenModel, Twin, crlb

from _report import write_section

IMG = Path(__file__).resolve().parent.parent / "docs" / "img"


# The machine this runs on is shared: wall-clock times of one process swing with the
# load of the others.  CPU time of this process (numpy runs these loops on one thread)
# is steadier, so the speed figures use it; wall time is reported beside it.
CLOCK = time.process_time


def best_time(fn, repeat: int, clock=None) -> float:
    clock = clock or CLOCK
    ts = []
    for _ in range(repeat):
        t = clock()
        fn()
        ts.append(clock() - t)
    return min(ts)


def blur_times(h: int, w: int, sigma: float, repeat: int = 50) -> tuple[float, float]:
    u8 = np.random.default_rng(0).integers(0, 256, (h, w), dtype=np.uint8)
    f64 = u8.astype(np.float64)
    t5 = best_time(lambda: cv2.GaussianBlur(u8, (5, 5), 0), repeat)
    tg = best_time(lambda: cv2.GaussianBlur(f64, (0, 0), sigma), max(5, repeat // 5))
    return t5, tg


# -- speed --------------------------------------------------------------------------------
def bench_speed(quick: bool) -> str:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(1)
    rows = [
        "| rig | frame | render, CPU (ms) | render, wall (ms) | of which photons, CPU (ms) | "
        "/ GaussianBlur 5x5 u8 | / GaussianBlur float64 sigma |",
        "|---|---|---|---|---|---|---|",
    ]
    names = ["paper", "paper-colour", "low-mag"] + ([] if quick else ["machine-vision-12bit"])
    for name in names:
        rig = rig_preset(name)
        twin = rig.twin(pattern_preset("default", rig.screen))
        pose = Pose(30.1, 20.2, 0.3, rig.camera.nominal_scale_mm_per_px)
        twin.render(pose, rng)  # warm up
        rep = 2 if quick else 5
        t_all = best_time(lambda: twin.render(pose, rng), rep)
        t_wall = best_time(lambda: twin.render(pose, rng), rep, time.perf_counter)
        t_ph = best_time(lambda: twin.photons(pose), rep)
        t5, tg = blur_times(rig.camera.height_px, rig.camera.width_px, rig.camera.blur_sigma_px)
        rows.append(
            f"| {name} | {rig.camera.width_px} x {rig.camera.height_px} {rig.sensor.colour} "
            f"{rig.sensor.bit_depth}-bit | {t_all * 1e3:.0f} | {t_wall * 1e3:.0f} | {t_ph * 1e3:.0f} | "
            f"{t_all / t5:.0f} | {t_all / tg:.1f} |"
        )
    # the options that cost extra
    base = rig_preset("paper")
    pat = pattern_preset()
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    extra = ["", "| paper rig with | render, CPU (ms) |", "|---|---|"]
    tw2 = Twin(pat, screen=base.screen_model, camera=base.camera, sensor=base.sensor, threads=2)
    tw2.render(pose, rng)
    t2 = best_time(lambda: tw2.render(pose, rng), 2 if quick else 3, time.perf_counter)
    extra.append(f"| threads = 2 (wall time; CPU time adds over threads) | {t2 * 1e3:.0f} |")
    gl = "gauss-legendre"
    for label, cam in (
        ("pixel_integration = gaussian-corrected (default)", CameraModel()),
        ("pixel_integration = gaussian", CameraModel(pixel_integration="gaussian")),
        ("gauss-legendre, 1 x 1 nodes", CameraModel(pixel_integration=gl, samples_per_px=1)),
        ("gauss-legendre, 2 x 2 nodes", CameraModel(pixel_integration=gl, samples_per_px=2)),
        ("gauss-legendre, 3 x 3 nodes", CameraModel(pixel_integration=gl, samples_per_px=3)),
        ("k1 = 0.02 distortion", CameraModel(k1=0.02)),
        ("defocus radius 3 px", CameraModel(defocus_radius_px=3.0)),
        ("vignetting 0.2", CameraModel(vignetting=0.2)),
    ):
        tw = Twin(pat, screen=base.screen_model, camera=cam, sensor=base.sensor)
        tw.render(pose, rng)
        extra.append(f"| {label} | {best_time(lambda: tw.render(pose, rng), 2 if quick else 3) * 1e3:.0f} |")
    return "\n".join(rows + extra)


# -- accuracy -----------------------------------------------------------------------------
def bench_integration(quick: bool) -> str:
    pat = pattern_preset()
    poses = [Pose(30.1, 20.2, 0.3, 0.0052), Pose(50.3, 30.7, 1.1, 0.0052), Pose(44.2, 24.9, 0.0, 0.0052)]
    if quick:
        poses = poses[:1]
    sigmas = (0.5, 1.0, 1.5, 2.5)
    rows = [
        "| blur sigma (px) | Gauss-Legendre 1 x 1 | 2 x 2 | 3 x 3 | 4 x 4 | gaussian (1 node) | "
        "gaussian-corrected (1 node, default) |",
        "|---|---|---|---|---|---|---|",
    ]
    gl = "gauss-legendre"
    for sig in sigmas:
        worst = np.zeros(6)
        for pose in poses:
            ref = Twin(
                pat,
                camera=CameraModel(
                    width_px=96, height_px=72, blur_sigma_px=sig, pixel_integration=gl, samples_per_px=8
                ),
            ).photons(pose)
            for k, n in enumerate((1, 2, 3, 4)):
                got = Twin(
                    pat,
                    camera=CameraModel(
                        width_px=96, height_px=72, blur_sigma_px=sig, pixel_integration=gl, samples_per_px=n
                    ),
                ).photons(pose)
                worst[k] = max(worst[k], np.abs(got - ref).max() / np.ptp(ref))
            for k, mode in ((4, "gaussian"), (5, "gaussian-corrected")):
                got = Twin(
                    pat, camera=CameraModel(width_px=96, height_px=72, blur_sigma_px=sig, pixel_integration=mode)
                ).photons(pose)
                worst[k] = max(worst[k], np.abs(got - ref).max() / np.ptp(ref))
        rows.append(f"| {sig} | " + " | ".join(f"{v:.1e}" for v in worst) + " |")
    return "\n".join(rows)


def direct_field(twin: Twin, pose: Pose, rows, cols, nodes: int) -> np.ndarray:
    """The blurred, pixel-integrated emission by direct erf evaluation (no tables)."""
    from scipy.special import ndtr

    cam = twin.camera
    p = twin.pitch_mm
    sig = cam.blur_sigma_px * pose.scale_mm_per_px / p
    w = twin.sensor.primary_weights(0)
    ox = [(lo, hi, twin.screen.opening_weight(c, w)) for lo, hi, c in twin.screen.x_openings()]
    ly, hy = twin.screen.y_opening()
    light = np.pad(twin._light, 4)
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    xg, wg = (xg + 1) / 2, wg / 2
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    k = pose.scale_mm_per_px / p
    out = np.zeros((rows.size, cols.size))
    for a, wa in zip(xg, wg):
        for b, wb in zip(xg, wg):
            du = (cols + a - cam.width_px / 2)[None, :]
            dv = (rows + b - cam.height_px / 2)[:, None]
            tx = pose.x_mm / p + k * (c * du - s * dv)
            ty = pose.y_mm / p + k * (s * du + c * dv)
            j0 = np.floor(tx).astype(int)
            i0 = np.floor(ty).astype(int)
            tot = 0.0
            for di in (-1, 0, 1):
                fy = ty - (i0 + di)
                bv = ndtr((fy - ly) / sig) - ndtr((fy - hy) / sig)
                for dj in (-1, 0, 1):
                    fx = tx - (j0 + dj)
                    av = sum(wt * (ndtr((fx - lo) / sig) - ndtr((fx - hi) / sig)) for lo, hi, wt in ox)
                    tot = tot + light[i0 + di + 4, j0 + dj + 4] * av * bv
            out += wa * wb * tot
    return out


def bench_tables() -> str:
    pat = pattern_preset()
    lines = ["| blur sigma (px) | max error of the tables / contrast |", "|---|---|"]
    for sig in (0.5, 1.5, 3.0):
        twin = Twin(
            pat,
            camera=CameraModel(
                width_px=128, height_px=96, blur_sigma_px=sig, pixel_integration="gauss-legendre", samples_per_px=2
            ),
        )
        pose = Pose(30.1, 20.2, 0.3, 0.0052)
        rows, cols = np.arange(96.0), np.arange(128.0)
        got = twin._field(pose, rows, cols, 0)
        ref = direct_field(twin, pose, rows, cols, 2)
        lines.append(f"| {sig} | {np.abs(got - ref).max() / np.ptp(ref):.1e} |")
    return "\n".join(lines)


# -- alternatives -------------------------------------------------------------------------
def raster_render(twin: Twin, pose: Pose, q: int) -> np.ndarray:
    """Screen-space raster, q cells per pitch, exact box pre-filter, GaussianBlur, bilinear."""
    cam = twin.camera
    p = twin.pitch_mm
    h = 1.0 / q  # cell size, pitch units
    w = twin.sensor.primary_weights(0)

    def coverage(openings):
        cells = np.arange(q) * h
        cov = np.zeros(q)
        for lo, hi, wt in openings:
            cov += wt * np.clip(np.minimum(cells + h, hi) - np.maximum(cells, lo), 0, None) / h
        return cov

    ax = coverage([(lo, hi, twin.screen.opening_weight(c, w)) for lo, hi, c in twin.screen.x_openings()])
    ay = coverage([(*twin.screen.y_opening(), 1.0)])
    corners = np.array([[0, 0], [cam.width_px, 0], [0, cam.height_px], [cam.width_px, cam.height_px]], float)
    from spiralpos.pose import camera_to_screen_mm

    xy = camera_to_screen_mm(pose, corners, cam.shape_hw) / p
    sig = cam.blur_sigma_px * pose.scale_mm_per_px / p
    m = 6 * sig + 1
    j0, j1 = int(math.floor(xy[:, 0].min() - m)), int(math.ceil(xy[:, 0].max() + m))
    i0, i1 = int(math.floor(xy[:, 1].min() - m)), int(math.ceil(xy[:, 1].max() + m))
    light = np.pad(
        twin._light,
        ((max(0, -i0), max(0, i1 - twin._light.shape[0])), (max(0, -j0), max(0, j1 - twin._light.shape[1]))),
    )
    oi, oj = max(0, -i0), max(0, -j0)
    block = light[i0 + oi : i1 + oi, j0 + oj : j1 + oj]
    field = np.kron(block, np.outer(ay, ax))
    # the cell box already blurs by variance h^2 / 12: take it off the Gaussian
    sig_cells = math.sqrt(max(sig * sig - h * h / 12, 1e-12)) / h
    field = cv2.GaussianBlur(field, (0, 0), sig_cells, borderType=cv2.BORDER_CONSTANT)
    nodes, wts = np.polynomial.legendre.leggauss(cam.samples_per_px)
    nodes, wts = (nodes + 1) / 2, wts / 2
    c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
    k = pose.scale_mm_per_px / p
    out = np.zeros(cam.shape_hw)
    cols, rows = np.arange(cam.width_px, dtype=float), np.arange(cam.height_px, dtype=float)
    for a, wa in zip(nodes, wts):
        for b, wb in zip(nodes, wts):
            du = (cols + a - cam.width_px / 2)[None, :]
            dv = (rows + b - cam.height_px / 2)[:, None]
            gx = (pose.x_mm / p + k * (c * du - s * dv) - j0) * q - 0.5
            gy = (pose.y_mm / p + k * (s * du + c * dv) - i0) * q - 0.5
            x0 = np.floor(gx).astype(np.intp)
            y0 = np.floor(gy).astype(np.intp)
            fx, fy = gx - x0, gy - y0
            v = (
                field[y0, x0] * (1 - fx) * (1 - fy)
                + field[y0, x0 + 1] * fx * (1 - fy)
                + field[y0 + 1, x0] * (1 - fx) * fy
                + field[y0 + 1, x0 + 1] * fx * fy
            )
            out += wa * wb * v
    return out


def sample_then_blur(twin: Twin, pose: Pose) -> np.ndarray:
    """Point-sample the sharp emission at pixel centres, then blur: the naive renderer."""
    sharp = Twin(
        twin.pattern,
        screen=twin.screen,
        camera=CameraModel(
            width_px=twin.camera.width_px,
            height_px=twin.camera.height_px,
            blur_sigma_px=0.0,
            pixel_integration="gauss-legendre",
            samples_per_px=1,
        ),
        sensor=twin.sensor,
    )
    img = sharp._field(
        pose, np.arange(twin.camera.height_px, dtype=float), np.arange(twin.camera.width_px, dtype=float), 0
    )
    return cv2.GaussianBlur(img, (0, 0), twin.camera.blur_sigma_px, borderType=cv2.BORDER_REFLECT)


def bench_alternatives(quick: bool) -> str:
    pat = pattern_preset()
    size = (640, 512) if quick else (1280, 1024)
    cam = CameraModel(width_px=size[0], height_px=size[1])
    twin = Twin(pat, camera=cam)
    gl2 = Twin(pat, camera=CameraModel(width_px=size[0], height_px=size[1], pixel_integration="gauss-legendre"))
    ref_twin = Twin(
        pat,
        camera=CameraModel(width_px=size[0], height_px=size[1], pixel_integration="gauss-legendre", samples_per_px=4),
    )
    e0 = twin.sensor.exposure_photons_per_px
    lines = [
        f"Frame {size[0]} x {size[1]}, paper rig optics (sigma 1.5 px); the raster and the naive "
        "renderer sample with 2 x 2 nodes; error = max |difference| / contrast against this renderer "
        "with 4 x 4 Gauss-Legendre nodes (itself within 3e-7 of exact).",
        "",
        "| renderer | view | CPU time (ms) | max error / contrast | RMS error / contrast |",
        "|---|---|---|---|---|",
    ]
    for pose in (Pose(30.1, 20.2, 0.3, 0.0052), Pose(30.1, 20.2, 0.004, 0.0052)):
        ref = ref_twin.photons(pose) / e0
        con = np.ptp(ref)
        view = f"theta = {pose.theta_rad} rad"

        def row(label, fn, rep):
            t = best_time(fn, rep)
            got = fn()
            d = got - ref
            lines.append(
                f"| {label} | {view} | {t * 1e3:.0f} | {np.abs(d).max() / con:.1e} | "
                f"{np.sqrt(np.mean(d * d)) / con:.1e} |"
            )

        row("this twin, default (gaussian-corrected)", lambda: twin.photons(pose) / e0, 2)
        row("this twin, 2 x 2 Gauss-Legendre nodes", lambda: gl2.photons(pose) / e0, 2)
        for q in (15, 30) if quick else (15, 30, 45):
            row(
                f"screen raster q = {q} per pitch + GaussianBlur + bilinear",
                lambda q=q: raster_render(twin, pose, q),
                1,
            )
        row("point-sample sharp, then GaussianBlur", lambda: sample_then_blur(twin, pose), 1)
    return "\n".join(lines)


# -- CRLB ---------------------------------------------------------------------------------
def bench_crlb(quick: bool) -> str:
    pat = pattern_preset()
    lines = [
        "| rig | view | sigma x (nm) | sigma y (nm) | sigma theta (urad) | sigma scale (ppm) | time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    views = [
        ("mid-screen", Pose(30.1, 20.2, 0.3, 0.0052)),
        ("near the centre", Pose(44.5, 25.3, 1.2, 0.0052)),
        ("axis-aligned", Pose(60.0, 15.0, 0.0, 0.0052)),
    ]
    rigs = ["paper"] + ([] if quick else ["paper-colour", "low-mag"])
    for name in rigs:
        rig = rig_preset(name)
        twin = Twin(pat, screen=rig.screen_model, camera=rig.camera, sensor=rig.sensor)
        for label, pose in views if name == "paper" else views[:1]:
            pose = Pose(pose.x_mm, pose.y_mm, pose.theta_rad, rig.camera.nominal_scale_mm_per_px)
            t = time.perf_counter()
            b = crlb(twin, pose, parameters=("x_mm", "y_mm", "theta_rad", "scale_mm_per_px"))
            dt = time.perf_counter() - t
            sg = b.sigma
            lines.append(
                f"| {name} | {label} | {sg['x_mm'] * 1e6:.2f} | {sg['y_mm'] * 1e6:.2f} | "
                f"{sg['theta_rad'] * 1e6:.3f} | {sg['scale_mm_per_px'] / pose.scale_mm_per_px * 1e6:.3f} | "
                f"{dt:.1f} |"
            )
    return "\n".join(lines)


# -- figures ------------------------------------------------------------------------------
def write_images() -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    IMG.mkdir(parents=True, exist_ok=True)
    pat = pattern_preset()
    rng = np.random.default_rng(2020)
    written = []
    # the README frame: colour camera, a little vignetting and backlight fall-off, an arm
    # crossing the view, the lattice and its sub-pixels visible
    rig = rig_preset("paper-colour")
    twin = Twin(
        pat,
        screen=ScreenModel(backlight_falloff=0.05),
        camera=CameraModel(vignetting=0.18, blur_sigma_px=1.5, k1=0.004),
        # exposed like a camera's auto-exposure would: the brightest 2 % of pixels clip
        sensor=dataclasses.replace(rig.sensor, exposure_photons_per_px=22000.0),
    )
    r = twin.render(Pose(41.3, 23.1, 0.42, rig.camera.nominal_scale_mm_per_px), rng)
    cv2.imwrite(str(IMG / "twin-frame.png"), r.image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    written.append("twin-frame.png")
    # mono frame of the default rig, and close-ups
    mono = rig_preset("paper").twin(pat)
    rm = mono.render(Pose(30.1, 20.2, 0.3, 0.0052), rng)
    cv2.imwrite(str(IMG / "twin-frame-mono.png"), rm.image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    written.append("twin-frame-mono.png")
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
    crop = (slice(430, 530), slice(560, 690))
    axes[0].imshow(rm.image[crop], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    axes[0].set_title("mono sensor (noisy, 8-bit)")
    axes[1].imshow(rm.clean[crop], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    axes[1].set_title("noise-free expectation")
    axes[2].imshow(cv2.cvtColor(r.image[430:530, 560:690], cv2.COLOR_BGR2RGB), interpolation="nearest")
    axes[2].set_title("Bayer sensor, demosaiced")
    for a in axes:
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle("100 x 130 camera pixels (0.52 x 0.68 mm): LCD pixels, RGB stripes, black matrix, an arm")
    fig.tight_layout()
    fig.savefig(IMG / "twin-closeup.png", dpi=110)
    plt.close(fig)
    written.append("twin-closeup.png")
    # the rigs side by side
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    for a, name in zip(axes, ("paper", "paper-colour", "monitor-4k-27", "low-mag")):
        rg = rig_preset(name)
        tw = rg.twin(pat if rg.screen == pat.screen else None)
        cx, cy = tw.pattern.design.centre_mm
        img = tw.render(Pose(cx - 12.0, cy - 6.0, 0.3, rg.camera.nominal_scale_mm_per_px), rng).image
        a.imshow(
            cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img.ndim == 3 else img, cmap="gray", vmin=0, vmax=rg.sensor.max_dn
        )
        a.set_title(f"{name}\n{rg.camera.nominal_scale_mm_per_px * 1e3:.2f} um/px", fontsize=9)
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(IMG / "twin-rigs.png", dpi=90)
    plt.close(fig)
    written.append("twin-rigs.png")
    # the sampling order: exact vs point-sample-then-blur near axis alignment
    pose = Pose(30.1, 20.2, 0.004, 0.0052)
    small = Twin(pat, camera=CameraModel(width_px=400, height_px=300))
    exact = small.photons(pose) / small.sensor.exposure_photons_per_px
    naive = sample_then_blur(small, pose)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    im = axes[0].imshow(exact, cmap="gray")
    axes[0].set_title("blur, then pixel area integral (this twin)")
    plt.colorbar(im, ax=axes[0], fraction=0.035)
    im = axes[1].imshow((naive - exact) / np.ptp(exact), cmap="RdBu_r", vmin=-0.1, vmax=0.1)
    axes[1].set_title("point-sample, then blur: minus exact (/ contrast)")
    plt.colorbar(im, ax=axes[1], fraction=0.035)
    for a in axes:
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle("theta = 4 mrad: the naive order aliases the lattice into moire bands")
    fig.tight_layout()
    fig.savefig(IMG / "twin-aliasing.png", dpi=90)
    plt.close(fig)
    written.append("twin-aliasing.png")
    return written


def crlb_map(quick: bool) -> tuple[str, str]:
    """The bound over a grid of views across the screen; a figure and a summary line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pat = pattern_preset()
    twin = Twin(pat)
    nx, ny = (6, 4) if quick else (14, 8)
    xs = np.linspace(0.0, pat.screen.width_mm, nx)
    ys = np.linspace(0.0, pat.screen.height_mm, ny)
    sx = np.zeros((ny, nx))
    sy = np.zeros((ny, nx))
    for a, y in enumerate(ys):
        for b, x in enumerate(xs):
            r = crlb(twin, Pose(float(x), float(y), 0.3, 0.0052), parameters=("x_mm", "y_mm", "theta_rad"))
            sx[a, b], sy[a, b] = r.sigma["x_mm"] * 1e6, r.sigma["y_mm"] * 1e6
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
    for ax, val, name in ((axes[0], sx, "x"), (axes[1], sy, "y")):
        im = ax.imshow(
            val,
            extent=(xs[0], xs[-1], ys[-1], ys[0]),
            cmap="viridis",
            vmin=0,
            vmax=float(np.percentile(np.r_[sx.ravel(), sy.ravel()], 90)),
            interpolation="nearest",
        )
        ax.set_title(f"CRLB sigma {name} (nm) of a view centred here, theta 0.3 rad", fontsize=10)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        plt.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    fig.savefig(IMG / "twin-crlb-map.png", dpi=90)
    plt.close(fig)
    inner = (slice(1, -1), slice(1, -1))
    line = (
        f"Over a {nx} x {ny} grid of views across the screen (theta 0.3 rad; the border views "
        f"are half off the screen): sigma x {np.median(sx[inner]):.2f} nm median "
        f"({sx[inner].min():.2f} .. {sx[inner].max():.2f}) and sigma y {np.median(sy[inner]):.2f} nm "
        f"({sy[inner].min():.2f} .. {sy[inner].max():.2f}) for the inner views; on the border "
        f"up to {sx.max():.2f} / {sy.max():.2f} nm. Figure `docs/img/twin-crlb-map.png`."
    )
    return line, "twin-crlb-map.png"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run")
    ap.add_argument("--no-images", action="store_true", help="do not rewrite docs/img/twin-*.png")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    import os

    load0 = os.getloadavg()[0]
    speed = bench_speed(args.quick)
    load1 = os.getloadavg()[0]
    parts = [
        "## Digital twin (`benchmarks/twin_render.py`" + (" --quick" if args.quick else "") + ")",
        "",
        "### Render time",
        "",
        "One frame, noise and demosaicing included; best of several runs. The "
        "ratios divide by one OpenCV GaussianBlur of a frame of the same size measured in the same "
        "process (5 x 5 on uint8, and float64 with the optics' sigma), both in CPU time of this process. "
        f"Load average during the timing: {load0:.1f} at the start, {load1:.1f} at the end, on "
        f"{os.cpu_count()} logical cores (a load above the core count slows both sides of the "
        "ratios, not always equally).",
        "",
        speed,
        "",
        "### Pixel-area integration: residual against 8 x 8 Gauss-Legendre nodes",
        "",
        "Max |error| / local contrast over a 96 x 72 frame of the default pattern"
        + (" (one view)." if args.quick else " (worst of three views, one axis-aligned)."),
        "",
        bench_integration(args.quick),
        "",
        "### Tabulated blurred apertures against direct erf evaluation",
        "",
        bench_tables(),
        "",
        "### Alternatives",
        "",
        bench_alternatives(args.quick),
        "",
        "### Cramer-Rao bound (x, y, theta and scale jointly)",
        "",
        bench_crlb(args.quick),
    ]
    if not args.no_images:
        line, name = crlb_map(args.quick)
        parts += [
            "",
            line,
            "",
            "Figures written: " + ", ".join(f"`docs/img/{n}`" for n in write_images() + [name]) + ".",
        ]
    parts += ["", f"Benchmark run time {time.perf_counter() - t0:.0f} s."]
    path = write_section("twin", "\n".join(parts))
    print("\n".join(parts))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
