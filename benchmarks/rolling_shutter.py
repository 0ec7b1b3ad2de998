"""Benchmark: frames read out row by row while the camera moves (a rolling shutter).

Writes the ``locate-rolling-shutter-readout`` section of docs/performance.md and
docs/img/locator-rolling-shutter.png.  Twin frames of the paper rig taken while the camera
moves 0-4 px (image) in a random direction during the readout (row r at (r + 1/2) / H of the
move, a short exposure), judged against the centre row's pose; each frame located cold with
the calibrated camera.json as it is (a global shutter) and with ``rolling_shutter`` set in it.
The readout's motion the locator reads is compared with the twin's.  Then frames whose rows
are exposed over part of the move (the readout and a smear within each row), located with
the rolling-shutter camera.json; and frames whose image's speed changes during the
readout.  Run from the repository root:

    .venv/bin/python benchmarks/rolling_shutter.py [--quick] [--poses N] [--lengths L,...] [--exposed D:E,...|none]
        [--ramped D:R,...|none] [--no-write]
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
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
LENGTHS_PX = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
# (motion during the readout px, each row's exposure as a fraction of the whole move): rows
# exposed while the readout goes on, as a real rolling shutter's (the twin's exposure_fraction)
EXPOSED = ((0.5, 0.25), (0.5, 0.5), (2.0, 0.25), (2.0, 0.5))
# (motion during the readout px, speed ramp[, exposure fraction]): the image's speed going
# from (1 - ramp) to (1 + ramp) times its mean (the twin's speed_ramp; a short exposure, or
# each row exposed over the fraction of the move)
RAMPED = ((0.2, 0.9), (1.0, 0.9), (2.0, 0.9), (1.0, -0.5), (1.0, 0.9, 0.5), (2.0, -0.9, 0.25))
WRONG_SIGMAS = 5.0


def image_motion_px(start, end, shape_hw) -> np.ndarray:
    """How far a screen point near the view's centre moves in the image from start to end, px."""
    from spiralpos.pose import screen_to_camera_px

    p = np.array([0.5 * (start.x_mm + end.x_mm), 0.5 * (start.y_mm + end.y_mm)])
    return np.asarray(screen_to_camera_px(end, p, shape_hw)) - np.asarray(screen_to_camera_px(start, p, shape_hw))


def run(twin, cameras: dict, n: int, seed: int, lengths, exposed=(), ramped=()) -> list[dict]:
    """One row per (pose, length, camera): the fix's error, sigma, status and readout reading;
    and per (pose, readout motion, exposure fraction) in ``exposed``, with the rolling-shutter
    camera.json only (``exposure`` in the row; 0 for the short exposure), and likewise per
    (pose, readout motion, speed ramp) in ``ramped`` (``ramp``)."""
    from robustness import _pose, _straight_move
    from spiralpos.locator import locate

    pattern, nominal = twin.pattern, twin.camera.nominal_scale_mm_per_px
    rows = []
    t0 = time.perf_counter()
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        pose = _pose(rng, pattern, nominal)
        rs_only = {"rolling_shutter": cameras["rolling_shutter"]}
        cases = [(length, 0.0, 0.0, cameras) for length in lengths]
        cases += [(d, e, 0.0, rs_only) for d, e in exposed]
        cases += [(d, rest[0] if rest else 0.0, ramp, rs_only) for d, ramp, *rest in ramped]
        for length, e, ramp, cams in cases:
            # the whole move: (1 - e) of it during the readout, e within each row's exposure
            path = length / (1.0 - e)
            start, end = _straight_move(pose, path, float(rng.uniform(-math.pi, math.pi)))
            r = (
                twin.render(start, rng, motion_to=end, rolling_shutter=True, exposure_fraction=e, speed_ramp=ramp)
                if length > 0
                else twin.render(pose, rng)
            )
            true_d = (1.0 - e) * image_motion_px(start, end, r.image.shape) if length > 0 else np.zeros(2)
            for name, cam in cams.items():
                f = locate(r.image, pattern, cam)
                row = {
                    "i": i,
                    "length": length,
                    "exposure": e,
                    "ramp": ramp,
                    "camera": name,
                    "ok": f.ok,
                    "reason": f.reason,
                    "true_d": true_d,
                }
                if f.ok:
                    ex, ey = f.x_mm - r.pose.x_mm, f.y_mm - r.pose.y_mm
                    row.update(
                        err_nm=1e6 * math.hypot(ex, ey),
                        z=max(abs(ex) / f.sigma_x_mm, abs(ey) / f.sigma_y_mm),
                        sigma_nm=1e6 * math.hypot(f.sigma_x_mm, f.sigma_y_mm),
                        d=np.array(f.diagnostics.readout_motion_px),
                        corrected=f.diagnostics.readout_corrected,
                        accel=f.diagnostics.readout_accel_corrected,
                        speed_change=np.array(f.diagnostics.readout_speed_change_px),
                        # the rows' mean positions' curvature in the readout's time: 2 r (1 - e)
                        # of the readout's motion (s(t) = t + r (t^2 - t), c_r = e/2 + (1 - e) t)
                        true_change=2.0 * ramp * (1.0 - e) * true_d,
                    )
                rows.append(row)
        print(
            f"  rolling shutter: {i + 1}/{n} poses, elapsed {time.perf_counter() - t0:.0f} s",
            file=sys.stderr,
            flush=True,
        )
    return rows


