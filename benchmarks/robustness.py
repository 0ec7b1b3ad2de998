"""Benchmark of the locator off the still-frame path: bad priors, motion blur, changed optics.

Writes the ``locate-robustness`` section of docs/performance.md.  Run from the repository
root:

    .venv/bin/python benchmarks/robustness.py                  # ~15 min, one thread
    .venv/bin/python benchmarks/robustness.py --quick --no-write     # 5 poses per part

``benchmarks/locate.py`` measures still frames and 10 um moves between them; a rig also
sees these, each of which had given confident wrong fixes before the checks it names
(docs/locator.md, section 5):

* **tracking**: the frame after a move of 20 um to 2 mm (with a ~1 mrad turn), and priors
  off by whole pitches, by a quarter or half turn, by 3 mrad, by 0.3 % or 1 % of scale
  (``lattice.MAX_RESIDUAL_RAD``);
* **motion blur**: frames exposed while the camera moves 2-10 px in a random direction,
  judged against the mid-exposure pose (``fusion.depth_loss``, ``lost_share``);
* **rolling shutter**: frames whose rows were read while the camera moved 0.02-2 px, with
  a global shutter in camera.json (``integrity.check_square``: the lattice's image is then
  not square) and with ``rolling_shutter`` (``locator.rolling_shutter``: the readout
  modelled; ``integrity.check_readout_motion``);
* **conditions**: frames of a twin whose blur, defocus, exposure or vignetting differ from
  the one the camera was calibrated on (``integrity.check_saturation``, the depth checks);
* **tilted camera**: twins whose camera is tilted against the screen, its lens telecentric
  or at a finite distance (stretch and keystone), each calibrated on its own frames, with
  the view's projection in camera.json and without it (``distortion.correct_lattice``), and
  tilted more since the calibration or during a track (``integrity.check_keystone``).

The camera is calibrated once, as in ``benchmarks/locate.py`` (12 frames at known poses of
the default twin).  Wrong: status ok with an error above 5 sigma on either axis (and, for
the tracking part, whose frames are still, above 100 nm).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import write_section  # noqa: E402

WRONG_SIGMAS = 5.0
WRONG_STILL_MM = 1e-4
MOVES_MM = (0.02, 0.039, 0.078, 0.15, 0.5, 2.0)
SMEARS_PX = (2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 10.0)
READOUT_MOVES_PX = (0.02, 0.05, 0.1, 0.5, 1.0, 2.0, 4.0)


def _pose(rng, pattern, nominal, margin_mm=8.0):
    from spiralpos.pose import Pose

    return Pose(
        float(rng.uniform(margin_mm, pattern.screen.width_mm - margin_mm)),
        float(rng.uniform(margin_mm, pattern.screen.height_mm - margin_mm)),
        float(rng.uniform(-math.pi, math.pi)),
        nominal * float(rng.uniform(0.9, 1.1)),
    )


def _straight_move(pose, length_px: float, angle_rad: float):
    """(start, end): a move of ``length_px`` image px at the pose's scale, centred on it."""
    from spiralpos.pose import Pose

    d = 0.5 * length_px * pose.scale_mm_per_px
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return (
        Pose(pose.x_mm - d * c, pose.y_mm - d * s, pose.theta_rad, pose.scale_mm_per_px),
        Pose(pose.x_mm + d * c, pose.y_mm + d * s, pose.theta_rad, pose.scale_mm_per_px),
    )


