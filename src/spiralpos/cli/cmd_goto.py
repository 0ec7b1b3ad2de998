"""spiralpos goto X Y: closed-loop move of the camera to a screen point."""

from __future__ import annotations


def add_device_args(p, *, stage: bool = True):
    g = p.add_mutually_exclusive_group()
    g.add_argument("--sim", action="store_true", help="the simulated rig (default)")
    if stage:
        g.add_argument("--daq", metavar="DEV", help="NI-DAQmx device driving two L293 bridges, e.g. Dev1")
        g.add_argument("--grbl", metavar="PORT", help="GRBL controller on a serial port, e.g. /dev/ttyACM0")
        h = p.add_mutually_exclusive_group()
        h.add_argument(
            "--grbl-home", action="store_true", help="a GRBL board locked at boot (homing enabled, $22=1): home it ($H)"
        )
        h.add_argument(
            "--grbl-unlock",
            action="store_true",
            help="a GRBL board locked at boot: unlock it without homing ($X; only where "
            "the machine position is known to be safe)",
        )
    p.add_argument(
        "--camera", metavar="SPEC", help="webcam index, video file, image folder or genicam:FILE.cti (real stages)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated rig (default 0)")
    p.add_argument(
        "--faults", action="store_true", help="simulated rig with 5%% missed steps, 3 um backlash, 2%% dropped frames"
    )
    p.add_argument(
        "--locator",
        choices=("real", "stub"),
        default="real",
        help="simulated rig: 'real' renders twin frames for spiralpos.locate (about 1 s "
        "a frame), 'stub' reads the true pose plus noise (instant); default real",
    )


def grbl_options(args) -> dict:
    """The --grbl-home / --grbl-unlock choices for open_session."""
    return {
        "grbl_home": bool(getattr(args, "grbl_home", False)),
        "grbl_unlock": bool(getattr(args, "grbl_unlock", False)),
    }


def register(sub):
    p = sub.add_parser(
        "goto",
        help="move the camera to screen point X Y (mm), closed loop",
        description="Closed-loop move to an absolute screen point: locate, step, repeat.",
    )
    p.add_argument("x", type=float, metavar="X", help="target x on the screen, mm")
    p.add_argument("y", type=float, metavar="Y", help="target y on the screen, mm")
    add_device_args(p)
    p.add_argument("--calibration", metavar="FILE", help="stage calibration from calibrate-stage")
    p.add_argument(
        "--tolerance-um",
        type=float,
        default=None,
        help="tolerance, um (default 0.25, or one step where a step is coarser)",
    )
    p.add_argument("--max-iterations", type=int, default=25)
    p.add_argument(
        "--reference",
        action="store_true",
        help="first re-establish the stage counters from 3 fresh fixes that agree "
        "(after a power cycle: otherwise a fix far from where the counters put "
        "the camera is refused, inconsistent_fix, and nothing moves)",
    )
    p.add_argument("--trace", action="store_true", help="print every iteration")
    p.add_argument("--json", action="store_true", help="print one final JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    import dataclasses
    import sys

    from ..control import ControlError, Controller
    from ..control.session import finite_target, open_session
    from .common import print_json

    finite_target(args.x, args.y)  # before any device opens
    s = open_session(
        daq=getattr(args, "daq", None),
        grbl=getattr(args, "grbl", None),
        camera=args.camera,
        calibration=args.calibration,
        seed=args.seed,
        faults=args.faults,
        locator=args.locator,
        **grbl_options(args),
    )
    try:
        ctl = Controller(s.stage, s.camera, s.locate, s.calibration, clock=s.clock, max_iterations=args.max_iterations)
        ctl.target_steps(args.x, args.y)  # LimitError here: nothing has moved
        if not args.json:
            for n in s.notes:
                print(f"# {n}")
        try:
            if args.reference:
                dx, dy = ctl.reference_from_fixes()
                if not args.json:
                    print(f"# counters re-established from 3 fixes: changed by ({dx:+d}, {dy:+d}) steps")
            res = ctl.move_to(args.x, args.y, args.tolerance_um)
            code = 0
        except ControlError as exc:
            res, code = exc.result, 1
            if exc.cause == "inconsistent_fix" and not args.reference:
                res = dataclasses.replace(
                    res,
                    reason=res.reason + "; if the stage lost its position (a power cycle), run again with --reference",
                )
        if args.trace and not args.json:
            for r in res.trace:
                print(
                    f"iter {r.iteration:2d}  fix ({r.x_mm:.5f}, {r.y_mm:.5f}) mm  error "
                    f"{r.error_um:10.3f} um  command ({r.command_x:+d}, {r.command_y:+d}) steps"
                    + (f"  [{r.note}]" if r.note else "")
                )
        if args.json:
            d = res.to_dict()
            d["locator"] = s.locator_name
            d["stage"] = s.kind
            print_json(d)
        elif code == 0:
            print(
                f"ok: at ({res.x_mm:.5f}, {res.y_mm:.5f}) mm, error {res.error_um:.3f} um "
                f"(tolerance {res.tolerance_um:.3f} um), {res.iterations} iterations, "
                f"{res.seconds:.2f} s" + (" simulated" if s.kind == "sim" else "")
            )
        else:
            print(f"spiralpos goto: failed: {res.status}: {res.reason}", file=sys.stderr)
        return code
    finally:
        s.close()
