"""Benchmark: frames read out row by row while the camera moves (a rolling shutter).

Writes the ``locate-rolling-shutter-readout`` section of docs/performance.md and
docs/img/locator-rolling-shutter.png.  Twin frames of the paper rig taken while the camera
moves 0-2 px (image) in a random direction during the readout (row r at (r + 1/2) / H of the
move, a short exposure), judged against the centre row's pose; each frame located cold with
the calibrated camera.json as it is (a global shutter) and with ``rolling_shutter`` set in it.
The readout's motion the locator reads is compared with the twin's.  Run from the repository
root:

    .venv/bin/python benchmarks/rolling_shutter.py [--quick] [--poses N] [--no-write]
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
LENGTHS_PX = (0.0, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 1.5, 2.0)
WRONG_SIGMAS = 5.0


def image_motion_px(start, end, shape_hw) -> np.ndarray:
    """How far a screen point near the view's centre moves in the image from start to end, px."""
    from spiralpos.pose import screen_to_camera_px

    p = np.array([0.5 * (start.x_mm + end.x_mm), 0.5 * (start.y_mm + end.y_mm)])
    return np.asarray(screen_to_camera_px(end, p, shape_hw)) - np.asarray(screen_to_camera_px(start, p, shape_hw))


def run(twin, cameras: dict, n: int, seed: int, lengths) -> list[dict]:
    """One row per (pose, length, camera): the fix's error, sigma, status and readout reading."""
    from robustness import _pose, _straight_move
    from spiralpos.locator import locate

    pattern, nominal = twin.pattern, twin.camera.nominal_scale_mm_per_px
    rows = []
    t0 = time.perf_counter()
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        pose = _pose(rng, pattern, nominal)
        for length in lengths:
            start, end = _straight_move(pose, length, float(rng.uniform(-math.pi, math.pi)))
            r = (twin.render(start, rng, motion_to=end, rolling_shutter=True) if length > 0 else
                 twin.render(pose, rng))
            true_d = image_motion_px(start, end, r.image.shape) if length > 0 else np.zeros(2)
            for name, cam in cameras.items():
                f = locate(r.image, pattern, cam)
                row = {"i": i, "length": length, "camera": name, "ok": f.ok, "reason": f.reason, "true_d": true_d}
                if f.ok:
                    ex, ey = f.x_mm - r.pose.x_mm, f.y_mm - r.pose.y_mm
                    row.update(err_nm=1e6 * math.hypot(ex, ey), z=max(abs(ex) / f.sigma_x_mm, abs(ey) / f.sigma_y_mm),
                               sigma_nm=1e6 * math.hypot(f.sigma_x_mm, f.sigma_y_mm),
                               d=np.array(f.diagnostics.readout_motion_px), corrected=f.diagnostics.readout_corrected)
                rows.append(row)
        print(f"  rolling shutter: {i + 1}/{n} poses, elapsed {time.perf_counter() - t0:.0f} s", file=sys.stderr,
              flush=True)
    return rows


def table(rows, lengths) -> list[str]:
    out = ["| motion during the readout | camera.json | ok | wrong | largest error / sigma | largest error | "
           "median sigma | readout read: corrected, error RMS / largest (px) |", "|---|---|---|---|---|---|---|---|"]
    for length in lengths:
        for name in ("global shutter", "rolling_shutter"):
            sel = [r for r in rows if r["length"] == length and r["camera"] == name]
            ok = [r for r in sel if r["ok"]]
            wrong = sum(r["z"] > WRONG_SIGMAS for r in ok)
            z = max((r["z"] for r in ok), default=math.nan)
            err = max((r["err_nm"] for r in ok), default=math.nan)
            sig = float(np.median([r["sigma_nm"] for r in ok])) if ok else math.nan
            read = "-"
            if name == "rolling_shutter" and ok:
                de = np.array([np.hypot(*(r["d"] - r["true_d"])) for r in ok])
                read = (f"{sum(r['corrected'] for r in ok)} of {len(ok)}, {math.sqrt(float(np.mean(de ** 2))):.4f} / "
                        f"{float(de.max()):.4f}")
            f = (lambda v, k: "-" if not math.isfinite(v) else f"{v:.{k}f}")
            out.append(f"| {length:g} px | {name} | {len(ok)} of {len(sel)} | {wrong} | {f(z, 2)} | {f(err, 1)} nm | "
                       f"{f(sig, 1)} nm | {read} |")
    return out


