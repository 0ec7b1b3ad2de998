"""Side by side on the twin: spiralpos against AprilTag 36h11 and ChArUco, and the paper's method 3.

    .venv/bin/python benchmarks/peers.py            # 200 poses (+100 on a colour-neutral screen)
    .venv/bin/python benchmarks/peers.py --quick    # 24 poses, module defaults, no tuning
    .venv/bin/python benchmarks/peers.py --poses 500 --seed 7

Every row sees the same random poses (views wholly on the screen, any rotation, scale
within +-2 % of 5.2 um/px), the same camera (1280 x 1024, Gaussian blur 1.5 px), the same
sensor noise (one seeded generator per pose, shared by the rows) and the same LCD model
(RGB stripes, black matrix); only the pattern on the screen differs:

* spiralpos: the default multi-arm spiral, ``spiralpos.locate(frame, pattern)`` (cold fix);
* AprilTag: the 36h11 grid of :mod:`spiralpos.peers.patterns`, pupil-apriltags;
* ChArUco: the DICT_5X5_1000 board, OpenCV's CharucoDetector;
* paper, method 3: the paper's single-arm design, one line's samples from the front end
  into :func:`spiralpos.paper.methods.method3_general_system`, given the true theta and
  scale (the paper's rig knows them; its methods give only the position).

Peers get their best settings on this rig: unless ``--no-tune``, each pipeline's options
are chosen on poses of their own seed (not the benchmark's), ranked by the number of fixes
within 50 um, then within 500 um, then the 95th percentile of the position error about its
mean (what a one-time offset calibration can not remove; the median error when no fix is
within 50 um); the fastest setting within 25 % of the best on that figure is used.  Times
are single-thread (cv2.setNumThreads(1), pupil-apriltags nthreads=1) and reported as
ratios to one cv2.GaussianBlur 5x5 of the same frame measured
in the same run.  Results: docs/performance.md section "peers" and docs/img/peers-*.png.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

# single-thread figures: BLAS and OpenMP pools too, not only OpenCV's (set before numpy loads)
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
IMG = ROOT / "docs" / "img"

GROSS_UM = 50.0  # a fix this far off is a wrong fix, whatever the method
SCALE_SPREAD = 0.02  # scale within +-2 % of nominal
ROWS = ("spiralpos", "spiralpos-cal", "apriltag", "charuco", "paper-m3")
LABELS = {
    "spiralpos": "spiralpos (default spiral)",
    "spiralpos-cal": "spiralpos, camera calibrated (calibrate_camera)",
    "apriltag": "AprilTag 36h11 (pupil-apriltags)",
    "charuco": "ChArUco 5x5 (OpenCV CharucoDetector)",
    "paper-m3": "paper design, method 3",
}


# -- poses and rendering --------------------------------------------------------------------
def random_poses(n: int, rng: np.random.Generator, screen, camera, scale0: float):
    """Poses whose whole (rotated) view lies on the screen, any rotation."""
    from spiralpos.pose import Pose, camera_to_screen_mm

    h, w = camera.shape_hw
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    out = []
    while len(out) < n:
        p = Pose(
            float(rng.uniform(0, screen.width_mm)),
            float(rng.uniform(0, screen.height_mm)),
            float(rng.uniform(-math.pi, math.pi)),
            scale0 * float(rng.uniform(1 - SCALE_SPREAD, 1 + SCALE_SPREAD)),
        )
        c = camera_to_screen_mm(p, corners, (h, w))
        if np.all(screen.contains_mm(c[:, 0], c[:, 1])):
            out.append(p)
    return out


@dataclass
class Row:
    name: str
    pattern: object
    twin: object
    run: object  # frame, pose -> fix (with .status, .x_mm, .y_mm, .theta_rad)
    has_rotation: bool = True
    settings: str = ""


def _spiralpos_row(twin_kw):
    import spiralpos
    from spiralpos.twin import Twin

    pat = spiralpos.pattern_preset("default")
    try:
        locate = spiralpos.locate
    except (ImportError, AttributeError) as exc:  # the locator is not there (yet)
        return None, f"spiralpos.locate is not available: {exc}"
    return Row(
        "spiralpos",
        pat,
        Twin(pat, **twin_kw),
        lambda f, p: locate(f, pat),
        settings="locate(frame, pattern), cold (no prior), camera=None",
    ), ""


def _peer_rows(twin_kw, opts):
    import spiralpos
    from spiralpos.peers import AprilTagLocator, CharucoLocator, peer_preset
    from spiralpos.peers.paper_m3 import PaperMethod3Locator
    from spiralpos.twin import Twin

    rows = {}
    tags = peer_preset("apriltag")
    at = AprilTagLocator(tags, nthreads=1, **opts.get("apriltag", {}))
    rows["apriltag"] = Row(
        "apriltag", tags, Twin(tags, **twin_kw), lambda f, p: at.locate(f), settings=_fmt(at.options)
    )
    board = peer_preset("charuco")
    ch = CharucoLocator(board, **opts.get("charuco", {}))
    rows["charuco"] = Row(
        "charuco", board, Twin(board, **twin_kw), lambda f, p: ch.locate(f), settings=_fmt(ch.options)
    )
    paper = spiralpos.pattern_preset("paper")
    pm = PaperMethod3Locator(paper, **opts.get("paper-m3", {}))
    rows["paper-m3"] = Row(
        "paper-m3",
        paper,
        Twin(paper, **twin_kw),
        lambda f, p: pm.locate(f, theta_rad=p.theta_rad, scale_mm_per_px=p.scale_mm_per_px),
        has_rotation=False,
        settings=f"decimation={pm.decimation}, sample_px={pm.sample_px:g}; true theta and scale given",
    )
    return rows


@dataclass(frozen=True)
class _Crash:
    reason: str
    status: str = "no_fix"
    x_mm: float = math.nan
    y_mm: float = math.nan
    theta_rad: float = math.nan


def _fmt(o: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in o.items())


def _blur_ms(frame) -> float:
    import cv2

    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        cv2.GaussianBlur(frame, (5, 5), 0)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def measure(rows: dict, poses, seed: int, *, repeats: int = 3, progress: bool = True) -> dict:
    """Render every pose for every row and run it; per-frame records."""
    rec = {name: [] for name in rows}
    for i, pose in enumerate(poses):
        for name, row in rows.items():
            rng = np.random.default_rng([seed, i])  # the same noise draws for every row
            frame = row.twin.render(pose, rng).image
            blur = _blur_ms(frame)
            ms = math.inf
            for _ in range(repeats):  # the fastest of a few runs: other processes share the cores
                t0 = time.perf_counter()
                try:
                    fix = row.run(frame, pose)
                except Exception as exc:  # a crash is a result too (and a bug to report)
                    fix = _Crash(f"raised {type(exc).__name__}: {exc}")
                ms = min(ms, (time.perf_counter() - t0) * 1e3)
            ok = fix.status == "ok"
            dx = (fix.x_mm - pose.x_mm) * 1e3 if ok else math.nan
            dy = (fix.y_mm - pose.y_mm) * 1e3 if ok else math.nan
            dth = math.remainder(fix.theta_rad - pose.theta_rad, 2 * math.pi) if ok and row.has_rotation else math.nan
            rec[name].append(
                {
                    "x": pose.x_mm,
                    "y": pose.y_mm,
                    "ok": ok,
                    "dx_um": dx,
                    "dy_um": dy,
                    "dtheta_rad": dth,
                    "ms": ms,
                    "blur_ms": blur,
                    "reason": fix.reason,
                    "features": getattr(fix, "n_features", -1),
                }
            )
        if progress and (i + 1) % 10 == 0:
            print(f"  {i + 1}/{len(poses)} poses", file=sys.stderr, flush=True)
    return rec


def summarise(r: list[dict], offset=None) -> dict:
    ok = np.array([q["ok"] for q in r])
    dx = np.array([q["dx_um"] for q in r])[ok]
    dy = np.array([q["dy_um"] for q in r])[ok]
    e = np.hypot(dx, dy)
    ratio = np.array([q["ms"] / q["blur_ms"] for q in r])
    out = {
        "n": len(r),
        "fixes": int(ok.sum()),
        "availability": float(ok.mean()) if len(r) else math.nan,
        "ms": float(np.median([q["ms"] for q in r])),
        "ratio": float(np.median(ratio)),
        "blur_ms": float(np.median([q["blur_ms"] for q in r])),
    }
    feats = np.array([q.get("features", -1) for q in r])
    out["features"] = (float(np.median(feats)), int(feats.min())) if len(r) and feats.min() >= 0 else None
    if e.size:
        mx, my = float(dx.mean()), float(dy.mean())
        c = np.hypot(dx - mx, dy - my)
        th = np.array([q["dtheta_rad"] for q in r])[ok]
        out.update(
            rms=float(np.sqrt(np.mean(e**2))),
            p95=float(np.percentile(e, 95)),
            max=float(e.max()),
            bias=(mx, my),
            rms_c=float(np.sqrt(np.mean(c**2))),
            p95_c=float(np.percentile(c, 95)),
            gross=int((e > GROSS_UM).sum()),
            **_calibrated(dx, dy, offset),
            theta_rms=float(np.sqrt(np.nanmean(th**2))) if np.isfinite(th).any() else math.nan,
        )
    else:
        out.update(
            rms=math.nan,
            p95=math.nan,
            max=math.nan,
            bias=(math.nan, math.nan),
            rms_c=math.nan,
            p95_c=math.nan,
            gross=0,
            theta_rms=math.nan,
            rms_cal=math.nan,
            p95_cal=math.nan,
        )
    reasons = {}
    for q in r:
        if not q["ok"]:
            key = q["reason"].split(":")[0][:60]
            reasons[key] = reasons.get(key, 0) + 1
    out["reasons"] = sorted(reasons.items(), key=lambda kv: -kv[1])
    return out


def _calibrated(dx, dy, offset) -> dict:
    """RMS and p95 of the error after subtracting an offset measured on other poses."""
    if offset is None or not all(math.isfinite(v) for v in offset):
        return {"rms_cal": math.nan, "p95_cal": math.nan}
    e = np.hypot(dx - offset[0], dy - offset[1])
    return {"rms_cal": float(np.sqrt(np.mean(e**2))), "p95_cal": float(np.percentile(e, 95))}


# -- one-time calibration -------------------------------------------------------------------
def calibrate(rows: dict, n: int, seed: int, screen, camera, scale0):
    """Each row's mean position error on ``n`` poses of their own seed (its offset), and
    spiralpos's own camera calibration (:func:`spiralpos.locator.camera.calibrate_camera`)
    from the same frames.  Returns (offsets {name: (dx_um, dy_um)}, CameraInfo or None, why)."""
    rng = np.random.default_rng(seed)
    poses = random_poses(n, rng, screen, camera, scale0)
    offsets, cam, why = {}, None, ""
    for name, row in rows.items():
        frames, errs = [], []
        for i, p in enumerate(poses):
            f = row.twin.render(p, np.random.default_rng([seed, i])).image
            frames.append(f)
            try:
                fx = row.run(f, p)
            except Exception:  # counted as no fix, as in measure()
                continue
            if fx.status == "ok":
                e = ((fx.x_mm - p.x_mm) * 1e3, (fx.y_mm - p.y_mm) * 1e3)
                if math.hypot(*e) <= GROSS_UM:  # a wrong fix says nothing about the offset
                    errs.append(e)
        offsets[name] = tuple(np.mean(errs, axis=0)) if errs else (math.nan, math.nan)
        if name == "spiralpos":
            try:
                from spiralpos.calibration import calibrate_camera

                cam = calibrate_camera(frames, poses, row.pattern)
            except Exception as exc:  # not there, or refused: the row is reported as not measured
                why = f"calibrate_camera failed: {type(exc).__name__}: {exc}"
    return offsets, cam, why


# -- tuning ---------------------------------------------------------------------------------
GRIDS = {
    "apriltag": [
        dict(downscale=d, prefilter_sigma_px=s, quad_sigma=q)
        for d, s, q in itertools.product((2, 3, 5), (0.0, 4.5, 6.0, 9.0), (0.0, 1.5))
    ],
    "charuco": [
        dict(downscale=d, prefilter_sigma_px=s, subpix_win_px=w)
        for d, s, w in itertools.product((2, 3, 5), (0.0, 4.5, 6.0, 9.0), (0, 3))
    ],
    "paper-m3": [dict(sample_px=s) for s in (4.0, 8.0, 16.0, 32.0, 64.0)],
}


def tune(twin_kw, n: int, seed: int, screen, camera, scale0) -> tuple[dict, dict]:
    """Each peer's options by availability, then p95 error about the mean, then time."""
    from spiralpos.peers import AprilTagLocator, CharucoLocator
    from spiralpos.peers.paper_m3 import PaperMethod3Locator

    rng = np.random.default_rng(seed)
    poses = random_poses(n, rng, screen, camera, scale0)
    base = _peer_rows(twin_kw, {})
    chosen, table = {}, {}
    for name, grid in GRIDS.items():
        row = base[name]
        frames = [row.twin.render(p, np.random.default_rng([seed, i])).image for i, p in enumerate(poses)]
        blurs = [_blur_ms(f) for f in frames]
        results = []
        for opt in grid:
            if name == "apriltag":
                loc = AprilTagLocator(row.pattern, nthreads=1, **opt)
                run = lambda f, p, loc=loc: loc.locate(f)  # noqa: E731
            elif name == "charuco":
                loc = CharucoLocator(row.pattern, **opt)
                run = lambda f, p, loc=loc: loc.locate(f)  # noqa: E731
            else:
                loc = PaperMethod3Locator(row.pattern, **opt)
                run = lambda f, p, loc=loc: loc.locate(  # noqa: E731
                    f,
                    theta_rad=p.theta_rad,
                    scale_mm_per_px=p.scale_mm_per_px,
                )
            rec = []
            for f, p, bl in zip(frames, poses, blurs):
                ms = math.inf
                for _ in range(2):  # the faster of two runs: other processes share the cores
                    t0 = time.perf_counter()
                    fx = run(f, p)
                    ms = min(ms, (time.perf_counter() - t0) * 1e3)
                ok = fx.status == "ok"
                rec.append(
                    {
                        "x": p.x_mm,
                        "y": p.y_mm,
                        "ok": ok,
                        "ms": ms,
                        "blur_ms": bl,
                        "reason": fx.reason,
                        "dx_um": (fx.x_mm - p.x_mm) * 1e3 if ok else math.nan,
                        "dy_um": (fx.y_mm - p.y_mm) * 1e3 if ok else math.nan,
                        "dtheta_rad": math.nan,
                    }
                )
            s = summarise(rec)
            # gross errors count against a setting as if they were missing fixes
            e = np.array([math.hypot(q["dx_um"], q["dy_um"]) for q in rec if q["ok"]])
            good = int((e <= GROSS_UM).sum())
            fair = int((e <= 10 * GROSS_UM).sum())
            if good > 0:  # precision of the good fixes: what a one-time offset calibration leaves
                third = s["p95_c"]
            else:  # no good fix (the paper's method): the typical error of the fixes it gives
                third = float(np.median(e)) if e.size else math.inf
            score = (-good, -fair, third, s["ms"])
            results.append((score, opt, s))
        results.sort(key=lambda t: t[0])
        # as a user would: the fastest setting within 25 % of the best precision, among
        # those with as many good (and fair) fixes as the best
        top = results[0][0]
        same = [r for r in results if r[0][:2] == top[:2]]
        near = [r for r in same if r[0][2] <= 1.25 * top[2]]
        pick = min(near, key=lambda r: r[2]["ratio"])
        chosen[name] = pick[1]
        table[name] = {"ranked": results, "chosen": pick, "fastest": min(same, key=lambda r: r[2]["ratio"])}
        print(f"  tuned {name}: {pick[1]}", file=sys.stderr, flush=True)
    return chosen, table


