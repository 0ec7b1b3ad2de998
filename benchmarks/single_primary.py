"""Uncalibrated fixes of white and single-primary patterns, on sensors of several colour responses.

A white pattern's lattice marks where the camera sees each LCD pixel's light, which a mono
sensor's unequal weights of the R, G, B stripes move by micrometres: without camera.json
such a fix carries p/8 (9.7 um) of sigma.  A pattern with one primary lit
(``spiralpos pattern --primary green``) puts the light at that sub-pixel's centre by the
panel's layout, whatever the sensor: the uncalibrated fix uses every harmonic and reports
nanometres.  This script measures both on the twin (the paper rig, black level 1/1000),
for each sensor: N random views well inside the screen (any rotation, scale +-5 %), each
pattern rendered at the same poses with the same noise seeds, located with camera.json's
nominal scale alone.

    .venv/bin/python benchmarks/single_primary.py [--views 24] [--seed 23]

Prints one markdown table: per sensor and pattern the fixes, RMS error and RMS sigma per
axis (nm), and the largest |error| / sigma; then the red pattern's offset check (the fix
of a red frame located as if it were green is a third of a pitch off in x).
"""

from __future__ import annotations

import argparse
import math
import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

SENSORS = {
    "default mono 0.9 / 1 / 0.7": (0.9, 1.0, 0.7),
    "red-heavy 1 / 0.6 / 0.2": (1.0, 0.6, 0.2),
    "blue-heavy 0.45 / 1 / 0.85": (0.45, 1.0, 0.85),
    "warm 1 / 0.8 / 0.3": (1.0, 0.8, 0.3),
}


def views(n: int, seed: int):
    """n poses well inside the screen, any rotation, scale +-5 %, and one noise seed each."""
    from spiralpos.pose import Pose

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        pose = Pose(
            rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), 0.0052 * rng.uniform(0.95, 1.05)
        )
        out.append((pose, int(rng.integers(2**31))))
    return out


def run_case(pattern, weights, poses):
    """(errors nm (n, 2), sigmas nm (n, 2), no_fix reasons) of the uncalibrated fixes."""
    from spiralpos.locator import CameraInfo, locate
    from spiralpos.twin import SensorModel, Twin

    twin = Twin(pattern, sensor=SensorModel(mono_weights=weights))
    camera = CameraInfo(scale_mm_per_px=0.0052)
    err, sig, bad = [], [], []
    for pose, seed in poses:
        frame = twin.render(pose, np.random.default_rng(seed)).image
        fix = locate(frame, pattern, camera)
        if not fix.ok:
            bad.append(fix.reason)
            continue
        err.append((1e6 * (fix.x_mm - pose.x_mm), 1e6 * (fix.y_mm - pose.y_mm)))
        sig.append((1e6 * fix.sigma_x_mm, 1e6 * fix.sigma_y_mm))
    return np.array(err).reshape(-1, 2), np.array(sig).reshape(-1, 2), bad


def fmt(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=24)
    ap.add_argument("--seed", type=int, default=23)
    args = ap.parse_args(argv)

    from dataclasses import replace

    from spiralpos import pattern_preset

    white = pattern_preset()
    green = replace(white, primary="green")
    red = replace(white, primary="red")
    poses = views(args.views, args.seed)
    print(f"{args.views} random views per row, camera.json with the nominal scale alone (uncalibrated)\n")
    print(
        "| sensor (R / G / B) | pattern | fixes | RMS error x / y (nm) | mean error x (nm) | RMS sigma x / y (nm) | max abs(error) / sigma |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, w in SENSORS.items():
        for pname, pat in (("white", white), ("green", green)):
            e, s, bad = run_case(pat, w, poses)
            rms = np.sqrt(np.mean(e**2, axis=0))
            srms = np.sqrt(np.mean(s**2, axis=0))
            z = float(np.max(np.abs(e) / s)) if len(e) else math.nan
            print(
                f"| {name} | {pname} | {len(e)} of {len(poses)} | {fmt(rms[0])} / {fmt(rms[1])} | "
                f"{fmt(float(np.mean(e[:, 0])))} | {fmt(srms[0])} / {fmt(srms[1])} | {z:.2f} |",
                flush=True,
            )
            for r in bad:
                print(f"  no_fix: {r}")
    # the red pattern: located as red (its offset by the layout), and as if it were green
    # (offset 0): the second is off by the red stripe's place, -p/3
    w = SENSORS["red-heavy 1 / 0.6 / 0.2"]
    e, s, bad = run_case(red, w, poses[:8])
    p_nm = 1e6 * white.screen.pitch_mm
    print(
        f"\nred pattern, red-heavy sensor, 8 views: RMS error x / y {fmt(np.sqrt(np.mean(e[:, 0] ** 2)))} / "
        f"{fmt(np.sqrt(np.mean(e[:, 1] ** 2)))} nm, RMS sigma x {fmt(np.sqrt(np.mean(s[:, 0] ** 2)))} nm; "
        f"the red stripe's centre is p/3 = {p_nm / 3:.1f} nm left of the pixel's"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
