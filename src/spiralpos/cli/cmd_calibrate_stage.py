"""spiralpos calibrate-stage: measure the stage axes against the screen and save it."""

from __future__ import annotations


def register(sub):
    from .cmd_goto import add_device_args

    p = sub.add_parser(
        "calibrate-stage",
        help="measure stage axis angles, steps per mm, backlash",
        description="A few moves watched by the locator give the angle of each stage "
        "axis to the screen, steps per mm and backlash; saved as JSON.",
    )
    add_device_args(p)
    p.add_argument(
        "--out",
        default="stage-calibration.json",
        metavar="FILE",
        help="where to save it (default stage-calibration.json)",
    )
    p.add_argument(
        "--force", action="store_true", help="replace an existing --out file (the old one is kept as FILE.prev)"
    )
    p.add_argument("--move-mm", type=float, default=2.0, help="length of the forward moves, mm")
    p.add_argument("--repeats", type=int, default=3, help="forward moves per axis")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    import math
    import sys
    from pathlib import Path

    from ..control import calibrate_stage
    from ..control.calibration import CalibrationFileError
    from ..control.session import open_session
    from .cmd_goto import grbl_options
    from .common import print_json

    if Path(args.out).exists() and not args.force:  # before any device opens or moves
        raise CalibrationFileError(
            f"{args.out} exists: not replaced (--force replaces it and keeps the old one as {Path(args.out).name}.prev)"
        )
    s = open_session(
        daq=getattr(args, "daq", None),
        grbl=getattr(args, "grbl", None),
        camera=args.camera,
        seed=args.seed,
        faults=args.faults,
        need_calibration=False,
        locator=args.locator,
        **grbl_options(args),
    )
    try:
        res = calibrate_stage(s.stage, s.camera, s.locate, move_mm=args.move_mm, repeats=args.repeats)
        if not res.success:
            if args.json:
                print_json({"status": res.status, "reason": res.reason, "moves": res.moves})
            else:
                print(f"spiralpos calibrate-stage: failed: {res.reason}", file=sys.stderr)
            return 1
        cal = res.calibration
        path = cal.save(args.out, force=args.force)
        if args.json:
            d = cal.to_dict()
            d.update(status="ok", moves=res.moves, residual_um=res.residual_um, path=str(path), locator=s.locator_name)
            print_json(d)
        else:
            ax, ay = cal.axis_angles_rad
            print(f"# locator: {s.locator_name}")
            print(
                f"x axis: {math.degrees(ax):+.4f} deg to screen x, {cal.steps_per_mm[0]:.1f} steps/mm, "
                f"backlash {cal.backlash_mm[0] * 1e3:.2f} um"
            )
            print(
                f"y axis: {math.degrees(ay):+.4f} deg to screen y, {cal.steps_per_mm[1]:.1f} steps/mm, "
                f"backlash {cal.backlash_mm[1] * 1e3:.2f} um" + ("  (mirrored)" if cal.mirrored else "")
            )
            print(f"{res.moves} moves, residual {res.residual_um:.2f} um RMS; saved {path}")
        return 0
    finally:
        s.close()
