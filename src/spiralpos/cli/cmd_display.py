"""``spiralpos display``: the pattern page for the positioning screen, and the live monitor."""

from __future__ import annotations

import sys

MONITORS = ("sim", "fake", "none")


def register(sub) -> None:
    p = sub.add_parser(
        "display",
        help="serve the pattern page (one image pixel per device pixel) and the monitor",
        description="Serve the pattern page (open it on the positioning screen; tap for full "
        "screen) at / and the live monitor of the rig at /monitor.  The monitor "
        "runs the simulated rig unless a real stage is given (--daq or --grbl).",
    )
    p.add_argument(
        "--pattern",
        metavar="DIR",
        default=None,
        help="directory with pattern.png and pattern.json (default: the built-in "
        "default pattern for the 1136 x 640 phone screen)",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1: this machine only; "
        "0.0.0.0 serves a phone on the LAN, with a warning)",
    )
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    p.add_argument(
        "--allowed-host",
        action="append",
        default=[],
        metavar="NAME",
        help="another Host name the server answers to (e.g. a DNS name of this "
        "machine); its own names and addresses are allowed already",
    )
    p.add_argument(
        "--monitor",
        choices=MONITORS,
        default=None,
        help="live source of the monitor page: sim = the simulated rig (stage, twin "
        "camera, locator; the default), fake = a cheap stand-in, none = pattern "
        "page only.  It starts when the monitor page is first opened",
    )
    p.add_argument(
        "--allow-control", action="store_true", help="offer goto/stop on the monitor page (simulated stages only)"
    )
    p.add_argument(
        "--allow-hardware", action="store_true", help="with --allow-control: let the monitor page move a real stage too"
    )
    sim = p.add_argument_group("simulated rig")
    sim.add_argument(
        "--locator",
        choices=("real", "stub"),
        default="real",
        help="real = spiralpos.locate on the twin's frames (default); stub = the true pose plus noise",
    )
    sim.add_argument("--faults", action="store_true", help="missed steps, backlash and dropped frames")
    sim.add_argument("--seed", type=int, default=0, help="seed of the simulation (default 0)")
    hw = p.add_argument_group("real rig (instead of the simulated one)")
    g = hw.add_mutually_exclusive_group()
    g.add_argument("--daq", metavar="DEV", help="NI-DAQmx device driving two L293 bridges")
    g.add_argument("--grbl", metavar="PORT", help="GRBL controller on a serial port")
    h = hw.add_mutually_exclusive_group()
    h.add_argument(
        "--grbl-home", action="store_true", help="a GRBL board locked at boot (homing enabled, $22=1): home it ($H)"
    )
    h.add_argument(
        "--grbl-unlock", action="store_true", help="a GRBL board locked at boot: unlock it without homing ($X)"
    )
    hw.add_argument("--camera", metavar="SPEC", help="webcam index, video file, image folder or genicam:FILE.cti")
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
        raise ConfigError(
            "--camera/--calibration", args.camera or args.calibration, "used with a real stage (--daq or --grbl)"
        )
    if (args.faults or args.locator != "real") and (monitor != "sim" or hardware):
        raise ConfigError("--faults/--locator", True, "used with the simulated rig")

    from ..web.app import WebOptions, create_app
    from ..web.pattern_asset import load_pattern_asset
    from ..web.server import allowed_hosts, new_pairing_secret, open_socket, serve_socket

    hosts = allowed_hosts(args.host, args.allowed_host)  # before anything opens
    sock = open_socket(args.host, args.port)  # a port in use: one line, exit 2
    try:
        asset = load_pattern_asset(args.pattern)
        source = (
            _hardware_source(args, asset.pattern)
            if hardware
            else _make_source(monitor, asset.pattern, args.seed, args.faults, args.locator)
        )
    except BaseException:
        sock.close()
        raise
    # Control from another device needs the pairing secret of the printed monitor link.
    secret = new_pairing_secret() if args.allow_control and not is_loopback(args.host) else None
    options = WebOptions(
        allow_control=args.allow_control, allow_hardware=args.allow_hardware, allowed_hosts=hosts, pairing_secret=secret
    )
    app = create_app(asset, source=source, options=options)
    warning = host_warning(args.host, allow_control=args.allow_control, allow_hardware=args.allow_hardware)
    if warning:
        print(warning, file=sys.stderr)
    host = _shown_host(args.host, hosts)
    shown = f"[{host}]" if ":" in host else host
    base = f"http://{shown}:{sock.getsockname()[1]}"
    print(f"pattern page: {base}/   ({asset.width_px} x {asset.height_px} px from {asset.origin})")
    if source is not None:
        pair = f"#pair={secret}" if secret else ""
        print(f"monitor:      {base}/monitor{pair}   ({source.name})")
        if secret:
            print(
                "              (the link carries the pairing secret: only a browser that opened it can move the stage)"
            )
    print("Ctrl-C stops the server.")
    sys.stdout.flush()
    serve_socket(app, sock, args.host)
    return 0


def _shown_host(bind: str, hosts) -> str:
    """The address to print: the bind address, or for 0.0.0.0 / :: one of the machine's own."""
    import ipaddress

    h = bind.strip("[]")
    try:
        if not ipaddress.ip_address(h).is_unspecified:
            return h
    except ValueError:
        return h
    for cand in hosts:
        c = cand.strip("[]")
        try:
            ip = ipaddress.ip_address(c)
        except ValueError:
            continue
        if not ip.is_loopback and ip.version == (6 if ":" in h else 4):
            return c
    return "127.0.0.1" if ":" not in h else "::1"


def _make_source(kind: str, pattern, seed: int, faults: bool, locator: str):
    import numpy as np

    if kind == "none":
        return None
    if kind == "fake":
        from ..web.fake_source import FakeSource

        return FakeSource(pattern, rng=np.random.default_rng(seed))
    from ..web.rig_source import RigSource

    return RigSource.simulated(pattern, rng=np.random.default_rng(seed), faults=faults, locator=locator)


def _hardware_source(args, pattern):
    from ..control.session import open_session
    from ..web.rig_source import RigSource

    session = open_session(
        sim=False,
        daq=args.daq,
        grbl=args.grbl,
        camera=args.camera,
        calibration=args.calibration,
        pattern=pattern,
        grbl_home=args.grbl_home,
        grbl_unlock=args.grbl_unlock,
    )
    try:
        return RigSource.from_session(session, pattern)
    except BaseException:
        session.close()
        raise