def table(rows, lengths) -> list[str]:
    out = [
        "| motion during the readout | camera.json | ok | wrong | largest error / sigma | largest error | "
        "median sigma | readout read: corrected, error RMS / largest (px) | no_fix reasons |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for length in lengths:
        for name in ("global shutter", "rolling_shutter"):
            sel = [
                r
                for r in rows
                if r["length"] == length and r["camera"] == name and r["exposure"] == 0.0 and r["ramp"] == 0.0
            ]
            out.append(
                "| "
                + " | ".join(
                    [
                        f"{length:g} px",
                        name,
                        *_cells(sel, name == "rolling_shutter"),
                        _reasons([r for r in sel if not r["ok"]]),
                    ]
                )
                + " |"
            )
    return out


def exposed_table(rows, exposed) -> list[str]:
    out = [
        "| motion during the readout | rows exposed over | smear within a row | ok | wrong | largest error / sigma "
        "| largest error | median sigma | readout read: corrected, error RMS / largest (px) | no_fix reasons |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d, e in exposed:
        sel = [r for r in rows if r["length"] == d and r["exposure"] == e and r["ramp"] == 0.0]
        cells = [
            f"{d:g} px",
            f"{e:g} of the move",
            f"{d * e / (1.0 - e):.2g} px",
            *_cells(sel, True),
            _reasons([r for r in sel if not r["ok"]]),
        ]
        out.append("| " + " | ".join(cells) + " |")
    return out


def ramped_table(rows, ramped) -> list[str]:
    out = [
        "| motion during the readout | speed ramp | ok | wrong | largest error / sigma | largest error | median sigma "
        "| readout read (its linear part, against the end-to-end motion): corrected, error RMS / largest (px) "
        "| speed change read (A H^2): corrected, error RMS (px) | no_fix reasons |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d, ramp, *rest in ramped:
        e = rest[0] if rest else 0.0
        sel = [r for r in rows if r["length"] == d and r["ramp"] == ramp and r["exposure"] == e]
        ok = [r for r in sel if r["ok"]]
        change = "-"
        if ok:
            de = np.array([np.hypot(*(r["speed_change"] - r["true_change"])) for r in ok])
            change = f"{sum(r['accel'] for r in ok)} of {len(ok)}, {math.sqrt(float(np.nanmean(de**2))):.3f}"
        speed = f"{1 - ramp:g} to {1 + ramp:g} x the mean" + (f", rows exposed over {e:g} of the move" if e else "")
        cells = [f"{d:g} px", speed, *_cells(sel, True), change, _reasons([r for r in sel if not r["ok"]])]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _reasons(failed) -> str:
    """The two commonest no_fix reasons, numbers as N."""
    import re
    from collections import Counter

    if not failed:
        return "-"
    c = Counter(re.sub(r"[-+]?\d+(\.\d+)?", "N", r["reason"])[:70] for r in failed)
    return "; ".join(f"{k} ({v})" for k, v in c.most_common(2))


def _cells(sel, readout: bool) -> list[str]:
    """A case's cells: ok fixes, wrong ones, largest error / sigma and error, median sigma,
    and (``readout``) the readout's reading against the twin's."""
    ok = [r for r in sel if r["ok"]]
    wrong = sum(r["z"] > WRONG_SIGMAS for r in ok)
    z = max((r["z"] for r in ok), default=math.nan)
    err = max((r["err_nm"] for r in ok), default=math.nan)
    sig = float(np.median([r["sigma_nm"] for r in ok])) if ok else math.nan
    read = "-"
    if readout and ok:
        de = np.array([np.hypot(*(r["d"] - r["true_d"])) for r in ok])
        read = (
            f"{sum(r['corrected'] for r in ok)} of {len(ok)}, {math.sqrt(float(np.mean(de**2))):.4f} / "
            f"{float(de.max()):.4f}"
        )

    def f(v, k):
        return "-" if not math.isfinite(v) else f"{v:.{k}f}"

    return [f"{len(ok)} of {len(sel)}", str(wrong), f(z, 2), f"{f(err, 1)} nm", f"{f(sig, 1)} nm", read]


def figure(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    # the readout's motion has one value only for a uniform move: the ramped frames left out
    rs = [r for r in rows if r["camera"] == "rolling_shutter" and r["ok"] and r["ramp"] == 0.0]
    t = np.array([np.hypot(*r["true_d"]) for r in rs])
    m = np.array([np.hypot(*r["d"]) for r in rs])
    e = np.array([np.hypot(*(r["d"] - r["true_d"])) for r in rs])
    ax[0].loglog(np.maximum(t, 1e-3), np.maximum(m, 1e-4), "o", ms=3, alpha=0.6, label="|read|")
    ax[0].loglog(np.maximum(t, 1e-3), np.maximum(e, 1e-4), "x", ms=3, alpha=0.6, label="|read - true|")
    ax[0].axhline(0.006, color="grey", lw=0.8, ls="--", label="corrected above (0.006 px)")
    ax[0].set_xlabel("true image motion during the readout, px (still frames at 1e-3)")
    ax[0].set_ylabel("px")
    ax[0].set_title("readout motion read by the locator")
    ax[0].legend(fontsize=8)
    for name, mk, kind, label in (
        ("global shutter", "s", "uniform", "camera.json: global shutter"),
        ("rolling_shutter", "o", "uniform", "camera.json: rolling_shutter"),
        ("rolling_shutter", "^", "exposed", "rolling_shutter, rows exposed over part of it"),
        ("rolling_shutter", "v", "ramped", "rolling_shutter, the speed ramped"),
    ):
        sel = [r for r in rows if r["camera"] == name and r["ok"] and _kind(r) == kind]
        if sel:
            ax[1].semilogx(
                [max(r["length"], 5e-3) for r in sel], [r["z"] for r in sel], mk, ms=3, alpha=0.6, label=label
            )
    ax[1].axhline(WRONG_SIGMAS, color="red", lw=0.8, ls="--", label="wrong above 5 sigma")
    ax[1].set_xlabel("motion during the readout, px (still frames at 5e-3)")
    ax[1].set_ylabel("|error| / sigma (ok fixes)")
    ax[1].set_title("fixes (refused ones not shown)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _kind(row) -> str:
    return "ramped" if row["ramp"] != 0.0 else "exposed" if row["exposure"] > 0.0 else "uniform"


def _pairs(text: str) -> list[tuple[float, ...]]:
    if text.strip().lower() == "none":
        return []
    return [tuple(float(v) for v in item.split(":")) for item in text.split(",")]


def _triples(text: str) -> list[tuple[float, ...]]:
    """MOTION:RAMP[:FRACTION] items."""
    got = _pairs(text)
    if any(len(t) not in (2, 3) for t in got):
        raise argparse.ArgumentTypeError("items are MOTION:RAMP or MOTION:RAMP:FRACTION")
    return got


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 poses")
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument(
        "--lengths",
        type=lambda t: [float(v) for v in t.split(",")],
        default=list(LENGTHS_PX),
        help="comma-separated motions during the readout, px (default %(default)s)",
    )
    ap.add_argument(
        "--exposed",
        type=_pairs,
        default=list(EXPOSED),
        help="comma-separated MOTION:FRACTION cases of rows exposed over a fraction of the move "
        "(rolling-shutter camera.json only), or 'none' (default %(default)s)",
    )
    ap.add_argument(
        "--ramped",
        type=_triples,
        default=list(RAMPED),
        help="comma-separated MOTION:RAMP[:FRACTION] cases of a speed ramped during the readout, the "
        "rows exposed over FRACTION of the move (default 0, a short exposure; rolling-shutter "
        "camera.json only), or 'none' (default %(default)s)",
    )
    ap.add_argument("--seed", type=int, default=2031)
    ap.add_argument("--calibration-frames", type=int, default=12)
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/performance.md or the figure")
    args = ap.parse_args(argv)
    if args.quick:
        args.poses = 4
    if args.poses < 1 or args.calibration_frames < 2 or not args.lengths or min(args.lengths) < 0:
        ap.error("--poses >= 1, --calibration-frames >= 2 and lengths >= 0")
    if any(not (d > 0 and 0 < e < 1) for d, e in args.exposed):
        ap.error("--exposed: motions > 0 and fractions in (0, 1)")
    if any(not (t[0] > 0 and -1 < t[1] < 1 and t[1] != 0 and (len(t) == 2 or 0 <= t[2] < 1)) for t in args.ramped):
        ap.error("--ramped: motions > 0, ramps in (-1, 1) and not 0, fractions in [0, 1)")
    import cv2

    from locate import calibrated_default_twin

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    twin, camera = calibrated_default_twin(args.seed + 1, args.calibration_frames)
    cameras = {
        "global shutter": camera,
        "rolling_shutter": replace(camera, readout=replace(camera.readout, rolling_shutter=True)),
    }
    rows = run(twin, cameras, args.poses, args.seed, args.lengths, args.exposed, args.ramped)
    minutes = (time.perf_counter() - t0) / 60.0
    rs_ok = [r for r in rows if r["camera"] == "rolling_shutter" and r["ok"]]
    wrong = {name: sum(r["ok"] and r["z"] > WRONG_SIGMAS for r in rows if r["camera"] == name) for name in cameras}
    md = [
        "## Rolling shutter: the readout modelled (`benchmarks/rolling_shutter.py`)",
        "",
        f"{args.poses} random poses of the paper rig's twin (8 mm inside the screen's edges, any rotation, scale "
        "+-10 %), each read out while the camera moved the given length (image px, a random direction) during the "
        "readout of a rolling shutter (row r at (r + 1/2) / H of the move; a short exposure), judged against the "
        "centre row's pose; cold fixes with the camera.json calibrated on "
        f"{args.calibration_frames} still frames as it is (a global shutter) and with `rolling_shutter` set.  "
        f"Wrong: ok with an error above {WRONG_SIGMAS:g} sigma.  The readout's motion read is "
        "`Diagnostics.readout_motion_px` against the twin's motion of the view's centre; 'corrected': the fix "
        "models it (a reading above `rolling_shutter.READOUT_GATE_PX`), else it is the square lattice's with the "
        f"reading's effect in its sigma (docs/locator.md, section 5).  Run time {minutes:.1f} min, one thread.",
        "",
        *table(rows, args.lengths),
        "",
    ]
    if args.exposed:
        md += [
            "Rows exposed while the readout goes on, as a real rolling shutter's: each row over the given fraction "
            "e of the whole move (the twin's `exposure_fraction`), so the image moves (1 - e) of it during the "
            "readout (the first column) and smears e of it within each row; the same poses, the rolling-shutter "
            "camera.json.",
            "",
            *exposed_table(rows, args.exposed),
            "",
        ]
    if args.ramped:
        md += [
            "The image's speed changing during the readout (a stage accelerating or settling; the twin's "
            "`speed_ramp`: from (1 - r) to (1 + r) times its mean; a short exposure, or each row exposed over the "
            "given fraction of the move), judged against the centre row's (mean) pose; the same "
            "poses, the rolling-shutter camera.json.  The speed change is read from the lattice's phase curvature "
            "and corrected beyond `rolling_shutter.ACCEL_GATE_PX` (docs/locator.md, section 5).",
            "",
            *ramped_table(rows, args.ramped),
            "",
        ]
    md += [
        f"Wrong fixes: {wrong['global shutter']} with a global shutter in camera.json, {wrong['rolling_shutter']} "
        f"with `rolling_shutter` ({len(rs_ok)} ok fixes).",
        "",
        "![readout motion read, and the fixes' errors](img/locator-rolling-shutter.png)",
    ]
    text = "\n".join(md)
    print(text)
    if not args.no_write:
        figure(rows, ROOT / "docs" / "img" / "locator-rolling-shutter.png")
        print(f"wrote {write_section('locate-rolling-shutter-readout', text)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
