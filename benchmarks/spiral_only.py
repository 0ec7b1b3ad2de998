"""Benchmark of the spiral-only fallback: how often it fixes, how far off, and never a lie.

Writes the ``locate-spiral-only`` section of docs/performance.md.  Run from the repository
root:

    .venv/bin/python benchmarks/spiral_only.py                  # 300 poses per rig, ~5 min
    .venv/bin/python benchmarks/spiral_only.py --quick --no-write     # 30 poses per rig

The fallback is what the locator does when the LCD lattice is not resolved (low
magnification, defocus): the scale then comes from camera.json, and the rotation from the
spiral, which an N-arm zone knows only modulo 2 pi / N.  Each random pose (whole screen,
any rotation, scale +-10 %) is located with ``method="spiral-only"`` under three states of
knowledge: the scale told to 0.1 % and no rotation; the same with the rig's rotation told
to +-0.05 rad (``CameraInfo.rotation.rotation_rad``); the scale told to 1 % with the rotation.  The
told values are off the truth by a random amount inside their tolerance, as a rig's would
be.  Two rigs: the paper's (5.2 um/px) and the low-magnification one (19.5 um/px, its
field of view 25 x 20 mm), where the fallback is meant to be used.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import blur_ms, write_section  # noqa: E402

RIGS = ("paper", "low-mag")
# (label, scale tolerance told, rotation told?)
KNOWLEDGE = (
    ("scale 0.1 %, no rotation", 0.002, False),
    ("scale 0.1 %, rotation +-0.05 rad", 0.002, True),
    ("scale 1 %, rotation +-0.05 rad", 0.01, True),
)
ROTATION_TOLERANCE_RAD = 0.05
WRONG_SIGMAS = 5.0


def _pose(rng, pattern, nominal):
    from spiralpos.pose import Pose

    return Pose(
        float(rng.uniform(0, pattern.screen.width_mm)),
        float(rng.uniform(0, pattern.screen.height_mm)),
        float(rng.uniform(-math.pi, math.pi)),
        nominal * float(rng.uniform(0.9, 1.1)),
    )


def run_rig(rig_name: str, n: int, seed: int, every_s: float = 30.0) -> dict:
    """Locate n random poses of one rig under every state of KNOWLEDGE; per-state rows."""
    import cv2

    from spiralpos.locator import CameraInfo, locate
    from spiralpos.presets import rig_preset

    cv2.setNumThreads(1)
    rig = rig_preset(rig_name)
    twin = rig.twin()
    pattern = twin.pattern
    nominal = twin.camera.nominal_scale_mm_per_px
    rows = {k[0]: [] for k in KNOWLEDGE}
    t0 = last = time.perf_counter()
    for i in range(n):
        rng = np.random.default_rng([seed, i])
        pose = _pose(rng, pattern, nominal)
        frame = twin.render(pose, rng).image
        if i == 0:
            locate(frame, pattern, CameraInfo(scale_mm_per_px=nominal), method="spiral-only")  # compile, warm
        blur = blur_ms(frame)
        for label, tol, with_rot in KNOWLEDGE:
            told_scale = pose.scale_mm_per_px * (1.0 + float(rng.uniform(-tol, tol)) / 3.0)
            kw = {}
            if with_rot:
                kw = dict(
                    rotation_rad=pose.theta_rad + float(rng.uniform(-0.8, 0.8)) * ROTATION_TOLERANCE_RAD,
                    rotation_tolerance_rad=ROTATION_TOLERANCE_RAD,
                )
            cam = CameraInfo(scale_mm_per_px=told_scale, scale_tolerance=tol, **kw)
            t = time.process_time()
            fix = locate(frame, pattern, cam, method="spiral-only")
            ms = 1e3 * (time.process_time() - t)
            row = {"ok": fix.ok, "reason": fix.reason, "ms": ms, "blur": blur}
            if fix.ok:
                ex, ey = fix.x_mm - pose.x_mm, fix.y_mm - pose.y_mm
                row.update(
                    err_um=1e3 * math.hypot(ex, ey),
                    zx=ex / fix.sigma_x_mm,
                    zy=ey / fix.sigma_y_mm,
                    sig_um=1e3 * math.hypot(fix.sigma_x_mm, fix.sigma_y_mm),
                )
                if max(abs(row["zx"]), abs(row["zy"])) > WRONG_SIGMAS:
                    print(
                        f"  WRONG {rig_name} pose {i} {pose} told {cam.scale_mm_per_px}, {cam.rotation.rotation_rad}: "
                        f"fix ({fix.x_mm}, {fix.y_mm}, {fix.theta_rad}) z ({row['zx']:.1f}, {row['zy']:.1f})",
                        file=sys.stderr,
                        flush=True,
                    )
            rows[label].append(row)
        now = time.perf_counter()
        if now - last >= every_s or i + 1 == n:
            last = now
            print(f"  {rig_name}: {i + 1}/{n} poses, elapsed {now - t0:.0f} s", file=sys.stderr, flush=True)
    return rows


def _reason_key(reason: str) -> str:
    return reason.split("(")[0].split(":")[0].strip()


def summarise(rig_name: str, rows: dict) -> list[str]:
    out = []
    for label, rs in rows.items():
        ok = [r for r in rs if r["ok"]]
        wrong = [r for r in ok if max(abs(r["zx"]), abs(r["zy"])) > WRONG_SIGMAS]
        err = np.array([r["err_um"] for r in ok]) if ok else np.array([math.nan])
        z = np.array([[r["zx"], r["zy"]] for r in ok]) if ok else np.full((1, 2), math.nan)
        sig = np.array([r["sig_um"] for r in ok]) if ok else np.array([math.nan])
        ratio = np.median([r["ms"] / r["blur"] for r in rs])
        reasons = Counter(_reason_key(r["reason"]) for r in rs if not r["ok"])
        top = "; ".join(f"{k} ({v})" for k, v in reasons.most_common(3)) or "-"
        out.append(
            f"| {rig_name} | {label} | {len(ok)} of {len(rs)} ({100 * len(ok) / len(rs):.0f} %) | "
            f"{len(wrong)} | {np.median(err):.1f} / {np.percentile(err, 90):.1f} um | "
            f"{np.median(sig):.0f} um | {math.sqrt(np.nanmean(z[:, 0] ** 2)):.2f}, "
            f"{math.sqrt(np.nanmean(z[:, 1] ** 2)):.2f} | {ratio:.0f} | {top} |"
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="30 poses per rig")
    ap.add_argument("--poses", type=int, default=300, help="random poses per rig (default 300)")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--rigs", default=",".join(RIGS), help=f"comma-separated (default {','.join(RIGS)})")
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/performance.md")
    args = ap.parse_args(argv)
    if args.quick:
        args.poses = 30
    if args.poses < 1:
        ap.error("--poses must be >= 1")
    t0 = time.perf_counter()
    lines = []
    rigs = [r.strip() for r in args.rigs.split(",") if r.strip()]
    for rig in rigs:
        lines += summarise(rig, run_rig(rig, args.poses, args.seed))
    minutes = (time.perf_counter() - t0) / 60.0
    md = "\n".join(
        [
            "## Spiral-only fallback (`benchmarks/spiral_only.py`)",
            "",
            f"{args.poses} random poses per rig over the whole screen (any rotation, scale +-10 %), one twin frame "
            'each, located with `method="spiral-only"` (what the locator falls back to when the LCD lattice is '
            "not resolved) under three states of knowledge; the told scale and rotation are off the truth by a "
            "random amount within their tolerance.  Wrong: ok with an error above "
            f"{WRONG_SIGMAS:g} sigma on either axis.  Run time {minutes:.1f} min, one thread.",
            "",
            "| rig | told | ok | wrong | error median / 90 % | sigma median | error / sigma RMS (x, y) | "
            "time / blur (median) | no_fix reasons (top 3) |",
            "|---|---|---|---|---|---|---|---|---|",
            *lines,
            "",
            "Without a rotation, a view of the 15-arm zone (or of the 5- and 15-arm zones together) looks the same "
            "from its copies turned about the spiral centre by 24 (72) degrees: only views that see the single-arm "
            "zone or an edge of the screen can be fixed, and the rest are refused as ambiguous "
            "(`integrity.symmetric_views`).  With the rig's rotation in camera.json the copies are excluded: a copy "
            "counts while its rotation is within the told one's tolerance plus scale_tolerance / b (the told "
            "scale's error turns the fit along the self-similarity), so 24 degrees are told apart with the scale "
            "to 0.1 % (0.09 rad of slack) but not always with it to 1 % (0.25 rad).  "
            "The sigma carries the told scale's uncertainty along the spiral's self-similarity (docs/locator.md, "
            "section 6), hence error / sigma well below 1 when the scale is told better than its tolerance says.",
        ]
    )
    print(md)
    if not args.no_write:
        print(f"wrote {write_section('locate-spiral-only', md)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
