"""Closed-loop positioning on the simulated rig: the issue's targets.

5 % missed steps, 3 um backlash, 2 % dropped frames; N random moves over the stroke
(the soft-limit rectangle); every move must end within the tolerance (0.25 um, or one
step where a step is coarser) with no command outside the soft limits.  The truth is
the simulated carriage position, not the fix.  Dead reckoning over the same targets is
the comparison.  Usage: ``python benchmarks/control.py [--quick] [--moves N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from spiralpos.control import ControlError, Controller, DeadReckoning, calibrate_stage
from spiralpos.control.rig import sim_rig

from _report import write_section

FAULTS = {"missed_step_probability": 0.05, "backlash_um": 3.0, "drop_probability": 0.02}


def _pct(a, q):
    return float(np.percentile(a, q))


def run_loop(n: int, seed: int, locator: str = "stub"):
    rig = sim_rig(seed, locator=locator, **FAULTS)
    rig.stage.enable()
    rig.camera.open()
    cal = calibrate_stage(rig.stage, rig.camera, rig.locate).calibration
    ctl = Controller(rig.stage, rig.camera, rig.locate, cal, clock=rig.clock)
    rng = np.random.default_rng(seed + 1)
    box = ctl.reachable_box_mm(0)
    lo, hi = box.min(0), box.max(0)
    lims = rig.stage.limits_steps
    errs, meas, its, secs, walls, outside, failures, refused = [], [], [], [], [], 0, [], 0
    targets, loc = [], []
    while len(targets) < n:  # uniform over the soft-limit rectangle (turned 4 mrad)
        p = rng.uniform(lo, hi)
        try:
            ctl.target_steps(*p)
        except ValueError:
            refused += 1
            continue
        targets.append(p)
    t0 = time.perf_counter()
    for x, y in targets:
        try:
            res = ctl.move_to(x, y)
        except ControlError as exc:
            failures.append(exc.cause)
            res = exc.result
        for r in res.trace:
            for k, (c, d) in enumerate(((r.counter_x, r.command_x), (r.counter_y, r.command_y))):
                if not lims[k][0] <= c + d <= lims[k][1]:
                    outside += 1
        true_xy = rig.true_xy_mm()
        errs.append(float(np.hypot(*(true_xy - (x, y)))) * 1e3)
        loc.append(float(np.hypot(*(true_xy - (res.x_mm, res.y_mm)))) * 1e3)
        meas.append(res.error_um)
        its.append(res.iterations)
        secs.append(res.seconds)
        walls.append(res.wall_seconds)
    wall = time.perf_counter() - t0
    return dict(
        errs=np.array(errs),
        meas=np.array(meas),
        its=np.array(its),
        secs=np.array(secs),
        walls=np.array(walls),
        outside=outside,
        failures=failures,
        tol=res.tolerance_um,
        wall=wall,
        dropped=rig.camera.frames_dropped,
        missed=list(rig.stage.steps_missed),
        commanded=list(rig.stage.steps_commanded),
        no_fix=ctl.fixes.no_fix_frames,
        frames=ctl.fixes.frames_grabbed,
        targets=targets,
        cal=cal,
        rig=rig,
        refused=refused,
        locate_s=ctl.fixes.locate_wall_s,
        loc=np.array(loc),
        name=getattr(rig.locate, "name", rig.locator_name),
    )


def run_dead_reckoning(targets, seed: int):
    rig = sim_rig(seed, **FAULTS)
    rig.stage.enable()
    rig.camera.open()
    cal = calibrate_stage(rig.stage, rig.camera, rig.locate).calibration
    dr = DeadReckoning(rig.stage, cal, clock=rig.clock)
    errs = []
    for x, y in targets:
        dr.move_to(x, y)
        errs.append(float(np.hypot(*(rig.true_xy_mm() - (x, y)))) * 1e3)
    return np.array(errs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 moves instead of 1000")
    ap.add_argument("--moves", type=int, default=None)
    ap.add_argument("--seed", type=int, default=2020)
    ap.add_argument(
        "--real-moves",
        type=int,
        default=None,
        help="moves with the real locator on twin frames (default 20, --quick 3)",
    )
    args = ap.parse_args(argv)
    n = args.moves or (100 if args.quick else 1000)
    n_real = args.real_moves if args.real_moves is not None else (3 if args.quick else 20)
    r = run_loop(n, args.seed)
    q = run_loop(n_real, args.seed + 7, locator="real") if n_real > 0 else None
    dr = run_dead_reckoning(r["targets"], args.seed)
    e, it, s, tol = r["errs"], r["its"], r["secs"], r["tol"]
    within = int((e <= tol).sum())
    hist = np.bincount(it)
    hist_txt = ", ".join(f"{k}: {v}" for k, v in enumerate(hist) if v)
    ok = within == n and r["outside"] == 0 and not r["failures"]
    cal = r["cal"]
    md = f"""## Closed-loop control (`benchmarks/control.py`{" --quick" if args.quick else ""})

