"""``spiralpos pattern``: render the screen pattern (pattern.png + pattern.json), or map it."""

from __future__ import annotations

import argparse
import math
import sys

from ..errors import ConfigError


def register(sub) -> None:
    p = sub.add_parser(
        "pattern",
        help="render the spiral pattern for the screen, or map what views see",
        description="Write DIR/pattern.png (the exact 8-bit framebuffer at the screen's native "
        "resolution) and DIR/pattern.json (every parameter needed to reproduce and "
        "locate against it). With --report, also write a map of how many arms a "
        "camera view sees at each position and print the worst case.",
    )
    p.add_argument("--out", default="pattern", metavar="DIR", help="output directory (default: ./pattern)")
    p.add_argument("--preset", default="default", help="pattern design: default or paper (the paper's single arm)")
    p.add_argument("--screen", default="phone", help="screen preset: phone (1136 x 640, 326 ppi) or monitor-4k-27")
    p.add_argument(
        "--for-screen",
        nargs=3,
        type=float,
        metavar=("W", "H", "DPR"),
        help="render for a screen of W x H CSS pixels at device pixel ratio DPR "
        "(W*DPR x H*DPR device pixels), e.g. 568 320 2 for the phone",
    )
    p.add_argument("--ppi", type=float, help="device pixels per inch of --for-screen (default 326)")
    p.add_argument("--b", type=float, help="spiral divergence b (> 0)")
    p.add_argument("--zones", help="arm zones as R_MM:ARMS,... e.g. 1:1,6:5,20:15")
    p.add_argument("--phase-rad", type=float, help="spiral phase, rad")
    p.add_argument("--line-width-px", type=float, help="line width in LCD pixels (> 0)")
    p.add_argument("--centre-mm", nargs=2, type=float, metavar=("X", "Y"), help="spiral centre on the screen, mm")
    p.add_argument("--polarity", choices=("dark-on-light", "light-on-dark"))
    p.add_argument("--marker-radius-mm", type=float, help="radius of the central disk, mm (>= 0)")
    p.add_argument(
        "--primary",
        default="white",
        metavar="white|red|green|blue",
        help="light only this primary (default white: all three); a single primary's light sits "
        "at its sub-pixel's centre, a reference the locator needs no calibration for",
    )
    p.add_argument("--report", action="store_true", help="also write DIR/arm-map.png and print the worst view")
    p.add_argument(
        "--view-mm",
        nargs=2,
        type=float,
        metavar=("W", "H"),
        default=(6.656, 5.3248),
        help="camera view on the screen for --report, mm (default 6.656 5.3248)",
    )
    p.add_argument("--step-mm", type=float, default=0.5, help="grid step of --report, mm (default 0.5)")
    p.set_defaults(func=run)


def _parse_zones(text: str):
    from ..pattern import ArmZone

    zones = []
    for i, item in enumerate(text.split(",")):
        try:
            r, n = item.split(":")
            zones.append(ArmZone(float(r), int(n)))
        except ValueError:
            raise ConfigError(f"--zones[{i}]", item, "R_MM:ARMS with a number and an integer, e.g. 6:5") from None
    return tuple(zones)


def build_pattern(args):
    """The pattern the arguments describe (preset, then the overrides)."""
    import dataclasses

    from ..pattern import Pattern, Screen
    from ..presets import PATTERN_DESIGNS, pattern_preset, screen_preset

    if args.for_screen is not None:
        w, h, dpr = args.for_screen
        for name, v in (("W", w), ("H", h), ("DPR", dpr)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"--for-screen {name}", v, "a finite number > 0")
        wd, hd = w * dpr, h * dpr
        if abs(wd - round(wd)) > 1e-6 or abs(hd - round(hd)) > 1e-6:
            raise ConfigError(
                "--for-screen", f"{w:g} x {h:g} at DPR {dpr:g}", "whole device pixels (W*DPR and H*DPR integers)"
            )
        screen = Screen.from_ppi(
            int(round(wd)), int(round(hd)), args.ppi or 326.0, name=f"{w:g} x {h:g} CSS px at DPR {dpr:g}"
        )
    else:
        if args.ppi is not None:
            raise ConfigError("--ppi", args.ppi, "used together with --for-screen")
        screen = screen_preset(args.screen)
    if args.preset not in PATTERN_DESIGNS:
        raise ConfigError("--preset", args.preset, f"one of {', '.join(PATTERN_DESIGNS)}")
    base = pattern_preset(args.preset, screen) if args.centre_mm is None else None
    design = base.design if base is not None else PATTERN_DESIGNS[args.preset](screen)
    overrides = {}
    if args.b is not None:
        overrides["b"] = args.b
    if args.zones is not None:
        overrides["zones"] = _parse_zones(args.zones)
    if args.phase_rad is not None:
        overrides["phase_rad"] = args.phase_rad
    if args.line_width_px is not None:
        overrides["line_width_px"] = args.line_width_px
    if args.centre_mm is not None:
        overrides["centre_mm"] = tuple(args.centre_mm)
    if args.polarity is not None:
        overrides["polarity"] = args.polarity
    if args.marker_radius_mm is not None:
        overrides["marker_radius_mm"] = args.marker_radius_mm
    return Pattern(screen, dataclasses.replace(design, **overrides), primary=args.primary)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    pattern = build_pattern(args)
    js = pattern.save(args.out)
    scr, des = pattern.screen, pattern.design
    zones = ", ".join(f"{z.arms} arm{'s' if z.arms > 1 else ''} from {z.r_min_mm:g} mm" for z in des.zones)
    print(
        f"wrote {js.parent / 'pattern.png'} ({scr.width_px} x {scr.height_px} px, "
        f"{scr.width_mm:.2f} x {scr.height_mm:.2f} mm) and {js}"
    )
    print(
        f"spiral a = {des.a_mm:g} mm, b = {des.b:g}, {zones}; marker r = {des.marker_radius_mm:g} mm "
        f"at ({des.centre_mm[0]:.4f}, {des.centre_mm[1]:.4f}) mm"
    )
    if pattern.single_primary:
        print(f"{pattern.primary} primary alone ({scr.subpixel_layout} sub-pixels); pattern.png is RGB")
    if args.report:
        _report(pattern, Path(args.out), tuple(args.view_mm), args.step_mm)
    return 0