class Tally:
    """ok / wrong / no_fix per case, with the largest error / sigma and error of the ok ones."""

    def __init__(self, still: bool):
        self.still = still
        self.cases: dict[str, dict] = {}

    def add(self, case: str, fix, truth, note: str = "") -> None:
        c = self.cases.setdefault(
            case,
            {
                "n": 0,
                "ok": 0,
                "wrong": 0,
                "z": [],
                "err_nm": [],
                "sig_nm": [],
                "reasons": Counter(),
                "notes": Counter(),
            },
        )
        c["n"] += 1
        if not fix.ok:
            c["reasons"][_reason_key(fix.reason)] += 1
            return
        ex, ey = fix.x_mm - truth.x_mm, fix.y_mm - truth.y_mm
        z = max(abs(ex) / fix.sigma_x_mm, abs(ey) / fix.sigma_y_mm)
        err = math.hypot(ex, ey)
        wrong = z > WRONG_SIGMAS or (self.still and err > WRONG_STILL_MM)
        c["ok"] += 1
        c["wrong"] += int(wrong)
        c["z"].append(z)
        c["err_nm"].append(1e6 * err)
        c["sig_nm"].append(1e6 * math.hypot(fix.sigma_x_mm, fix.sigma_y_mm))
        if note:
            c["notes"][note] += 1
        if wrong:
            print(
                f"  WRONG {case}: truth {truth} fix ({fix.x_mm}, {fix.y_mm}) err {1e6 * ex:.1f}, {1e6 * ey:.1f} nm "
                f"z {z:.1f}",
                file=sys.stderr,
                flush=True,
            )

    def rows(self) -> list[str]:
        out = []
        for case, c in self.cases.items():
            z = max(c["z"]) if c["z"] else math.nan
            err = max(c["err_nm"]) if c["err_nm"] else math.nan
            sig = float(np.median(c["sig_nm"])) if c["sig_nm"] else math.nan
            notes = ", ".join(f"{k} {v}" for k, v in c["notes"].most_common())
            reasons = "; ".join(f"{k} ({v})" for k, v in c["reasons"].most_common(3)) or "-"
            out.append(
                f"| {case} | {c['ok']} of {c['n']}{' (' + notes + ')' if notes else ''} | {c['wrong']} | "
                f"{_fmt(z, 2)} | {_fmt(err, 1)} nm | {_fmt(sig, 1)} nm | {reasons} |"
            )
        return out

    def total_wrong(self, exclude: str | None = None) -> int:
        """Wrong fixes over the cases (those whose name contains ``exclude`` left out)."""
        return sum(c["wrong"] for name, c in self.cases.items() if exclude is None or exclude not in name)


def _fmt(v: float, digits: int) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def _reason_key(reason: str) -> str:
    # the kind of reason, not its figures (one line per kind in the table)
    r = re.sub(r"\d+(\.\d+)?", "N", reason.split("(")[0].split(":")[0]).strip()
    return r if len(r) <= 70 else r[:67] + "..."