# -- report ---------------------------------------------------------------------------------
def _um(v, nd=3):
    return "n/a" if not math.isfinite(v) else (f"{v:.{nd}f}" if v < 1000 else f"{v:.0f}")


def table_md(summ: dict, rows: dict, missing: dict) -> str:
    head = (
        "| method | fixes | availability | position error RMS / p95 / max (um) | mean error (dx, dy) (um) "
        "| after a one-time offset calibration, RMS / p95 (um) | wrong fixes (> 50 um) "
        "| rotation error RMS (urad) | time per frame (ms) | time / GaussianBlur 5x5 |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for name in ROWS:
        if name in missing:
            lines.append(f"| {LABELS[name]} | not measured: {missing[name]} | | | | | | | | |")
            continue
        if name not in summ:
            continue
        s = summ[name]
        th = "n/a (given)" if not rows[name].has_rotation else _um(s["theta_rms"] * 1e6, 2)
        lines.append(
            f"| {LABELS[name]} | {s['fixes']}/{s['n']} | {100 * s['availability']:.1f} % | "
            f"{_um(s['rms'])} / {_um(s['p95'])} / {_um(s['max'])} | ({_um(s['bias'][0])}, {_um(s['bias'][1])}) | "
            f"{_um(s['rms_cal'])} / {_um(s['p95_cal'])} | {s['gross']} | {th} | {s['ms']:.1f} | {s['ratio']:.1f} |"
        )
    return head + "\n".join(lines) + "\n"


def targets_md(summ: dict, missing: dict, tune_table=None) -> str:
    if "spiralpos" in missing:
        return f"Targets (issue 7) not assessed: the spiralpos row was not measured ({missing['spiralpos']}).\n"
    peers = [n for n in ("apriltag", "charuco") if n not in missing and summ[n]["fixes"]]
    sp = summ["spiralpos"]
    best = min(peers, key=lambda n: summ[n]["rms"])
    cal_ok = [n for n in peers if math.isfinite(summ[n]["rms_cal"])]
    best_av = max(peers, key=lambda n: summ[n]["availability"])
    fastest = min(peers, key=lambda n: summ[n]["ratio"])
    rows = [
        (
            "position error RMS <= 1/100 of the best peer's",
            f"{_um(sp['rms'], 4)} um vs {_um(summ[best]['rms'])} / 100 = {_um(summ[best]['rms'] / 100, 4)} um ({best})",
            sp["rms"] <= summ[best]["rms"] / 100,
        ),
    ]
    if cal_ok and "spiralpos-cal" in summ and summ["spiralpos-cal"]["fixes"]:
        bc = min(cal_ok, key=lambda n: summ[n]["rms_cal"])
        sc = summ["spiralpos-cal"]
        rows.append(
            (
                "... the same, every method calibrated once (spiralpos: calibrate_camera; "
                "peers: their mean offset on the calibration poses)",
                f"{_um(sc['rms'], 4)} um vs {_um(summ[bc]['rms_cal'])} / 100 = "
                f"{_um(summ[bc]['rms_cal'] / 100, 4)} um ({bc})",
                sc["rms"] <= summ[bc]["rms_cal"] / 100,
            )
        )
    rows += [
        (
            "availability >= the best peer's",
            f"{100 * sp['availability']:.1f} % vs {100 * summ[best_av]['availability']:.1f} % ({best_av})",
            sp["availability"] >= summ[best_av]["availability"],
        ),
        (
            "cold fix no slower than the fastest peer's detection",
            f"{sp['ratio']:.1f} vs {summ[fastest]['ratio']:.1f} GaussianBlur 5x5 ({fastest})",
            sp["ratio"] <= summ[fastest]["ratio"],
        ),
    ]
    if tune_table:
        fast = {n: tune_table[n]["fastest"] for n in ("apriltag", "charuco") if n in tune_table}
        fn = min(fast, key=lambda n: fast[n][2]["ratio"])
        fr = fast[fn][2]["ratio"]
        rows.append(
            (
                "... and than the fastest peer setting found in tuning (same good fixes)",
                f"{sp['ratio']:.1f} vs {fr:.1f} GaussianBlur 5x5 ({fn}, {_fmt(fast[fn][1])})",
                sp["ratio"] <= fr,
            )
        )
    out = "| target (issue 7) | measured | met |\n|---|---|---|\n"
    out += "\n".join(f"| {a} | {b} | {'yes' if c else '**no**'} |" for a, b, c in rows)
    return out + "\n"


def plots(rec: dict, rows: dict, screen, names):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    IMG.mkdir(parents=True, exist_ok=True)
    n = len(names)
    fig, axes = plt.subplots(n, 2, figsize=(12, 2.9 * n), constrained_layout=True, squeeze=False)
    norm = LogNorm(1e-3, 1e4)
    sc = None
    for k, name in enumerate(names):
        r = rec[name]
        x = np.array([q["x"] for q in r])
        y = np.array([q["y"] for q in r])
        ok = np.array([q["ok"] for q in r])
        dx = np.array([q["dx_um"] for q in r])
        dy = np.array([q["dy_um"] for q in r])
        mx, my = (np.nanmean(dx), np.nanmean(dy)) if ok.any() else (0.0, 0.0)
        for j, (e, what) in enumerate(
            ((np.hypot(dx, dy), "error"), (np.hypot(dx - mx, dy - my), f"error about its mean ({mx:.3g}, {my:.3g}) um"))
        ):
            ax = axes[k, j]
            sc = ax.scatter(x[ok], y[ok], c=np.clip(e[ok], 1e-3, 1e4), norm=norm, cmap="viridis", s=12)
            ax.scatter(x[~ok], y[~ok], marker="x", c="red", s=12, label="no fix")
            ax.set_xlim(0, screen.width_mm)
            ax.set_ylim(screen.height_mm, 0)
            ax.set_aspect("equal")
            ax.set_title(f"{LABELS[name]}, {ok.sum()}/{len(r)} fixes: {what}", fontsize=8)
            ax.set_ylabel("y (mm)")
            if (~ok).any():
                ax.legend(loc="upper right", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("x (mm, screen frame, y down)")
    fig.colorbar(sc, ax=axes, label="position error (um)", shrink=0.5)
    fig.savefig(IMG / "peers-error-map.png", dpi=90)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for name in names:
        r = rec[name]
        e = np.sort(np.hypot([q["dx_um"] for q in r], [q["dy_um"] for q in r]))
        e = np.where(np.isfinite(e), e, np.inf)
        frac = np.arange(1, len(e) + 1) / len(e)
        line = ax.step(np.clip(e, 1e-4, None), frac, where="post", label=LABELS[name])[0]
        dx = np.array([q["dx_um"] for q in r])
        dy = np.array([q["dy_um"] for q in r])
        if np.isfinite(dx).any():
            c = np.sort(np.hypot(dx - np.nanmean(dx), dy - np.nanmean(dy)))
            c = np.where(np.isfinite(c), c, np.inf)
            ax.step(np.clip(c, 1e-4, None), frac, where="post", ls="--", color=line.get_color(), lw=0.9)
    ax.set_xscale("log")
    ax.set_xlabel(
        "position error (um); dashed: about the method's mean error; frames without a fix keep a curve below 1"
    )
    ax.set_ylabel("share of frames")
    ax.set_ylim(0, 1.01)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(IMG / "peers-error-cdf.png", dpi=110)
    plt.close(fig)


def views_plot(rows: dict, pose, seed: int):
    """The same pose seen on each row's pattern (whole noise-free frames)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rows)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.0), constrained_layout=True)
    for ax, name in zip(np.atleast_1d(axes), names):
        # the noise-free frame: the same picture, and a PNG a tenth the size
        img = np.clip(rows[name].twin.render(pose, np.random.default_rng(seed)).clean, 0, 255)
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="antialiased")
        ax.set_title(LABELS[name], fontsize=8)
        ax.set_axis_off()
    fig.savefig(IMG / "peers-views.png", dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="24 poses, module defaults, no tuning")
    ap.add_argument("--poses", type=int, default=None, help="number of random poses (default 200)")
    ap.add_argument("--seed", type=int, default=20261213)
    ap.add_argument("--tune-poses", type=int, default=40, help="poses for tuning the peers (own seed)")
    ap.add_argument("--no-tune", action="store_true", help="use the modules' default options")
    ap.add_argument(
        "--repeats", type=int, default=None, help="runs per frame and method, the fastest counts (default 3, --quick 1)"
    )
    ap.add_argument(
        "--calibration-poses",
        type=int,
        default=None,
        help="poses (own seed) for each method's one-time offset calibration and "
        "spiralpos's calibrate_camera; default 40, --quick 8",
    )
    ap.add_argument(
        "--square-poses",
        type=int,
        default=None,
        help="also run the first N poses on a colour-neutral screen (square openings); default 100, --quick 0",
    )
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/")
    args = ap.parse_args(argv)
    n = args.poses if args.poses is not None else (24 if args.quick else 200)
    tune_on = not (args.no_tune or args.quick)

    import cv2

    from spiralpos.peers import peer_preset
    from spiralpos.twin import CameraModel, ScreenModel, SensorModel

    cv2.setNumThreads(1)
    camera, sensor, screen_model = CameraModel(), SensorModel(), ScreenModel()
    twin_kw = {"screen": screen_model, "camera": camera, "sensor": sensor}
    screen = peer_preset("apriltag").screen
    scale0 = camera.nominal_scale_mm_per_px

    t_start = time.perf_counter()
    opts, tune_table = ({}, None)
    if tune_on:
        print(f"tuning the peers on {args.tune_poses} poses of their own seed", file=sys.stderr)
        opts, tune_table = tune(twin_kw, args.tune_poses, args.seed + 1, screen, camera, scale0)
    rows, missing = {}, {}
    sp, why = _spiralpos_row(twin_kw)
    if sp is None:
        missing["spiralpos"] = why
    else:
        rows["spiralpos"] = sp
    rows.update(_peer_rows(twin_kw, opts))
    n_cal = args.calibration_poses if args.calibration_poses is not None else (8 if args.quick else 40)
    offsets = {}
    if n_cal > 0:
        print(f"calibrating every row on {n_cal} poses of their own seed", file=sys.stderr)
        offsets, cam, why = calibrate(rows, n_cal, args.seed + 2, screen, camera, scale0)
        if "spiralpos" in rows:
            if cam is None:
                missing["spiralpos-cal"] = why
            else:
                pat = rows["spiralpos"].pattern
                import spiralpos

                rows["spiralpos-cal"] = Row(
                    "spiralpos-cal",
                    pat,
                    rows["spiralpos"].twin,
                    lambda f, p, cam=cam: spiralpos.locate(f, pat, camera=cam),
                    settings=f"locate(frame, pattern, camera=calibrate_camera("
                    f"{n_cal} frames at known poses, own seed)), cold",
                )
                offsets["spiralpos-cal"] = (0.0, 0.0)  # its calibration is its camera
    rows = {k: rows[k] for k in ROWS if k in rows}
    poses = random_poses(n, np.random.default_rng(args.seed), screen, camera, scale0)
    print(f"measuring {len(rows)} rows on {n} poses", file=sys.stderr)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 3)
    args._n_cal = n_cal
    rec = measure(rows, poses, args.seed, repeats=max(1, repeats))
    summ = {name: summarise(r, offsets.get(name)) for name, r in rec.items()}

    # the same poses on a screen whose pixels have no colour structure: what each method
    # does without the RGB stripes' bias (see docs/peers.md)
    n_sq = min(n, args.square_poses if args.square_poses is not None else (0 if args.quick else 100))
    square = None
    if n_sq > 0:
        sq_kw = {**twin_kw, "screen": ScreenModel(layout="square")}
        sq_rows = {}
        sp_sq, _ = _spiralpos_row(sq_kw)
        if sp_sq is not None:
            sq_rows["spiralpos"] = sp_sq
        sq_rows.update(_peer_rows(sq_kw, opts))
        print(f"measuring {len(sq_rows)} rows on {n_sq} poses, square openings", file=sys.stderr)
        sq_rec = measure(sq_rows, poses[:n_sq], args.seed, repeats=1)
        square = (n_sq, {name: summarise(r) for name, r in sq_rec.items()}, sq_rows)
    wall = time.perf_counter() - t_start

    md = render_md(summ, rows, missing, opts, tune_table, n, args, wall, square)
    print(md)
    if not args.no_write:
        from _report import write_section

        for kind in ("apriltag", "charuco"):
            rows[kind].pattern.save(IMG / f"peers-{kind}")
        plots(rec, rows, screen, [r for r in ROWS if r in rows])
        views_plot(rows, poses[0], args.seed)
        write_section("peers", md)
    return 0


def render_md(summ, rows, missing, opts, tune_table, n, args, wall, square=None) -> str:
    blur = np.median([s["blur_ms"] for s in summ.values()])
    out = [
        "## Side by side: spiralpos, AprilTag, ChArUco and the paper's method 3",
        "",
        f"`benchmarks/peers.py{' --quick' if args.quick else ''}{'' if args.poses is None else f' --poses {n}'}"
        f"{'' if args.seed == 20261213 else f' --seed {args.seed}'}`: {n} random poses over the phone screen "
        "(views wholly on the screen, any rotation, scale 5.2 um/px +- 2 %), the same twin camera "
        "(1280 x 1024, blur 1.5 px, 8-bit mono, shot and read noise, RGB-stripe LCD with black matrix) "
        "and the same noise draws for every row; only the pattern on the screen differs. "
        "Position error is the distance between the reported and the true frame centre on the screen; "
        "'after a one-time offset calibration' subtracts each method's mean error measured on "
        f"{getattr(args, '_n_cal', 0) or 'no'} calibration poses of their own seed "
        "(for spiralpos the calibrated row uses the locator's own calibrate_camera on the same frames). "
        "Times are single-thread: per frame the fastest of a few runs (other processes share the cores), "
        f"then the median over the frames; one GaussianBlur 5x5 of a frame took {blur:.2f} ms here.",
        "",
        table_md(summ, rows, missing),
        targets_md(summ, missing, tune_table),
    ]
    if square is not None:
        n_sq, sq_summ, sq_rows = square
        out += [
            f"The first {n_sq} of these poses again, on a screen whose pixels emit through one centred "
            'square opening (`ScreenModel(layout="square")`: no RGB stripes, so no colour bias of '
            "the edges; same settings, times from single runs):",
            "",
            table_md(sq_summ, sq_rows, {k: v for k, v in missing.items() if k not in sq_rows}),
            targets_md(sq_summ, {k: v for k, v in missing.items() if k not in sq_rows}),
        ]
    out += [
        "![error maps](img/peers-error-map.png)",
        "",
        "![error distributions](img/peers-error-cdf.png)",
        "",
        "![the same pose on each pattern](img/peers-views.png)",
        "",
        "Settings used:",
        "",
    ]
    for name in ROWS:
        if name in rows:
            out.append(f"* {LABELS[name]}: {rows[name].settings}")
    out += ["", "Detections per frame:", ""]
    for name, what in (("apriltag", "tags decoded"), ("charuco", "ChArUco corners found")):
        if name in summ and summ[name]["features"]:
            med, lo = summ[name]["features"]
            out.append(f"* {LABELS[name]}: {what} per frame: median {med:g}, fewest {lo}")
    out.append("")
    out.append("Why the frames without a fix had none:")
    out.append("")
    for name in ROWS:
        if name in summ and summ[name]["reasons"]:
            out.append(f"* {LABELS[name]}: " + "; ".join(f"{k} ({v})" for k, v in summ[name]["reasons"][:4]))
    if tune_table:
        out += [
            "",
            f"Peer settings were chosen on {args.tune_poses} poses of their own seed "
            "(ranked by fixes within 50 um, then within 500 um, then the p95 error about the mean of the "
            "fixes, or their median error when none is within 50 um, then time); the best three of each:",
            "",
        ]
        for name, t in tune_table.items():
            for _score, opt, s in t["ranked"][:3]:
                out.append(
                    f"* {name} {_fmt(opt)}: {s['fixes'] - s['gross']}/{s['n']} good fixes, p95 about "
                    f"the mean {_um(s['p95_c'])} um, RMS {_um(s['rms'])} um, {s['ms']:.1f} ms "
                    f"({s['ratio']:.1f} blurs)"
                )
            c, f = t["chosen"], t["fastest"]
            out.append(
                f"* {name}: used {_fmt(c[1])} (the fastest within 25 % of the best precision); "
                f"fastest with as many good fixes: {_fmt(f[1])}, {f[2]['ms']:.1f} ms "
                f"({f[2]['ratio']:.1f} blurs), p95 about the mean {_um(f[2]['p95_c'])} um"
            )
    out += ["", f"Wall time of this run: {wall / 60:.1f} min."]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