def figure(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    rs = [r for r in rows if r["camera"] == "rolling_shutter" and r["ok"]]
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
    for name, mk in (("global shutter", "s"), ("rolling_shutter", "o")):
        sel = [r for r in rows if r["camera"] == name and r["ok"]]
        ax[1].semilogx([max(r["length"], 5e-3) for r in sel], [r["z"] for r in sel], mk, ms=3, alpha=0.6,
                       label=f"camera.json: {name}")
    ax[1].axhline(WRONG_SIGMAS, color="red", lw=0.8, ls="--", label="wrong above 5 sigma")
    ax[1].set_xlabel("motion during the readout, px (still frames at 5e-3)")
    ax[1].set_ylabel("|error| / sigma (ok fixes)")
    ax[1].set_title("fixes (refused ones not shown)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 poses")
    ap.add_argument("--poses", type=int, default=20)
    ap.add_argument("--lengths", type=lambda t: [float(v) for v in t.split(",")], default=list(LENGTHS_PX),
                    help="comma-separated motions during the readout, px (default %(default)s)")
    ap.add_argument("--seed", type=int, default=2031)
    ap.add_argument("--calibration-frames", type=int, default=12)
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/performance.md or the figure")
    args = ap.parse_args(argv)
    if args.quick:
        args.poses = 4
    if args.poses < 1 or args.calibration_frames < 2 or not args.lengths or min(args.lengths) < 0:
        ap.error("--poses >= 1, --calibration-frames >= 2 and lengths >= 0")
    import cv2

    from locate import calibrated_default_twin

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    twin, camera = calibrated_default_twin(args.seed + 1, args.calibration_frames)
    cameras = {"global shutter": camera, "rolling_shutter": replace(camera, rolling_shutter=True)}
    rows = run(twin, cameras, args.poses, args.seed, args.lengths)
    minutes = (time.perf_counter() - t0) / 60.0
    rs_ok = [r for r in rows if r["camera"] == "rolling_shutter" and r["ok"]]
    wrong = {name: sum(r["ok"] and r["z"] > WRONG_SIGMAS for r in rows if r["camera"] == name) for name in cameras}
    md = ["## Rolling shutter: the readout modelled (`benchmarks/rolling_shutter.py`)", "",
          f"{args.poses} random poses of the paper rig's twin (8 mm inside the screen's edges, any rotation, scale "
          "+-10 %), each read out while the camera moved the given length (image px, a random direction) during the "
          "readout of a rolling shutter (row r at (r + 1/2) / H of the move; a short exposure), judged against the "
          "centre row's pose; cold fixes with the camera.json calibrated on "
          f"{args.calibration_frames} still frames as it is (a global shutter) and with `rolling_shutter` set.  "
          f"Wrong: ok with an error above {WRONG_SIGMAS:g} sigma.  The readout's motion read is "
          "`Diagnostics.readout_motion_px` against the twin's motion of the view's centre; 'corrected': the fix "
          "models it (a reading above `rolling_shutter.READOUT_GATE_PX`), else it is the square lattice's with the "
          f"reading's effect in its sigma (docs/locator.md, section 5).  Run time {minutes:.1f} min, one thread.", "",
          *table(rows, args.lengths), "",
          f"Wrong fixes: {wrong['global shutter']} with a global shutter in camera.json, {wrong['rolling_shutter']} "
          f"with `rolling_shutter` ({len(rs_ok)} ok fixes).", "",
          "![readout motion read, and the fixes' errors](img/locator-rolling-shutter.png)"]
    text = "\n".join(md)
    print(text)
    if not args.no_write:
        figure(rows, ROOT / "docs" / "img" / "locator-rolling-shutter.png")
        print(f"wrote {write_section('locate-rolling-shutter-readout', text)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