def _report(pattern, out_dir, view_mm, step_mm) -> None:
    import numpy as np
    from tqdm import tqdm

    from ..pattern_report import arm_visibility_map

    if not (math.isfinite(step_mm) and step_mm > 0):
        raise ConfigError("--step-mm", step_mm, "a finite number > 0")
    for v in view_mm:
        if not (math.isfinite(v) and v > 0):
            raise ConfigError("--view-mm", view_mm, "two finite numbers > 0")
    n_rows = int(np.arange(step_mm / 2, pattern.screen.height_mm, step_mm).size) * 3
    with tqdm(total=n_rows, desc="arm map", unit="row", file=sys.stderr, leave=False) as bar:
        vis = arm_visibility_map(pattern, view_mm=view_mm, step_mm=step_mm, progress=bar.update)
    png = out_dir / "arm-map.png"
    plot_arm_map(vis, pattern, png)
    valid = vis.on_screen & ~vis.marker_in_view
    counts = vis.arms_in_view[valid]
    share_lt3 = float(np.mean(counts < 3)) if counts.size else math.nan
    print(
        f"views of {view_mm[0]:g} x {view_mm[1]:g} mm (rotations 0, 45, 90 deg), grid {step_mm:g} mm: "
        f"worst {vis.worst_arms} arms at ({vis.worst_xy_mm[0]:.2f}, {vis.worst_xy_mm[1]:.2f}) mm; "
        f"median {np.median(counts):.0f}; views with < 3 arms: {100 * share_lt3:.1f} % "
        f"(of {counts.size} views wholly on the screen and clear of the marker)"
    )
    print(f"wrote {png}")


def plot_arm_map(vis, pattern, path) -> None:
    """Map of arms in view, the marker region hatched, the view outline drawn for scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(9, 5.6), dpi=110)
    data = np.where(vis.on_screen, vis.arms_in_view, np.nan).astype(float)
    vmax = max(8, np.nanmax(data) if np.isfinite(data).any() else 8)
    step = vis.x_mm[1] - vis.x_mm[0] if vis.x_mm.size > 1 else 1.0
    extent = (vis.x_mm[0] - step / 2, vis.x_mm[-1] + step / 2, vis.y_mm[-1] + step / 2, vis.y_mm[0] - step / 2)
    im = ax.imshow(data, extent=extent, cmap="viridis", vmin=0, vmax=vmax, interpolation="nearest")
    ax.contourf(vis.x_mm, vis.y_mm, vis.marker_in_view.astype(float), levels=[0.5, 1.5], colors="none", hatches=["//"])
    ax.contour(vis.x_mm, vis.y_mm, vis.marker_in_view.astype(float), levels=[0.5], colors="w", linewidths=0.8)
    low = np.where(vis.on_screen & ~vis.marker_in_view & (vis.arms_in_view < 3), 1.0, 0.0)
    if low.any():
        ax.contour(vis.x_mm, vis.y_mm, low, levels=[0.5], colors="r", linewidths=1.0)
    cx, cy = pattern.design.centre_mm
    ax.plot(cx, cy, "w+", ms=10)
    w, h = vis.view_mm
    ax.add_patch(plt.Rectangle((2, 2), w, h, fill=False, ec="w", lw=1))
    ax.text(2, 2 + h + 1.2, "view", color="w", fontsize=8)
    ax.plot(*vis.worst_xy_mm, "rx", ms=8)
    ax.set_xlim(0, pattern.screen.width_mm)
    ax.set_ylim(pattern.screen.height_mm, 0)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm, down)")
    ax.set_title(
        f"arms in a {w:.2f} x {h:.2f} mm view (min over rotations); hatched: marker in view; "
        f"x: worst ({vis.worst_arms})",
        fontsize=9,
    )
    fig.colorbar(im, ax=ax, label="arms in view", shrink=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
