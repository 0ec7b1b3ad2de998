"""``spiralpos display``: the pattern page for the positioning screen, and the live monitor."""

from __future__ import annotations

import sys

MONITORS = ("sim", "fake", "none")


def register(sub) -> None:
    p = sub.add_parser(
        "display", help="serve the pattern page (one image pixel per device pixel) and the monitor",
        description="Serve the pattern page (open it on the positioning screen; tap for full "
                    "screen) at / and the live monitor of the rig at /monitor.  The monitor "
                    "runs the simulated rig unless a real stage is given (--daq or --grbl).")
    p.add_argument("--pattern", metavar="DIR", default=None,
                   help="directory with pattern.png and pattern.json (default: the built-in "
                        "default pattern for the 1136 x 640 phone screen)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only; "
                        "0.0.0.0 serves a phone on the LAN, with a warning)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    p.add_argument("--monitor", choices=MONITORS, default=None,
                   help="live source of the monitor page: sim = the simulated rig (stage, twin "
                        "camera, locator; the default), fake = a cheap stand-in, none = pattern "
                        "page only.  It starts when the monitor page is first opened")
    p.add_argument("--allow-control", action="store_true",
                   help="offer goto/stop on the monitor page (simulated stages only)")
    p.add_argument("--allow-hardware", action="store_true",
                   help="with --allow-control: let the monitor page move a real stage too")
    sim = p.add_argument_group("simulated rig")
    sim.add_argument("--locator", choices=("real", "stub"), default="real",
                     help="real = spiralpos.locate on the twin's frames (default); stub = the "
                          "true pose plus noise")
    sim.add_argument("--faults", action="store_true",
                     help="missed steps, backlash and dropped frames")
    sim.add_argument("--seed", type=int, default=0, help="seed of the simulation (default 0)")
    hw = p.add_argument_group("real rig (instead of the simulated one)")
    g = hw.add_mutually_exclusive_group()
    g.add_argument("--daq", metavar="DEV", help="NI-DAQmx device driving two L293 bridges")
    g.add_argument("--grbl", metavar="PORT", help="GRBL controller on a serial port")
    hw.add_argument("--camera", metavar="SPEC",
                    help="webcam index, video file, image folder or genicam:FILE.cti")
    hw.add_argument("--calibration", metavar="FILE", help="stage calibration from calibrate-stage")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..errors import ConfigError
    from ..web.server import host_warning, is_loopback

    if not 0 <= args.port <= 65535:
        raise ConfigError("--port", args.port, "in 0 .. 65535")
    if args.allow_hardware and not args.allow_control:
        raise ConfigError("--allow-hardware", True, "used together with --allow-control")
    hardware = args.daq is not None or args.grbl is not None
    if hardware and args.monitor not in (None, "sim"):
        raise ConfigError("--monitor", args.monitor, "left out with --daq or --grbl")
    monitor = args.monitor or "sim"
    if not hardware and (args.camera is not None or args.calibration is not None):
        raise ConfigError("--camera/--calibration", args.camera or args.calibration,
                          "used with a real stage (--daq or --grbl)")
    if (args.faults or args.locator != "real") and (monitor != "sim" or hardware):
        raise ConfigError("--faults/--locator", True, "used with the simulated rig")

    from ..web.app import LOOPBACK_HOSTS, WebOptions, create_app
    from ..web.pattern_asset import load_pattern_asset
    from ..web.server import serve

    asset = load_pattern_asset(args.pattern)
    source = _hardware_source(args, asset.pattern) if hardware else \
        _make_source(monitor, asset.pattern, args.seed, args.faults, args.locator)
    options = WebOptions(allow_control=args.allow_control, allow_hardware=args.allow_hardware,
                         allowed_hosts=LOOPBACK_HOSTS if is_loopback(args.host) else ("*",))
    app = create_app(asset, source=source, options=options)
    warning = host_warning(args.host, allow_control=args.allow_control,
                           allow_hardware=args.allow_hardware)
    if warning:
        print(warning, file=sys.stderr)
    shown = f"[{args.host}]" if ":" in args.host else args.host
    base = f"http://{shown}:{args.port}"
    print(f"pattern page: {base}/   ({asset.width_px} x {asset.height_px} px from {asset.origin})")
    if source is not None:
        print(f"monitor:      {base}/monitor   ({source.name})")
    print("Ctrl-C stops the server.")
    sys.stdout.flush()
    serve(app, args.host, args.port)
    return 0


def _make_source(kind: str, pattern, seed: int, faults: bool, locator: str):
    import numpy as np

    if kind == "none":
        return None
    if kind == "fake":
        from ..web.fake_source import FakeSource

        return FakeSource(pattern, rng=np.random.default_rng(seed))
    from ..web.rig_source import RigSource

    return RigSource.simulated(pattern, rng=np.random.default_rng(seed), faults=faults,
                               locator=locator)


def _hardware_source(args, pattern):
    from ..control.session import open_session
    from ..web.rig_source import RigSource

    session = open_session(sim=False, daq=args.daq, grbl=args.grbl, camera=args.camera,
                           calibration=args.calibration, pattern=pattern)
    try:
        return RigSource.from_session(session, pattern)
    except BaseException:
        session.close()
        raise
