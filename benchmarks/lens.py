"""Benchmark of the locator through distorting lenses (twin frames of the paper's rig).

Writes the ``lens`` section of docs/performance.md and docs/img/locator-lens.png.  For each
lens (radial distortion k1, k2 in the twin's convention, :mod:`spiralpos.locator.distortion`):

* the calibration: k1, k2 from the LCD lattice's tiles in ``--frames`` frames (no reference
  poses needed), then refined on the same frames' pixels at their known poses with the screen
  response (:func:`spiralpos.locator.camera.calibrate_camera`);
* ``--poses`` random views, each located three ways: lattice fixes with a camera.json that
  has no distortion (what the locator did before it modelled the lens), lattice fixes with
  the calibrated one, and polished fixes;
* in the same process: the time of the lattice correction and of one polish pass with the
  lens, as ratios to one 5x5 Gaussian blur of the frame and to the pass without it.

Single thread (BLAS, OpenCV), CPU time.  Run from the repository root:

    .venv/bin/python benchmarks/lens.py                 # 4 lenses, 8 + 20 frames each, ~6 min
    .venv/bin/python benchmarks/lens.py --quick --no-write
"""

from __future__ import annotations

import os

for _v in (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import write_section  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
# (k1, k2, centre u, v px[, p1, p2]): none, a mild lens, an ordinary machine-vision lens
# (pincushion in the twin's sign), the same amount of barrel, a strong one, the ordinary one
# decentred, tangential (decentring) terms alone, and the ordinary lens with them
LENSES = (
    (0.0, 0.0, 0.0, 0.0),
    (3e-4, 0.0, 0.0, 0.0),
    (1e-3, -2e-4, 0.0, 0.0),
    (-1e-3, 0.0, 0.0, 0.0),
    (2e-3, -4e-4, 0.0, 0.0),
    (1e-3, -2e-4, 25.0, -15.0),
    (0.0, 0.0, 0.0, 0.0, 1e-4, -4e-5),
    (1e-3, -2e-4, 0.0, 0.0, 5e-5, 5e-5),
)


def _tangential(lens) -> tuple:
    return tuple(lens[4:6]) if len(lens) >= 6 else (0.0, 0.0)


def _corner_px(lens) -> float:
    """The lens's largest |delta| at the frame's four corners, px."""
    from spiralpos.locator.models.lens import displacement_px

    du, dv = np.array([640.0, -640.0, 640.0, -640.0]), np.array([512.0, 512.0, -512.0, -512.0])
    ddu, ddv = displacement_px(du, dv, (1024, 1280), lens[0], lens[1], lens[2:4], _tangential(lens))
    return float(np.max(np.hypot(ddu, ddv)))


def _clock():
    return time.process_time()


def _timed(fn, reps=5):
    out = []
    for _ in range(reps):
        t = _clock()
        fn()
        out.append(1e3 * (_clock() - t))
    return float(np.median(out))


def _views(twin, rng, n, scale_spread=0.05):
    from spiralpos.pose import Pose

    frames, poses = [], []
    for _ in range(n):
        p = Pose(
            rng.uniform(12, 76),
            rng.uniform(10, 40),
            rng.uniform(-math.pi, math.pi),
            0.0052 * rng.uniform(1 - scale_spread, 1 + scale_spread),
        )
        frames.append(twin.render(p, rng).image)
        poses.append(p)
    return frames, poses


def _errors(fixes, poses):
    """(RMS x, RMS y nm, max |err| / sigma, RMS scale error ppm, no_fix count, RMS scale error /
    sigma) of ok fixes."""
    ok = [(f, p) for f, p in zip(fixes, poses) if f.ok]
    if not ok:
        return math.nan, math.nan, math.nan, math.nan, len(fixes), math.nan
    ex = np.array([f.x_mm - p.x_mm for f, p in ok])
    ey = np.array([f.y_mm - p.y_mm for f, p in ok])
    nz = np.array([max(abs(f.x_mm - p.x_mm) / f.sigma_x_mm, abs(f.y_mm - p.y_mm) / f.sigma_y_mm) for f, p in ok])
    sc = np.array([f.scale_mm_per_px / p.scale_mm_per_px - 1 for f, p in ok])
    ns = np.array([(f.scale_mm_per_px - p.scale_mm_per_px) / f.sigma_scale_mm_per_px for f, p in ok])
    return (
        1e6 * math.sqrt(np.mean(ex**2)),
        1e6 * math.sqrt(np.mean(ey**2)),
        float(nz.max()),
        1e6 * math.sqrt(np.mean(sc**2)),
        len(fixes) - len(ok),
        math.sqrt(np.mean(ns**2)),
    )


def _timings(twin, pattern, camera, frame, pose):
    """(correction ms, blur ms, polish pass with / without the lens ms) on one frame."""
    import cv2

    from spiralpos.locator.frontend import edge_points, extract_plane, front_end_decimation
    from spiralpos.locator.kernels.model import normal_equations
    from spiralpos.locator.lattice.lens import correct_lattice
    from spiralpos.locator.lattice.square import coarse_lattice, measure_lattice
    from spiralpos.locator.models.screen_response import LIGHT_BORDER_PX, linear_light

    plane = extract_plane(frame, "auto")
    pr = camera.period_range_px(pattern.screen.pitch_mm)
    st = coarse_lattice(plane, period_range_px=pr)
    per = 2 * math.pi / st[0]
    lw = pattern.design.line_width_px * per
    e = edge_points(plane, decimation=front_end_decimation(per, lw), period_px=per, line_width_px=lw)
    lat = measure_lattice(plane, period_range_px=pr, start=st, weight_small=(e.lit_weight, e.decimation))
    k = camera.lens
    corr = _timed(lambda: correct_lattice(lat, e.lit_weight, e.decimation, plane.shape, *k[:2], centre=k[2:4]), 7)
    blur = float(np.median([_timed(lambda: cv2.GaussianBlur(frame, (5, 5), 0), 5) for _ in range(3)]))
    r = camera.screen_response
    p = pattern.screen.pitch_mm
    light = linear_light(pattern.framebuffer, r.black_level, r.gamma)
    (sa, at), (sb, bt) = r.profiles(pose.scale_mm_per_px, p)

    def one(lens):
        return normal_equations(
            plane,
            r.saturation_dn,
            light,
            LIGHT_BORDER_PX,
            at,
            sa,
            bt,
            sb,
            pose.x_mm / p,
            pose.y_mm / p,
            pose.theta_rad,
            pose.scale_mm_per_px / p,
            r.brightness_dn,
            r.offset_dn,
            r.noise_gain_dn,
            r.noise_floor_dn2,
            4,
            True,
            r.vignetting_rho2,
            r.vignetting_rho4,
            *lens,
        )

    one(k)
    one((0.0,) * 4)
    # interleaved, so that both see the same machine
    with_lens, without = [], []
    for _ in range(4):
        with_lens.append(_timed(lambda: one(k), 1))
        without.append(_timed(lambda: one((0.0,) * 4), 1))
    return corr, blur, float(np.median(with_lens)), float(np.median(without))


def run_lens(pattern, lens, n_cal, n_poses, seed, step):
    from spiralpos.calibration import calibrate_camera
    from spiralpos.calibration.lens import calibrate_distortion
    from spiralpos.locator import CameraInfo, locate
    from spiralpos.twin import Twin

    base = Twin(pattern)
    twin = Twin(
        pattern,
        base.screen,
        replace(
            base.camera,
            k1=lens[0],
            k2=lens[1],
            distortion_centre_u_px=lens[2],
            distortion_centre_v_px=lens[3],
            p1=_tangential(lens)[0],
            p2=_tangential(lens)[1],
        ),
        base.sensor,
    )
    rng = np.random.default_rng([seed, 1])
    cal_f, cal_p = _views(twin, rng, n_cal, scale_spread=0.0)
    nominal = CameraInfo(scale_mm_per_px=0.0052)
    t0 = _clock()
    tiles = calibrate_distortion(cal_f, pattern, nominal)
    t_tiles = _clock() - t0
    flat = calibrate_camera(cal_f, cal_p, pattern, nominal, distortion=False)
    lattice_cam = calibrate_camera(cal_f, cal_p, pattern, nominal)
    t0 = _clock()
    polish_cam = calibrate_camera(cal_f, cal_p, pattern, nominal, screen_response=True, response_step=step)
    t_resp = _clock() - t0
    frames, poses = _views(twin, np.random.default_rng([seed, 2]), n_poses)
    cams = [("flat", flat), ("lattice", lattice_cam), ("polish", polish_cam)]
    if tuple(lens[2:4]) != (0.0, 0.0):  # the decentred lens: also with its centre left out
        cams.append(("centred", replace(lattice_cam, lens=replace(lattice_cam.lens, centre_px=(0.0, 0.0)))))
    fixes = {name: [locate(f, pattern, cam) for f in frames] for name, cam in cams}
    chi2 = [f.diagnostics.polish_chi2_reduced for f in fixes["polish"] if f.ok]
    timing = _timings(
        twin,
        pattern,
        polish_cam if polish_cam.distorted else replace(polish_cam, lens=replace(polish_cam.lens, k1=1e-3)),
        frames[0],
        poses[0],
    )
    print(
        f"lens {lens}: tiles {tiles.k1:.4g} / {tiles.k2:.4g} centre {tiles.centre_px}, "
        f"refined {polish_cam.lens.k1:.4g} / {polish_cam.lens.k2:.4g}",
        file=sys.stderr,
        flush=True,
    )
    return {
        "lens": lens,
        "tiles": tiles,
        "t_tiles": t_tiles,
        "t_resp": t_resp,
        "lattice_cam": lattice_cam,
        "polish_cam": polish_cam,
        "fixes": fixes,
        "poses": poses,
        "chi2": chi2,
        "timing": timing,
        "frames": cal_f,
    }


def figure(results, pattern, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spiralpos.calibration.lens import frame_lattice, tile_phases
    from spiralpos.locator import CameraInfo
    from spiralpos.locator.frontend import extract_plane

    pick = next(r for r in results if r["lens"] == (1e-3, -2e-4, 0.0, 0.0))
    k1, k2 = pick["lens"][:2]
    nominal = CameraInfo(scale_mm_per_px=0.0052)
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.8))
    ax = axs[0]
    h = w = None
    for frame in pick["frames"]:
        # each calibration frame's tiles, with that frame's own affine part taken out of the
        # measured and of the lens's displacement alike
        plane = extract_plane(frame, "auto")
        h, w = plane.shape
        lat, _, wgt = frame_lattice(plane, pattern, nominal)
        t = tile_phases(plane, wgt, lat)
        a = np.stack([np.ones_like(t["u"]), t["u"], t["v"]], axis=1)
        e_ax = lat.k_rad_per_px / lat.kappa_rad_per_px
        rho2 = (t["u"] ** 2 + t["v"] ** 2) / (0.25 * (h * h + w * w))
        du, dv = t["u"] * rho2 * (k1 + k2 * rho2), t["v"] * rho2 * (k1 + k2 * rho2)
        meas, model = np.empty_like(t["disp"]), np.empty_like(t["disp"])
        for i in (0, 1):
            for dst, y in ((meas, t["disp"][:, i]), (model, e_ax[i, 0] * du + e_ax[i, 1] * dv)):
                dst[:, i] = y - a @ np.linalg.lstsq(a, y, rcond=None)[0]
        for src, colour in ((model, "0.6"), (meas, "crimson")):
            vec = src[:, :1] * e_ax[0][None, :] + src[:, 1:] * e_ax[1][None, :]  # back to (u, v)
            q = ax.quiver(
                t["u"],
                t["v"],
                vec[:, 0],
                vec[:, 1],
                color=colour,
                angles="xy",
                scale_units="xy",
                scale=1 / 1000.0,
                width=0.003,
            )
    ax.quiverkey(q, 0.80, -0.13, 0.05, "0.05 px", labelpos="E")
    ax.plot([-w / 2, w / 2, w / 2, -w / 2, -w / 2], [-h / 2, -h / 2, h / 2, h / 2, -h / 2], color="k", lw=0.8)
    ax.set_xlim(-w / 2 - 60, w / 2 + 60)
    ax.set_ylim(h / 2 + 60, -h / 2 - 60)
    ax.set_aspect("equal")
    ax.set_title(
        f"the lattice as a ruler, {len(pick['frames'])} frames through k1 = {k1:g}, k2 = {k2:g}:\n"
        "each tile's departure (red) and the lens's (grey), affine part out, x1000",
        fontsize=9,
    )
    ax.set_xlabel("u' (px from the frame centre)")
    ax.set_ylabel("v' (px)")
    ax = axs[1]
    names = (
        ("flat", "lattice fix, lens not in camera.json", "tab:red"),
        ("lattice", "lattice fix, lens calibrated", "tab:blue"),
        ("polish", "polished fix, lens calibrated", "tab:green"),
    )
    xs = np.arange(len(results))
    for j, (key, label, colour) in enumerate(names):
        stats = [_errors(r["fixes"][key], r["poses"]) for r in results]
        worst = [st[2] if math.isfinite(st[2]) else 0.0 for st in stats]
        ax.bar(xs + (j - 1) * 0.27, worst, 0.27, label=label, color=colour)
        for x, st, r in zip(xs, stats, results):
            if st[4]:  # refused views: how many, written where the bar would be
                ax.text(
                    x + (j - 1) * 0.27,
                    1.05,
                    f"{st[4]}/{len(r['poses'])}\nrefused",
                    ha="center",
                    va="bottom",
                    fontsize=6,
                    color=colour,
                    rotation=90,
                )
    ax.axhline(5, color="k", lw=0.8, ls="--")
    ax.text(len(results) - 0.5, 5.5, "5 sigma", ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylim(1.0, None)
    ax.set_xticks(
        xs,
        [
            f"k1 {r['lens'][0]:.0e}\nk2 {r['lens'][1]:.0e}"
            + (f"\nc ({r['lens'][2]:g}, {r['lens'][3]:g})" if tuple(r["lens"][2:4]) != (0.0, 0.0) else "")
            + ("\np {:.0e}, {:.0e}".format(*_tangential(r["lens"])) if any(_tangential(r["lens"])) else "")
            for r in results
        ],
        fontsize=7,
    )
    ax.set_ylabel("largest |error| / sigma over the views")
    ax.set_title("fixes through each lens", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def report(results, args) -> str:
    lines = [
        "## Locator through distorting lenses (`benchmarks/lens.py`)",
        "",
        f"Twin frames of the paper's rig through lenses of radial distortion k1, k2 (rho = 1 in the frame's "
        f"corner, 820 px from its centre; |delta| there = 820 |k1 + k2| px), some decentred, some with "
        f"tangential terms p1, p2 (Brown-Conrady, normalised to the same 820 px).  Per lens: calibration on "
        f"{args.frames} frames at known poses (the tiles of the LCD lattice alone for k1, k2, then the pixels "
        f"with the screen response, every {args.step}th row and column), then {args.poses} random views "
        f"(scale +-5 %, any rotation) located three ways.  Errors are of ok fixes; |e| / sigma is the "
        f"largest over the views and both axes.  The polished fixes' covariance takes the tangential terms' "
        f"calibration error through each fix's own sensitivity to them (docs/locator.md section 8).",
        "",
        "| lens k1, k2 | corner px (largest) | tiles: k1, k2 (+- sigma) | refined on the pixels: k1, k2 (+- sigma) | lens not modelled: RMS x / y "
        "nm, max |e|/sigma, RMS scale error ppm (its RMS / sigma) | lattice fix: same | polished fix: same, "
        "median chi2 |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in results:
        k1, k2, cu, cv = r["lens"][:4]
        p1, p2 = _tangential(r["lens"])
        t = r["tiles"]
        pc = r["polish_cam"]
        cells = []
        for key in ("flat", "lattice", "polish"):
            ex, ey, nz, sc, nf, nsc = _errors(r["fixes"][key], r["poses"])
            cells.append(f"{ex:.2f} / {ey:.2f}, {nz:.1f}, {sc:.2f} ({nsc:.1f})" + (f", {nf} no_fix" if nf else ""))
        chi2 = float(np.median(r["chi2"])) if r["chi2"] else math.nan
        sd = np.sqrt(np.diag(np.asarray(pc.lens.covariance)))
        centre = (
            f"; centre ({cu:g}, {cv:g}) px, found ({t.centre_px[0]:.2f} +- {t.sigma_centre_px[0]:.2f}, "
            f"{t.centre_px[1]:.2f} +- {t.sigma_centre_px[1]:.2f})"
            if (cu, cv) != (0.0, 0.0)
            else ""
        )
        if (p1, p2) != (0.0, 0.0) or t.tangential != (0.0, 0.0):
            ts = t.tangential_sigma
            centre += (
                f"; p1, p2 {p1:.1e}, {p2:.1e}, found {t.tangential[0]:.3e} +- {ts[0]:.1e}, "
                f"{t.tangential[1]:.3e} +- {ts[1]:.1e}"
            )
        refined_tan = ""
        if any(pc.lens.tangential):
            refined_tan = (
                f", p1, p2 {pc.lens.tangential[0]:.4e} +- {pc.lens.tangential_sigma[0]:.1e}, "
                f"{pc.lens.tangential[1]:.4e} +- {pc.lens.tangential_sigma[1]:.1e}"
            )
        lines.append(
            f"| {k1:.1e}, {k2:.1e}{centre} | {_corner_px(r['lens']):.2f} | {t.k1:.3e} +- {t.sigma_k1:.1e}, "
            f"{t.k2:.3e} +- {t.sigma_k2:.1e} | {pc.lens.k1:.4e} +- {sd[0]:.1e}, "
            f"{pc.lens.k2:.4e} +- {sd[1]:.1e}{refined_tan} | "
            f"{cells[0]} | {cells[1]} | {cells[2]}, {chi2:.3f} |"
        )
    for r in results:
        if "centred" in r["fixes"]:
            ex, ey, nz, sc, nf, nsc = _errors(r["fixes"]["centred"], r["poses"])
            lines += [
                "",
                f"The decentred lens with its centre left out of camera.json (k1, k2 as calibrated): "
                f"lattice fixes {ex:.1f} / {ey:.1f} nm RMS, up to {nz:.0f} sigma; with it, the row above.",
            ]
    tm = [r["timing"] for r in results]
    corr = np.median([x[0] for x in tm])
    blur = np.median([x[1] for x in tm])
    ratio = np.median([x[2] / x[3] for x in tm])
    t_tiles = np.median([r["t_tiles"] for r in results])
    t_resp = np.median([r["t_resp"] for r in results])
    lines += [
        "",
        f"Cost, single thread, in the same process: the lattice correction {corr:.1f} ms = "
        f"{corr / blur:.1f} blurs (5x5 Gaussian of the frame, {blur:.2f} ms) per fix; one polish pass "
        f"through the lens {ratio:.2f}x the pass without it (interleaved, median of 4 each).  "
        f"Calibration: the tiles {t_tiles:.1f} s for {args.frames} frames, the screen response with the "
        f"lens {t_resp:.0f} s.",
        "",
        "![tiles and fixes through the lenses](img/locator-lens.png)",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    import cv2

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 lenses, 4 + 4 frames")
    ap.add_argument("--poses", type=int, default=20, help="views per lens (default 20)")
    ap.add_argument("--frames", type=int, default=8, help="calibration frames per lens (default 8)")
    ap.add_argument("--step", type=int, default=4, help="screen response: every N-th row and column (default 4)")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/")
    args = ap.parse_args(argv)
    from spiralpos import pattern_preset

    pattern = pattern_preset("default")
    lenses = LENSES
    if args.quick:
        lenses = (
            (0.0, 0.0, 0.0, 0.0),
            (1e-3, -2e-4, 0.0, 0.0),
            (1e-3, -2e-4, 25.0, -15.0),
            (0.0, 0.0, 0.0, 0.0, 1e-4, -4e-5),
        )
        args.poses, args.frames, args.step = 4, 4, 8
    results = [
        run_lens(pattern, lens, args.frames, args.poses, args.seed + i, args.step) for i, lens in enumerate(lenses)
    ]
    text = report(results, args)
    print(text)
    if not args.no_write:
        figure(results, pattern, ROOT / "docs" / "img" / "locator-lens.png")
        write_section("lens", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
