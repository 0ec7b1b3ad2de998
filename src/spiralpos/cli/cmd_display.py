"""``spiralpos display``: the pattern page for the positioning screen, and the live monitor."""

from __future__ import annotations

import sys

MONITORS = ("sim", "fake", "none")


def register(sub) -> None:
    p = sub.add_parser(
        "display", help="serve the pattern page (one image pixel per device pixel) and the monitor",
        description="Serve the pattern page (open it on the positioning screen; tap for full "
                    "screen) at / and the live monitor of the rig at /monitor.")
    p.add_argument("--pattern", metavar="DIR", default=None,
                   help="directory with pattern.png and pattern.json (default: the built-in "
                        "default pattern for the 1136 x 640 phone screen)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only; "
                        "0.0.0.0 serves a phone on the LAN, with a warning)")
    p.add_argument("--port", type=int, default=8000, help="TCP port (default 8000)")
    p.add_argument("--monitor", choices=MONITORS, default="sim",
                   help="live source of the monitor page: sim = the simulated rig (stage, twin "
                        "camera, locator), fake = a cheap stand-in, none = pattern page only "
                        "(default sim; it starts when the monitor page is first opened)")
    p.add_argument("--allow-control", action="store_true",
                   help="offer goto/stop on the monitor page (simulated stages only)")
    p.add_argument("--allow-hardware", action="store_true",
                   help="with --allow-control: let the monitor page move a real stage too")
    p.add_argument("--faults", action="store_true",
                   help="with --monitor sim: missed steps, backlash and dropped frames")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulation's noise (default 0)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..errors import ConfigError
    from ..web.server import host_warning, is_loopback

    if not 0 <= args.port <= 65535:
        raise ConfigError("--port", args.port, "in 0 .. 65535")
    if args.allow_hardware and not args.allow_control:
        raise ConfigError("--allow-hardware", True, "used together with --allow-control")
    if args.faults and args.monitor != "sim":
        raise ConfigError("--faults", True, "used with --monitor sim")

    from ..web.app import LOOPBACK_HOSTS, WebOptions, create_app
    from ..web.pattern_asset import load_pattern_asset
    from ..web.server import serve

    asset = load_pattern_asset(args.pattern)
    source = _make_source(args.monitor, asset.pattern, args.seed, args.faults)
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


def _make_source(kind: str, pattern, seed: int, faults: bool):
    import numpy as np

    if kind == "none":
        return None
    if kind == "fake":
        from ..web.fake_source import FakeSource

        return FakeSource(pattern, rng=np.random.default_rng(seed))
    from ..web.sim_source import SimRigSource

    return SimRigSource.create(pattern, rng=np.random.default_rng(seed), faults=faults)
