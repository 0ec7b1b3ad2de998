"""``spiralpos locate``: camera frames to absolute poses, one JSON line per frame."""

from __future__ import annotations

import sys

METHODS = ("production", "spiral-only", "paper1", "paper2", "paper3")


def register(sub) -> None:
    p = sub.add_parser(
        "locate",
        help="locate camera frames on the screen (absolute x, y, theta)",
        description="Find where each camera frame lies on the screen: spiral fit (absolute to a "
        "few um) plus the LCD pixel lattice (nanometres). Prints one JSON object per "
        "frame (with --json; else one readable line). A frame without a fix is a "
        "result (status no_fix and a reason), not an error; exit status 0 when every "
        "frame was processed, 2 when a file could not be read.",
    )
    p.add_argument("frames", nargs="+", metavar="FRAME", help="image files (PNG, TIFF, ...)")
    p.add_argument("--pattern", required=True, metavar="PATTERN_JSON", help="pattern.json (or its directory)")
    p.add_argument(
        "--camera", metavar="CAMERA_JSON", help="camera.json: nominal scale, colour layout, calibrated lattice offsets"
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default="production",
        help="estimator: production (default), spiral-only, or the paper's methods 1-3",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument(
        "--track", action="store_true", help="use each fix as the prior of the next frame (frames of one sequence)"
    )
    p.add_argument(
        "--calibrate",
        metavar="CAMERA_JSON_OUT",
        help="instead of locating: calibrate the camera's lattice offsets from FRAMEs at "
        "known poses (each with its frame.json beside it, as spiralpos simulate writes "
        "them) and write camera.json",
    )
    p.add_argument(
        "--screen-response",
        action="store_true",
        help="with --calibrate: also fit the screen response, the image model with which every "
        "fix is polished by a fit to all pixels (mono frames; ~90 s for 12 frames)",
    )
    p.add_argument(
        "--response-step",
        type=int,
        default=3,
        metavar="N",
        help="with --screen-response: read every N-th row and column (default 3)",
    )
    p.add_argument(
        "--no-vignetting",
        action="store_true",
        help="with --screen-response: keep the lens's vignetting at zero instead of fitting it",
    )
    p.add_argument(
        "--no-distortion",
        action="store_true",
        help="with --calibrate: keep the lens's radial distortion as --camera gives it (default: "
        "fitted to the frames' LCD lattice, kept where the frames show it)",
    )
    p.add_argument(
        "--rolling-shutter",
        action="store_true",
        help="with --calibrate: the camera reads its rows out one after another (written to "
        "camera.json: every fix then models a move during the readout and says how far the "
        "image moved; the calibration frames must be still)",
    )
    p.set_defaults(func=run)


def _calibrate(args, pattern, camera) -> int:
    from pathlib import Path

    import cv2

    from ..calibration import calibrate_camera
    from ..errors import SpiralposError
    from ..locator import CameraInfo
    from ..twin import load_frame_json

    if args.no_vignetting and not args.screen_response:
        raise SpiralposError("--no-vignetting is a part of the screen response: give --screen-response too")
    frames, poses = [], []
    for path in args.frames:
        side = Path(path).with_suffix(".json")
        if not side.exists():
            raise SpiralposError(f"{path}: no {side.name} with the true pose beside it")
        pose, _ = load_frame_json(side)
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SpiralposError(f"{path}: can not read the image")
        frames.append(img)
        poses.append(pose)
    cam = camera or CameraInfo(scale_mm_per_px=poses[0].scale_mm_per_px)
    if args.rolling_shutter:
        from dataclasses import replace

        cam = replace(cam, readout=replace(cam.readout, rolling_shutter=True))
    if args.screen_response:
        print(
            f"fitting the screen response to {len(frames)} frames (every {args.response_step}th pixel) ...",
            file=sys.stderr,
            flush=True,
        )
    info = calibrate_camera(
        frames,
        poses,
        pattern,
        cam,
        screen_response=args.screen_response,
        response_step=args.response_step,
        vignetting=not args.no_vignetting,
        distortion=not args.no_distortion,
    )
    out = info.save(args.calibrate)
    lens = (
        f"lens distortion k1 = {info.lens.k1:.4g}, k2 = {info.lens.k2:.4g}"
        if info.distorted
        else "no lens distortion" + (" (kept as given)" if args.no_distortion else " seen")
    )
    if any(v != 0.0 for v in info.lens.tangential):
        lens += ", p1 = {:.3g}, p2 = {:.3g}".format(*info.lens.tangential)
    if info.projected:
        st, ks = info.projection.stretch, info.projection.keystone_per_px
        lens += (
            f"; tilted view: stretch ({1e6 * st[0]:.2f}, {1e6 * st[1]:.2f}) ppm, keystone "
            f"({1e9 * ks[0]:.2f}, {1e9 * ks[1]:.2f}) per 1e9 px"
        )
    elif not args.no_distortion:
        from ..calibration.lens import MIN_PROJECTION_FRAMES

        lens += (
            ", no tilt seen"
            if len(frames) >= MIN_PROJECTION_FRAMES
            else f", tilt not fitted (fewer than {MIN_PROJECTION_FRAMES} frames)"
        )
    if info.readout.rolling_shutter:
        lens += "; rolling shutter"
    print(
        f"wrote {out} from {len(frames)} frames"
        + (" (lattice offsets and screen response" if args.screen_response else " (lattice offsets")
        + f"; {lens})"
    )
    return 0


def run(args) -> int:
    import cv2
    import numpy as np

    from ..errors import FrameError, SpiralposError
    from ..locator import load_camera, locate
    from ..pattern import load_pattern
    from .common import print_json

    for flag, given in (("--no-distortion", args.no_distortion), ("--rolling-shutter", args.rolling_shutter)):
        if given and not args.calibrate:
            raise SpiralposError(f"{flag} is a part of the calibration: give --calibrate too")
    pattern = load_pattern(args.pattern)
    camera = load_camera(args.camera) if args.camera else None
    if args.calibrate:
        return _calibrate(args, pattern, camera)
    status = 0
    prior = None
    for path in args.frames:
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if img is None:
            print(f"spiralpos locate: error: {path}: can not read the image", file=sys.stderr)
            if args.json:
                print_json({"frame": path, "status": "error", "reason": "can not read the image"})
            status = 2
            continue
        if img.ndim == 3 and img.shape[2] == 4:
            img = img[:, :, :3]
        if img.ndim == 3 and camera is not None and camera.colour == "mono":
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        elif (
            img.ndim == 3 and np.array_equal(img[:, :, 0], img[:, :, 1]) and np.array_equal(img[:, :, 1], img[:, :, 2])
        ):
            img = img[:, :, 0]  # a grey image stored as BGR
        try:
            fix = locate(img, pattern, camera, prior if args.track else None, method=args.method)
        except FrameError as exc:
            print(f"spiralpos locate: error: {path}: {exc}", file=sys.stderr)
            if args.json:
                print_json({"frame": path, "status": "error", "reason": str(exc)})
            status = 2
            continue
        except SpiralposError:
            raise
        prior = fix if fix.ok else None
        d = fix.to_dict()
        out = {
            "frame": path,
            **{
                k: d[k]
                for k in (
                    "status",
                    "reason",
                    "method",
                    "source",
                    "x_mm",
                    "y_mm",
                    "theta_rad",
                    "scale_mm_per_px",
                    "sigma_x_mm",
                    "sigma_y_mm",
                    "sigma_theta_rad",
                    "sigma_scale_mm_per_px",
                )
            },
            "diagnostics": d["diagnostics"],
        }
        if args.json:
            print_json(out)
        elif fix.ok:
            print(
                f"{path}: ok x={fix.x_mm:.7f} mm y={fix.y_mm:.7f} mm theta={fix.theta_rad:.8f} rad "
                f"s={fix.scale_mm_per_px:.9f} mm/px  sigma=({_length(fix.sigma_x_mm)}, {_length(fix.sigma_y_mm)})"
            )
        else:
            print(f"{path}: no_fix ({fix.reason})")
        sys.stdout.flush()
    return status


def _length(mm: float) -> str:
    """A length for a person: nm below 1 um, um below 1 mm, else mm."""
    a = abs(mm)
    if a < 1e-3:
        return f"{1e6 * mm:.1f} nm"
    if a < 1.0:
        return f"{1e3 * mm:.2f} um"
    return f"{mm:.3f} mm"