Simulated rig (`spiralpos.control.rig.sim_rig`): 50 x 42 mm soft limits of a 50 mm stage,
4096 full steps per mm (0.244 um per step), **5 % missed steps, 3 um backlash, 2 % dropped
frames**, locator = the truth-based stub (true pose + 0.02 um noise per axis; it measures
the loop, not the locator).  The stage calibration is measured first (22 moves, by the
same loop's locator).  {n} random targets, uniform over the soft-limit rectangle.
Errors are **true** distances (simulated carriage) to the target after the move.

| figure | value |
|---|---|
| moves within the tolerance ({tol:.3f} um) | **{within} / {n}** |
| commands outside the soft limits | **{r["outside"]}** |
| failed moves | {len(r["failures"])} {sorted(set(r["failures"])) if r["failures"] else ""} |
| final true error: mean / median / 95 % / 99 % / max | {e.mean():.3f} / {np.median(e):.3f} / {_pct(e, 95):.3f} / {_pct(e, 99):.3f} / {e.max():.3f} um |
| final error seen by the locator: mean / max | {r["meas"].mean():.3f} / {r["meas"].max():.3f} um |
| iterations (step commands) per move: mean / 95 % / max | {it.mean():.2f} / {_pct(it, 95):.0f} / {it.max()} |
| iterations histogram (count: moves) | {hist_txt} |
| simulated time per move (1000 steps/s): mean / 95 % / max | {s.mean():.1f} / {_pct(s, 95):.1f} / {s.max():.1f} s |
| controller wall time per move (stub locator): mean | {r["walls"].mean() * 1e3:.2f} ms |
| frames grabbed / without a fix (retried) / dropped | {r["frames"]} / {r["no_fix"]} / {r["dropped"]} |
| steps commanded / missed (x, y) | {r["commanded"]} / {r["missed"]} |
| measured calibration | axes {cal.axis_angles_rad[0] * 1e3:.3f} / {cal.axis_angles_rad[1] * 1e3:.3f} mrad (true 4.000), {cal.steps_per_mm[0]:.0f} / {cal.steps_per_mm[1]:.0f} effective steps/mm (nominal 4096, 5 % missed), backlash {cal.backlash_mm[0] * 1e3:.2f} / {cal.backlash_mm[1] * 1e3:.2f} um (true 3) |
| dead reckoning, same targets and faults: mean / 95 % / max true error | {dr.mean():.1f} / {_pct(dr, 95):.1f} / {dr.max():.1f} um |

Target met (stub locator): **{"yes" if ok else "NO"}**.  The time per move is the stage's: at 1000
steps/s one mm (4096 steps) takes 4.1 s whatever the controller does, and the correction
moves after the first are short; the locator's time (here ~0) adds once per iteration.
The stub measures the loop, not the locator: the real locator's error adds to the true
error one for one (next table).
"""
    if q is not None:
        qe, qi = q["errs"], q["its"]
        q_within = int((qe <= q["tol"]).sum())
        md += f"""
### The same loop on the real locator ({n_real} moves)

Every frame rendered by the digital twin (1280 x 1024, `spiralpos.twin`) and located by
`spiralpos.locate` ({q["name"]}); calibration measured with it too; same faults.

| figure | value |
|---|---|
| moves within the tolerance ({q["tol"]:.3f} um), true error | **{q_within} / {n_real}** |
| commands outside the soft limits / failed moves | {q["outside"]} / {len(q["failures"])} {sorted(set(q["failures"])) if q["failures"] else ""} |
| final true error: mean / median / max | {qe.mean():.3f} / {np.median(qe):.3f} / {qe.max():.3f} um |
| final error seen by the locator: mean / max | {q["meas"].mean():.3f} / {q["meas"].max():.3f} um |
| the locator's own error on the last frame (true position minus fix): mean / max | {q["loc"].mean():.3f} / {q["loc"].max():.3f} um |
| iterations per move: mean / max | {qi.mean():.2f} / {qi.max()} |
| wall time per move (render + locate + loop) | {q["walls"].mean():.1f} s |
| locate time per frame | {1e3 * q["locate_s"] / max(q["frames"], 1):.0f} ms |

The loop ends a move when the locator says it is within the tolerance; whether the camera
is truly there is up to the locator: its own error on the last frame (above) is what
separates the two, and the controller can not see it.  With every lattice harmonic's offset
calibrated that error is a few nanometres, far below the step (0.244 um); a move that ends
outside the tolerance by its true error would mean a locator error of that size.
"""
    write_section("control", md)
    print(md)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
