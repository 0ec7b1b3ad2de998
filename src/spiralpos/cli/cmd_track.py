"""spiralpos track: the live absolute position, one line per frame."""

from __future__ import annotations


def register(sub):
    from .cmd_goto import add_device_args

    p = sub.add_parser(
        "track",
        help="print the camera's absolute position for every frame",
        description="Locate every frame and print x, y, theta (one line per frame).",
    )
    add_device_args(p, stage=False)
    p.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N frames")
    p.add_argument("--json", action="store_true", help="one JSON object per frame")
    p.set_defaults(func=run)


def run(args) -> int:
    import math

    from ..control.session import open_session
    from ..errors import ConfigError
    from .common import print_json

    if args.frames is not None and args.frames < 1:
        raise ConfigError("--frames", args.frames, ">= 1")
    s = (
        open_session(
            camera=args.camera,
            seed=args.seed,
            faults=args.faults,
            locator=args.locator,
            daq=None,
            grbl=None,
            need_stage=False,
            need_calibration=False,
        )
        if args.camera is None
        else _hardware(args)
    )
    try:
        if not args.json:
            print(f"# locator: {s.locator_name}")
            print("# frame  t_s  status  x_mm  y_mm  theta_mrad")
        n = 0
        prior = None
        while args.frames is None or n < args.frames:
            frame = s.camera.grab()
            fix = s.locate(frame, prior)
            ok = fix.status == "ok"
            prior = fix if ok else None
            if args.json:
                print_json(
                    {
                        "frame": frame.index,
                        "t_s": frame.timestamp_s,
                        "status": fix.status,
                        "reason": getattr(fix, "reason", ""),
                        "x_mm": fix.x_mm,
                        "y_mm": fix.y_mm,
                        "theta_rad": fix.theta_rad,
                    }
                )
            elif ok:
                print(
                    f"{frame.index:6d} {frame.timestamp_s:10.3f} ok {fix.x_mm:10.5f} {fix.y_mm:10.5f} "
                    f"{fix.theta_rad * 1e3:8.3f}",
                    flush=True,
                )
            else:
                print(f"{frame.index:6d} {frame.timestamp_s:10.3f} {fix.status} ({fix.reason})", flush=True)
            n += 1
            if s.kind == "sim" and not math.isfinite(frame.timestamp_s):  # pragma: no cover
                break
        return 0
    finally:
        s.close()


def _hardware(args):
    import time

    from ..control.session import Session, open_camera, real_locator
    from ..presets import pattern_preset

    cam = open_camera(args.camera).open()
    try:
        locate = real_locator(pattern_preset("default"))
    except BaseException:
        cam.close()
        raise
    return Session(None, cam, locate, "spiralpos.locate", None, time.monotonic, "camera")