def _progress(part: str, i: int, n: int, t0: float) -> None:
    print(f"  {part}: {i + 1}/{n} poses, elapsed {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)


def _poses(twin, n: int, key: list, part: str):
    """(generator, pose) for n random poses, the generator seeded by key + [i]; progress after each."""
    t0 = time.perf_counter()
    for i in range(n):
        rng = np.random.default_rng(key + [i])
        yield rng, _pose(rng, twin.pattern, twin.camera.nominal_scale_mm_per_px)
        _progress(part, i, n, t0)


def run_tracking(twin, camera, n: int, seed: int) -> Tally:
    from spiralpos.locator import locate
    from spiralpos.pose import Pose

    pattern = twin.pattern
    pitch = pattern.screen.pitch_mm
    tally = Tally(still=True)
    for rng, pose in _poses(twin, n, [seed, 1], "tracking"):
        cold = locate(twin.render(pose, rng).image, pattern, camera)
        tally.add("cold fix (the prior of the rest)", cold, pose)
        if not cold.ok:
            continue
        how = lambda f: "tracked" if f.diagnostics.tracked else "restarted cold"  # noqa: E731
        for mv in MOVES_MM:
            a = float(rng.uniform(-math.pi, math.pi))
            moved = Pose(
                pose.x_mm + mv * math.cos(a),
                pose.y_mm + mv * math.sin(a),
                pose.theta_rad + float(rng.normal(0.0, 1e-3)),
                pose.scale_mm_per_px,
            )
            f = locate(twin.render(moved, rng).image, pattern, camera, prior=cold)
            tally.add(f"move {1e3 * mv:g} um, turn ~1 mrad", f, moved, how(f))
        frame = twin.render(pose, rng).image
        c, s = math.cos(cold.theta_rad), math.sin(cold.theta_rad)
        priors = {
            "prior 1 pitch off (a lattice axis)": (pitch * c, pitch * s, 0.0, 1.0),
            "prior 1 + 1 pitches off": (pitch * (c - s), pitch * (s + c), 0.0, 1.0),
            "prior 2 pitches off": (2 * pitch * c, 2 * pitch * s, 0.0, 1.0),
            "prior 1 mm off": (1.0, 0.0, 0.0, 1.0),
            "prior turned 90 degrees": (0.0, 0.0, math.pi / 2, 1.0),
            "prior turned 3 mrad": (0.0, 0.0, 3e-3, 1.0),
            "prior scale 0.3 % off": (0.0, 0.0, 0.0, 1.003),
            "prior scale 1 % off": (0.0, 0.0, 0.0, 0.99),
        }
        for name, (dx, dy, dth, ks) in priors.items():
            prior = Pose(cold.x_mm + dx, cold.y_mm + dy, cold.theta_rad + dth, cold.scale_mm_per_px * ks)
            f = locate(frame, pattern, camera, prior=prior)
            tally.add(name, f, pose, how(f))
    return tally


def run_motion(twin, camera, n: int, seed: int) -> Tally:
    from spiralpos.locator import locate

    pattern = twin.pattern
    tally = Tally(still=False)
    for rng, pose in _poses(twin, n, [seed, 2], "motion blur"):
        for length in SMEARS_PX:
            a = float(rng.uniform(-math.pi, math.pi))
            start, end = _straight_move(pose, length, a)
            r = twin.render(start, rng, motion_to=end)
            tally.add(f"smear {length:g} px", locate(r.image, pattern, camera), r.pose)
    return tally


def run_rolling(twin, camera, n: int, seed: int) -> Tally:
    from spiralpos.locator import locate

    pattern = twin.pattern
    tally = Tally(still=False)
    rolling = replace(camera, readout=replace(camera.readout, rolling_shutter=True))
    for rng, pose in _poses(twin, n, [seed, 4], "rolling shutter"):
        still = twin.render(pose, rng).image
        prior = locate(still, pattern, camera)
        prior_rs = locate(still, pattern, rolling)
        for length in READOUT_MOVES_PX:
            a = float(rng.uniform(-math.pi, math.pi))
            start, end = _straight_move(pose, length, a)
            r = twin.render(start, rng, motion_to=end, rolling_shutter=True)
            tally.add(f"move {length:g} px during the readout, cold", locate(r.image, pattern, camera), r.pose)
            if prior.ok:
                tally.add(
                    f"move {length:g} px during the readout, tracked",
                    locate(r.image, pattern, camera, prior=prior),
                    r.pose,
                )
            tally.add(
                f"move {length:g} px, rolling_shutter in camera.json, cold", locate(r.image, pattern, rolling), r.pose
            )
            if prior_rs.ok:
                tally.add(
                    f"move {length:g} px, rolling_shutter in camera.json, tracked",
                    locate(r.image, pattern, rolling, prior=prior_rs),
                    r.pose,
                )
    return tally


def condition_twins(twin) -> dict:
    from spiralpos.twin import Twin

    cam, sen, pat = twin.camera, twin.sensor, twin.pattern
    exp, blur = sen.exposure_photons_per_px, cam.blur_sigma_px
    return {
        "as calibrated": twin,
        f"blur {blur * 0.8:g} px (calibrated {blur:g})": Twin(pat, camera=replace(cam, blur_sigma_px=blur * 0.8)),
        f"blur {blur * 4 / 3:g} px": Twin(pat, camera=replace(cam, blur_sigma_px=blur * 4 / 3)),
        f"blur {blur * 5 / 3:g} px": Twin(pat, camera=replace(cam, blur_sigma_px=blur * 5 / 3)),
        "defocus disk 2 px": Twin(pat, camera=replace(cam, defocus_radius_px=2.0)),
        "defocus disk 4 px": Twin(pat, camera=replace(cam, defocus_radius_px=4.0)),
        "exposure x0.4": Twin(pat, sensor=replace(sen, exposure_photons_per_px=exp * 0.4)),
        "exposure x1.2": Twin(pat, sensor=replace(sen, exposure_photons_per_px=exp * 1.2)),
        "exposure x1.3": Twin(pat, sensor=replace(sen, exposure_photons_per_px=exp * 1.3)),
        "exposure x2": Twin(pat, sensor=replace(sen, exposure_photons_per_px=exp * 2.0)),
        "vignetting 10 % in the corners": Twin(pat, camera=replace(cam, vignetting=0.1)),
    }


def run_conditions(twin, camera, n: int, seed: int) -> Tally:
    from spiralpos.locator import locate

    pattern = twin.pattern
    nominal = twin.camera.nominal_scale_mm_per_px
    tally = Tally(still=False)
    t0 = time.perf_counter()
    twins = condition_twins(twin)
    for i in range(n):
        for name, tw in twins.items():
            rng = np.random.default_rng([seed, 3, i])  # the same pose and noise draws in every twin
            pose = _pose(rng, pattern, nominal)
            tally.add(name, locate(tw.render(pose, rng).image, pattern, camera), pose)
        _progress("conditions", i, n, t0)
    return tally


TILTS = (
    ("0.1 degree, lens 50 mm away", 0.1, 50.0),
    ("0.5 degree, lens 50 mm away", 0.5, 50.0),
    ("1 degree, lens 50 mm away", 1.0, 50.0),
    ("2 degrees, lens 100 mm away", 2.0, 100.0),
    ("1 degree, telecentric", 1.0, math.inf),
)


CONTROL = "without it"  # the tilted part's cases located with the straight model, for comparison
TILT_CHANGE_DEG = 0.1  # ... and with the tilt changed since the calibration
TILT_NUDGE_DEG = 0.015  # ... or by less than the keystone test's limit, during a track


def run_tilt(twin, n: int, seed: int, n_cal: int, cases=None) -> Tally:
    from locate import calibration_frames
    from spiralpos.calibration import calibrate_camera
    from spiralpos.locator import CameraInfo, locate
    from spiralpos.pose import Pose
    from spiralpos.twin import Twin

    pattern = twin.pattern
    nominal = twin.camera.nominal_scale_mm_per_px
    tally = Tally(still=True)
    t0 = time.perf_counter()
    chosen = range(len(TILTS)) if cases is None else cases
    for k in chosen:
        name, deg, wd = TILTS[k]
        t = math.radians(deg)
        tw = Twin(
            pattern,
            twin.screen,
            replace(twin.camera, tilt_u_rad=t, tilt_v_rad=0.3 * t, working_distance_mm=wd),
            twin.sensor,
        )
        frames, poses = calibration_frames(tw, np.random.default_rng([seed, 5, k]), n_cal, nominal)
        with_p = calibrate_camera(frames, poses, pattern, CameraInfo(scale_mm_per_px=nominal))
        # the same frames without the projection: what a camera.json of the straight model gives
        without = calibrate_camera(frames, poses, pattern, CameraInfo(scale_mm_per_px=nominal), distortion=False)
        del frames
        st, ks = with_p.projection.stretch, with_p.projection.keystone_per_px
        print(
            f"  tilt {name}: stretch ({1e6 * st[0]:.2f}, {1e6 * st[1]:.2f}) ppm, keystone ({1e9 * ks[0]:.1f}, "
            f"{1e9 * ks[1]:.1f}) / Gpx",
            file=sys.stderr,
            flush=True,
        )
        # the same camera tilted 0.1 degree more since its calibration (knocked, remounted)
        t2 = t + math.radians(TILT_CHANGE_DEG)
        knocked = Twin(pattern, twin.screen, replace(tw.camera, tilt_u_rad=t2, tilt_v_rad=0.3 * t2), twin.sensor)
        t3 = t + math.radians(TILT_NUDGE_DEG)
        nudged = Twin(pattern, twin.screen, replace(tw.camera, tilt_u_rad=t3, tilt_v_rad=0.3 * t3), twin.sensor)
        for i in range(n):
            rng = np.random.default_rng([seed, 5, k, i])
            pose = _pose(rng, pattern, nominal)
            moved = Pose(pose.x_mm + 0.01, pose.y_mm - 0.006, pose.theta_rad + 1e-4, pose.scale_mm_per_px)
            f0, f1 = tw.render(pose, rng).image, tw.render(moved, rng).image
            for label, cam in (("projection in camera.json", with_p), (CONTROL, without)):
                cold = locate(f0, pattern, cam)
                tally.add(f"{name}, {label}, cold", cold, pose)
                if cold.ok:
                    tally.add(f"{name}, {label}, tracked", locate(f1, pattern, cam, prior=cold), moved)
                if cold.ok and cam is with_p:
                    # the camera knocked between the cold frame and the next, of a track
                    for deg, twk in ((TILT_CHANGE_DEG, knocked), (TILT_NUDGE_DEG, nudged)):
                        tally.add(
                            f"{name}, tilted {deg:g} degree more during a track, tracked",
                            locate(twk.render(moved, rng).image, pattern, cam, prior=cold),
                            moved,
                        )
            tally.add(
                f"{name}, tilted {TILT_CHANGE_DEG:g} degree more since, cold",
                locate(knocked.render(pose, rng).image, pattern, with_p),
                pose,
            )
        _progress("tilted camera", k, len(TILTS), t0)  # (k of all the cases)
    return tally


HEADER = [
    "| case | ok | wrong | largest error / sigma | largest error | median sigma | no_fix reasons (top 3) |",
    "|---|---|---|---|---|---|---|",
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 poses per part")
    ap.add_argument("--tracking-poses", type=int, default=40)
    ap.add_argument("--motion-poses", type=int, default=30)
    ap.add_argument("--condition-poses", type=int, default=20)
    ap.add_argument("--rolling-poses", type=int, default=15)
    ap.add_argument("--tilt-poses", type=int, default=15, help="poses per tilted twin")
    ap.add_argument(
        "--tilt-cases",
        type=lambda t: [int(v) for v in t.split(",")],
        default=None,
        help="comma-separated indices of the tilted twins to run (default all: "
        + "; ".join(f"{i} {c[0]}" for i, c in enumerate(TILTS))
        + ")",
    )
    ap.add_argument("--calibration-frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/performance.md")
    args = ap.parse_args(argv)
    if args.quick:
        args.tracking_poses = args.motion_poses = args.condition_poses = args.rolling_poses = args.tilt_poses = 5
    if min(args.tracking_poses, args.motion_poses, args.condition_poses, args.rolling_poses, args.tilt_poses) < 1:
        ap.error("every part needs at least one pose")
    if args.tilt_cases is not None and not all(0 <= k < len(TILTS) for k in args.tilt_cases):
        ap.error(f"--tilt-cases: indices 0 .. {len(TILTS) - 1}")
    if args.calibration_frames < 2:
        ap.error("--calibration-frames must be >= 2")
    import cv2

    from locate import calibrated_default_twin

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    twin, camera = calibrated_default_twin(args.seed + 1, args.calibration_frames)
    parts = [
        (
            "Tracking: moves and bad priors",
            run_tracking(twin, camera, args.tracking_poses, args.seed),
            f"{args.tracking_poses} random poses (8 mm inside the screen's edges, any rotation, scale +-10 %); "
            "the prior is the pose's cold fix, altered as the case says; ok fixes say whether they were "
            "tracked or the tracking failed and `locate` restarted cold.",
        ),
        (
            "Motion blur",
            run_motion(twin, camera, args.motion_poses, args.seed),
            f"{args.motion_poses} random poses, each exposed while the camera moves the given length in a random "
            "direction (uniformly; the twin integrates the path), cold fixes judged against the mid-exposure "
            "pose.  The paper rig's lattice period is 14-17 px.",
        ),
        (
            "Rolling shutter",
            run_rolling(twin, camera, args.rolling_poses, args.seed),
            f"{args.rolling_poses} random poses, each taken while the camera moves the given length during the "
            "readout of a rolling shutter (row r at (r + 1/2) / H of the move; short exposure), judged against the "
            "pose at the centre row; cold, and tracked from a still frame's fix at the same pose; with the "
            "calibrated camera.json as it is (a global shutter), and with `rolling_shutter` set in it.",
        ),
        (
            "Conditions changed since the calibration",
            run_conditions(twin, camera, args.condition_poses, args.seed),
            f"{args.condition_poses} random poses, the same ones in every twin; the camera calibrated on the first.",
        ),
        (
            "Tilted camera",
            run_tilt(twin, args.tilt_poses, args.seed, args.calibration_frames, args.tilt_cases),
            f"Twins whose camera is tilted by the given angle about its v axis and 0.3 times it about its u axis, "
            f"each calibrated on its own {args.calibration_frames} frames at known poses (`calibrate_camera`), once "
            "as it is (the view's stretch and keystone found from the lattice and kept where significant) and once "
            "with `distortion=False` (no lens, no projection: the straight model); "
            f"{args.tilt_poses} random poses each, cold, and tracked after a 12 um move; cold, the camera "
            f"tilted {TILT_CHANGE_DEG:g} degree more (0.3 times it about u) since its calibration; and tracked "
            f"from a cold fix before such a change of {TILT_CHANGE_DEG:g} or {TILT_NUDGE_DEG:g} degree (the "
            f"camera knocked during a track).  Still frames: above {1e6 * WRONG_STILL_MM:.0f} nm is wrong too.",
        ),
    ]
    minutes = (time.perf_counter() - t0) / 60.0
    md = [
        "## Locator off the still-frame path (`benchmarks/robustness.py`)",
        "",
        f"Twin frames of the paper rig; the camera calibrated on {args.calibration_frames} frames of the default "
        "twin.  Wrong: status ok "
        f"with an error above {WRONG_SIGMAS:g} sigma on either axis (tracking, whose frames are still: or above "
        f"{1e6 * WRONG_STILL_MM:.0f} nm).  Run time {minutes:.1f} min, one thread.",
    ]
    for title, tally, text in parts:
        md += ["", f"### {title}", "", text, "", *HEADER, *tally.rows()]
    total = sum(t.total_wrong(exclude=CONTROL) for _, t, _ in parts)
    control = sum(t.total_wrong() - t.total_wrong(exclude=CONTROL) for _, t, _ in parts)
    md += ["", f"Wrong fixes in all parts: {total}.  What each check does and why: docs/locator.md, section 5."]
    if control:
        md += [
            "",
            f"(Not counted: {control} wrong fixes of the tilted twins located without the view's projection "
            "in camera.json, the straight model's: the comparison the part is for.)",
        ]
    text = "\n".join(md)
    print(text)
    if not args.no_write:
        print(f"wrote {write_section('locate-robustness', text)}", file=sys.stderr)
    # the wrong fixes are a result (in the report), not a failure of the run: the rolling-shutter
    # part shows what the squareness test can not catch
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
