"""``spiralpos demo``: the whole system on the built-in simulated rig.

Renders the default pattern, prints the paper reproduction summary, then runs the closed
loop (twin camera, simulated stage, locator, controller) and writes a plot of the run.
"""

from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run the whole system on the simulated rig",
        description="Render the default pattern, reproduce the paper's headline "
        "figures, and run the closed loop on the simulated rig.",
    )
    p.add_argument("--out", default="demo-output", metavar="DIR", help="where to write the results")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument(
        "--faults",
        action="store_true",
        help="missed steps and a power cycle: dead reckoning against the absolute locator",
    )
    p.add_argument("--paper-trials", type=int, default=20, help="trials per row of the paper summary")
    p.add_argument(
        "--locator",
        choices=("real", "stub"),
        default="real",
        help="real: twin frames located by spiralpos.locate (tens of seconds); "
        "stub: the true pose plus noise (seconds), to see the loop alone",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..presets import pattern_preset

    out = Path(args.out)
    pattern = pattern_preset("default")
    js = pattern.save(out / "pattern")
    des = pattern.design
    print(
        f"[1/3] pattern: {js.parent / 'pattern.png'} ({pattern.screen.width_px} x "
        f"{pattern.screen.height_px} px, {len(des.zones)} zones of "
        f"{'/'.join(str(z.arms) for z in des.zones)} arms, marker r = {des.marker_radius_mm:g} mm)"
    )

    from ..errors import ConfigError
    from ..paper.reproduce import reproduction_summary

    if args.paper_trials < 1:
        raise ConfigError("--paper-trials", args.paper_trials, ">= 1")

    print("[2/3] the paper's simulations, reproduced (ours beside the paper's):")
    for line in reproduction_summary(trials=args.paper_trials, seed=args.seed).splitlines():
        print("      " + line)

    import sys

    from ..control.demo import run_demo

    def progress(step, total, message):
        print(f"      [{step}/{total}] {message}", file=sys.stderr, flush=True)

    what = "dead reckoning against the absolute locator, with faults" if args.faults else "a tour of absolute moves"
    print(f"[3/3] closed loop on the simulated rig ({what}; locator: {args.locator}):", flush=True)
    result = run_demo(out, faults=args.faults, seed=args.seed, progress=progress, locator=args.locator)
    for line in result.lines:
        print("      " + line)
    return 0 if result.ok else 1
