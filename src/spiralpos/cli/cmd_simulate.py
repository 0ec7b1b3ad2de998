"""``spiralpos simulate``: render twin frames (PNG + frame.json with the true pose)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from ..errors import ConfigError


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="render camera frames of the pattern with the digital twin",
        description="Render what the rig's camera sees at a pose: writes the frame (PNG; 16-bit "
        "for 10/12-bit sensors, BGR for colour) and, beside it, a .json with the true "
        "pose and every model parameter. With --sweep N, writes N frames at random "
        "poses over the whole screen (all rotations; the spiral centre, the edges and "
        "the corners included) into the --out directory, with poses.csv.",
    )
    p.add_argument(
        "--pattern",
        metavar="PATTERN_JSON",
        help="pattern.json (or its directory); default: the default design on the rig's screen",
    )
    p.add_argument(
        "--rig",
        default="paper",
        help="rig preset: paper (default), paper-colour, monitor-4k-27, low-mag, machine-vision-12bit",
    )
    p.add_argument("--x", type=float, help="screen x at the frame centre, mm")
    p.add_argument("--y", type=float, help="screen y at the frame centre, mm")
    p.add_argument("--theta", type=float, default=0.0, help="rotation, rad (default 0)")
    p.add_argument("--scale", type=float, help="true object-space pixel size, mm/px (default: the rig's nominal)")
    p.add_argument("--seed", type=int, help="noise (and sweep) seed; recorded in the json (default: random)")
    p.add_argument("--sweep", type=int, metavar="N", help="render N frames at random poses into the --out directory")
    p.add_argument(
        "--scale-spread",
        type=float,
        default=0.0,
        help="with --sweep: scale uniform in nominal * (1 +- SPREAD) (default 0)",
    )
    p.add_argument(
        "--motion",
        nargs=3,
        type=float,
        metavar=("DX_MM", "DY_MM", "DTHETA_RAD"),
        help="motion blur: the camera moves by this much during the exposure, ending there; "
        "the json's pose is the mid-exposure pose",
    )
    p.add_argument(
        "--rolling-shutter",
        action="store_true",
        help="with --motion: the move happens during a rolling-shutter readout instead (row r at "
        "(r + 1/2) / H of it, a short exposure); the json's pose is the centre row's",
    )
    p.add_argument(
        "--exposure-fraction",
        type=float,
        default=0.0,
        metavar="E",
        help="with --rolling-shutter: each row is exposed over this fraction of the move, in [0, 1) "
        "(the rows' exposures overlap, as a real rolling shutter's: the image moves (1 - E) of it "
        "during the readout and smears E of it within each row; default 0, a short exposure)",
    )
    p.add_argument(
        "--speed-ramp",
        type=float,
        default=0.0,
        metavar="R",
        help="with --rolling-shutter: the move accelerates uniformly, its speed going from (1 - R) to "
        "(1 + R) times its mean, R in (-1, 1); with --exposure-fraction too, each row is the mean "
        "over its exposure; the json's pose is the centre row's mean pose (default 0)",
    )
    p.add_argument("--out", required=True, help="frame.png, or a directory with --sweep")
    p.add_argument("--clean", action="store_true", help="also write the noise-free frame as <name>.clean.npy")
    n = p.add_argument_group("nuisances of real cameras and screens (spiralpos.twin.nuisances; off by default)")
    n.add_argument(
        "--exposure-gain",
        type=float,
        metavar="GAIN",
        help="the light times GAIN, on top of --exposure (above 1: towards the full well)",
    )
    n.add_argument("--pillbox-px", type=float, metavar="R", help="defocus as a uniform blur disk of radius R, px")
    n.add_argument(
        "--flicker",
        nargs=2,
        type=float,
        metavar=("DEPTH", "PERIOD_ROWS"),
        help="backlight PWM bands through a rolling shutter: depth 0 .. 1, period in rows",
    )
    n.add_argument("--dust", type=int, metavar="N", help="N dust shadows on the cover glass")
    n.add_argument("--hairs", type=int, metavar="N", help="N hairs or scratches across the frame")
    n.add_argument(
        "--reflection",
        nargs=2,
        type=float,
        metavar=("RADIUS_PX", "LEVEL"),
        help="a lamp's reflection: a glow of this sigma, peak LEVEL x the brightest pixel (>= 1 clips)",
    )
    n.add_argument("--tone-gamma", type=float, metavar="G", help="in-camera tone curve DN -> top (DN / top)^(1/G)")
    n.add_argument("--denoise-px", type=float, metavar="S", help="in-camera denoising: a Gaussian of sigma S, px")
    n.add_argument("--sharpen", type=float, metavar="AMOUNT", help="in-camera unsharp mask of this amount")
    n.add_argument("--jpeg", type=int, metavar="QUALITY", help="JPEG at this quality, 1 .. 100 (8-bit frames)")
    n.add_argument("--msb-aligned", action="store_true", help="store a 10/12-bit frame MSB-aligned in 16 bits")
    n.add_argument("--nuisance-seed", type=int, default=0, help="where dust, hairs and the reflection lie (default 0)")
    g = p.add_argument_group("model overrides (on top of the rig)")
    g.add_argument("--blur-px", type=float, help="Gaussian PSF sigma, camera px")
    g.add_argument("--defocus-px", type=float, help="defocus disk radius, camera px")
    g.add_argument("--k1", type=float, help="radial distortion k1")
    g.add_argument("--k2", type=float, help="radial distortion k2")
    g.add_argument("--p1", type=float, help="tangential (decentring) distortion p1, normalised to the half-diagonal")
    g.add_argument("--p2", type=float, help="tangential (decentring) distortion p2")
    g.add_argument("--vignetting", type=float, help="relative loss in the corners, 0 .. 1")
    g.add_argument(
        "--pixel-integration",
        choices=("gaussian-corrected", "gauss-legendre", "gaussian"),
        help="pixel-area integral: gaussian-corrected (default), gauss-legendre (2 x 2 nodes, "
        "the reference rule) or gaussian (fastest)",
    )
    g.add_argument("--size", nargs=2, type=int, metavar=("W", "H"), help="frame size, px")
    g.add_argument("--colour", help="mono, bayer-rggb, bayer-bggr, bayer-grbg, bayer-gbrg")
    g.add_argument("--bit-depth", type=int, help="8, 10, 12 or 16")
    g.add_argument("--exposure", type=float, help="photons per px from a fully open white emitter")
    g.add_argument("--read-noise-e", type=float, help="read noise, electrons RMS")
    g.add_argument("--layout", help="sub-pixel layout: rgb-stripe or square")
    g.add_argument("--backlight-falloff", type=float, help="backlight loss in the screen corners, 0 .. 1")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def build_twin(args):
    """The twin the arguments describe: the rig, then the overrides."""
    import dataclasses

    from ..pattern import load_pattern
    from ..presets import pattern_preset, rig_preset
    from ..twin import Twin

    rig = rig_preset(args.rig)
    pattern = load_pattern(args.pattern) if args.pattern else pattern_preset("default", rig.screen)
    cam_kw = {
        k: v
        for k, v in (
            ("blur_sigma_px", args.blur_px),
            ("defocus_radius_px", args.defocus_px),
            ("k1", args.k1),
            ("k2", args.k2),
            ("p1", args.p1),
            ("p2", args.p2),
            ("vignetting", args.vignetting),
            ("pixel_integration", args.pixel_integration),
        )
        if v is not None
    }
    if args.size is not None:
        cam_kw.update(width_px=args.size[0], height_px=args.size[1])
    sen_kw = {
        k: v
        for k, v in (
            ("colour", args.colour),
            ("bit_depth", args.bit_depth),
            ("exposure_photons_per_px", args.exposure),
            ("read_noise_e", args.read_noise_e),
        )
        if v is not None
    }
    scr_kw = {
        k: v for k, v in (("layout", args.layout), ("backlight_falloff", args.backlight_falloff)) if v is not None
    }
    return Twin(
        pattern,
        screen=dataclasses.replace(rig.screen_model, **scr_kw),
        camera=dataclasses.replace(rig.camera, **cam_kw),
        sensor=dataclasses.replace(rig.sensor, **sen_kw),
    )


def run(args) -> int:
    import numpy as np

    from ..pose import Pose
    from .common import print_json

    if args.sweep is not None and args.sweep < 1:
        raise ConfigError("--sweep", args.sweep, "an integer >= 1")
    seed = args.seed if args.seed is not None else int(np.random.SeedSequence().generate_state(1)[0])
    if seed < 0:
        raise ConfigError("--seed", seed, "an integer >= 0")
    if args.rolling_shutter and (args.motion is None or args.sweep is not None):
        raise ConfigError("--rolling-shutter", True, "given with --motion, for one frame (the move during its readout)")
    if args.exposure_fraction and not args.rolling_shutter:
        raise ConfigError("--exposure-fraction", args.exposure_fraction, "given with --rolling-shutter")
    if not 0.0 <= args.exposure_fraction < 1.0:
        raise ConfigError("--exposure-fraction", args.exposure_fraction, "a number in [0, 1)")
    if args.speed_ramp and not args.rolling_shutter:
        raise ConfigError("--speed-ramp", args.speed_ramp, "given with --rolling-shutter")
    if not -1.0 < args.speed_ramp < 1.0:
        raise ConfigError("--speed-ramp", args.speed_ramp, "a number in (-1, 1)")
    twin = build_twin(args)
    scale = args.scale if args.scale is not None else twin.camera.nominal_scale_mm_per_px
    if args.sweep is None:
        if args.x is None or args.y is None:
            raise ConfigError("--x/--y", None, "given (the screen point at the frame centre, mm), or use --sweep N")
        pose = Pose(args.x, args.y, args.theta, scale)
        out = Path(args.out)
        end = None
        if args.motion is not None:
            dx, dy, dth = args.motion
            end = Pose(args.x + dx, args.y + dy, args.theta + dth, scale)
        r = twin.render(
            pose,
            np.random.default_rng(seed),
            motion_to=end,
            rolling_shutter=args.rolling_shutter,
            exposure_fraction=args.exposure_fraction,
            speed_ramp=args.speed_ramp,
            nuisances=_nuisances(args),
        )
        js = r.save(out, extra={"seed": seed, "rig": args.rig})
        if args.clean:
            np.save(out.with_suffix(".clean.npy"), r.clean)
        print_json({"frame": str(out), "json": str(js), **r.pose.to_dict(), "seed": seed})
        return 0
    return _sweep(args, twin, seed)


def _sweep(args, twin, seed: int) -> int:
    import numpy as np
    from tqdm import tqdm

    from ..twin.poses import sweep_poses
    from .common import print_json

    out = Path(args.out)
    if out.suffix.lower() == ".png":
        raise ConfigError("--out", args.out, "a directory with --sweep")
    out.mkdir(parents=True, exist_ok=True)
    seq = np.random.SeedSequence(seed)
    pose_rng = np.random.default_rng(seq.spawn(1)[0])
    poses = sweep_poses(twin.pattern, twin.camera, args.sweep, pose_rng, scale_spread=args.scale_spread)
    noise_seeds = seq.spawn(len(poses))
    digits = max(4, int(math.log10(len(poses))) + 1)
    lines = ["file,category,x_mm,y_mm,theta_rad,scale_mm_per_px"]
    for i, ((pose, cat), ns) in enumerate(
        tqdm(list(zip(poses, noise_seeds)), desc="simulate", unit="frame", disable=args.quiet, file=sys.stderr)
    ):
        name = f"frame_{i:0{digits}d}.png"
        r = twin.render(pose, np.random.default_rng(ns), nuisances=_nuisances(args))
        r.save(out / name, extra={"seed": seed, "sweep_index": i, "category": cat, "rig": args.rig})
        if args.clean:
            np.save(out / f"frame_{i:0{digits}d}.clean.npy", r.clean)
        lines.append(f"{name},{cat},{pose.x_mm!r},{pose.y_mm!r},{pose.theta_rad!r},{pose.scale_mm_per_px!r}")
    (out / "poses.csv").write_text("\n".join(lines) + "\n")
    print_json({"frames": len(poses), "out": str(out), "poses": str(out / "poses.csv"), "seed": seed})
    return 0


def _nuisances(args):
    """The --exposure ... --msb-aligned options as a Nuisances, or None when none is given."""
    from ..twin.nuisances import Nuisances

    kw = {}
    for opt, field in (
        ("exposure_gain", "exposure"),
        ("pillbox_px", "defocus_pillbox_px"),
        ("dust", "dust"),
        ("hairs", "hairs"),
        ("tone_gamma", "tone_gamma"),
        ("denoise_px", "denoise_px"),
        ("sharpen", "sharpen_amount"),
        ("jpeg", "jpeg_quality"),
    ):
        if getattr(args, opt) is not None:
            kw[field] = getattr(args, opt)
    if args.flicker is not None:
        kw["flicker_depth"], kw["flicker_period_rows"] = args.flicker
    if args.reflection is not None:
        kw["reflection_radius_px"], kw["reflection_level"] = args.reflection
    if args.msb_aligned:
        kw["msb_aligned"] = True
    if not kw:
        return None
    return Nuisances(seed=args.nuisance_seed, **kw)
