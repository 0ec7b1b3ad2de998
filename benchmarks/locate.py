"""Benchmark of the absolute locator on twin frames of the paper's rig.

Writes the ``locate`` section of docs/performance.md: every target of issue 4 with its
measured figure.  Run from the repository root:

    .venv/bin/python benchmarks/locate.py --quick          # ~30 poses, a few minutes
    .venv/bin/python benchmarks/locate.py --poses 400      # the full run used for the docs

Single thread (BLAS and OpenCV), speed as ratios to one cv2.GaussianBlur 5x5 of the same
frame in the same process, both in CPU time (the machine is shared; wall time would charge
other processes' load to the longer call).  The lattice offsets of the camera are calibrated first on
separate frames at known poses (camera.py: calibrate_camera), as a real rig would be.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import write_section  # noqa: E402


def _view_on_screen(pattern, pose, shape_hw) -> bool:
    from spiralpos.pose import camera_to_screen_mm

    h, w = shape_hw
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], float)
    s = camera_to_screen_mm(pose, corners, shape_hw)
    return bool(np.all(pattern.screen.contains_mm(s[:, 0], s[:, 1])))


def _random_pose(rng, pattern, nominal):
    from spiralpos.pose import Pose

    return Pose(float(rng.uniform(0, pattern.screen.width_mm)), float(rng.uniform(0, pattern.screen.height_mm)),
                float(rng.uniform(-math.pi, math.pi)), nominal * float(rng.uniform(0.9, 1.1)))


def _special_poses(pattern, nominal):
    from spiralpos.pose import Pose

    cx, cy = pattern.design.centre_mm
    w, h = pattern.screen.width_mm, pattern.screen.height_mm
    return [Pose(cx, cy, 0.0, nominal), Pose(cx + 0.4, cy - 0.3, 2.0, nominal),
            Pose(4.0, 3.5, 0.3, nominal), Pose(w - 4.0, 3.5, -1.2, nominal),
            Pose(4.0, h - 3.5, 2.5, nominal), Pose(w - 4.0, h - 3.5, -2.8, nominal),
            Pose(1.0, cy, 0.7, nominal), Pose(cx, 0.8, -0.4, nominal)]


def _clock():
    # CPU time of this process: everything runs single-threaded, and on a shared machine
    # wall time charges other processes' load to whichever call is preempted
    return time.process_time()


def _blur_ms(frame, repeats=25):
    import cv2

    t = _clock()
    for _ in range(repeats):
        cv2.GaussianBlur(frame, (5, 5), 0)
    return 1e3 * (_clock() - t) / repeats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="30 poses, 4 CRLB poses, 10 comparison poses")
    ap.add_argument("--poses", type=int, default=400, help="random poses (default 400)")
    ap.add_argument("--crlb", type=int, default=10, help="poses with a Cramer-Rao bound (1-2 s each)")
    ap.add_argument("--compare", type=int, default=40, help="poses for the paper methods and spiral-only")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/performance.md")
    ap.add_argument("--figures", action="store_true", help="only draw docs/img/locator-*.png (stages on one frame)")
    args = ap.parse_args(argv)
    if args.figures:
        return figures()
    if args.quick:
        args.poses, args.crlb, args.compare = 30, 4, 10

    import cv2

    cv2.setNumThreads(1)
    from spiralpos import pattern_preset
    from spiralpos.geometry import wrap_angle_rad
    from spiralpos.locator import CameraInfo, locate
    from spiralpos.locator.camera import calibrate_camera
    from spiralpos.pose import Pose
    from spiralpos.twin import Twin, crlb

    pattern = pattern_preset("default")
    twin = Twin(pattern)
    nominal = twin.camera.nominal_scale_mm_per_px
    shape = twin.camera.shape_hw
    rng = np.random.default_rng(args.seed)

    # -- calibration of the lattice offsets on separate frames --------------------------
    t_cal = time.perf_counter()
    cal_rng = np.random.default_rng(args.seed + 1)
    frames, poses = [], []
    for _ in range(12):
        p = Pose(cal_rng.uniform(12, 76), cal_rng.uniform(10, 40), cal_rng.uniform(-math.pi, math.pi),
                 nominal * cal_rng.uniform(0.95, 1.05))
        frames.append(twin.render(p, cal_rng).image)
        poses.append(p)
    camera = calibrate_camera(frames, poses, pattern, CameraInfo(scale_mm_per_px=nominal))
    t_cal = time.perf_counter() - t_cal

    # -- the main run ---------------------------------------------------------------------
    pose_list = _special_poses(pattern, nominal) + [_random_pose(rng, pattern, nominal) for _ in range(args.poses)]
    rows = []
    t_run = time.perf_counter()
    for i, pose in enumerate(pose_list):
        r = twin.render(pose, rng)
        frame = r.image
        blur = _blur_ms(frame)
        t = _clock()
        fix = locate(frame, pattern, camera)
        cold = 1e3 * (_clock() - t)
        row = {"pose": pose, "on_screen": _view_on_screen(pattern, pose, shape), "fix": fix,
               "blur_ms": blur, "cold_ms": cold, "track_ms": math.nan, "track": None}
        if fix.ok:
            step = rng.normal(0, 0.01, 2)  # a 10 um move between frames, 0.1 mrad turn
            moved = Pose(pose.x_mm + step[0], pose.y_mm + step[1], pose.theta_rad + rng.normal(0, 1e-4),
                         pose.scale_mm_per_px)
            f2 = twin.render(moved, rng).image
            t = _clock()
            tr = locate(f2, pattern, camera, prior=fix)
            row["track_ms"] = 1e3 * (_clock() - t)
            row["track"] = (moved, tr)
        rows.append(row)
        if (i + 1) % 25 == 0:
            print(f"  {i + 1}/{len(pose_list)} poses", file=sys.stderr)
    t_run = time.perf_counter() - t_run

    def errors(pose, f):
        ex = f.x_mm - pose.x_mm
        ey = f.y_mm - pose.y_mm
        eth = float(wrap_angle_rad(f.theta_rad - pose.theta_rad))
        es = f.scale_mm_per_px / pose.scale_mm_per_px - 1.0
        return ex, ey, eth, es

    ok = [(rw["pose"], rw["fix"]) for rw in rows if rw["fix"].ok]
    ok += [rw["track"] for rw in rows if rw["track"] is not None and rw["track"][1].ok]
    e = np.array([errors(p, f) for p, f in ok])
    sig = np.array([(f.sigma_x_mm, f.sigma_y_mm) for _, f in ok])
    wrong = [(p, f) for (p, f), ee, ss in zip(ok, e, sig)
             if abs(ee[0]) > 1e-4 or abs(ee[1]) > 1e-4 or abs(ee[0]) > 5 * ss[0] or abs(ee[1]) > 5 * ss[1]]
    good = np.array([not (abs(ee[0]) > 1e-4 or abs(ee[1]) > 1e-4) for ee in e]) if len(e) else np.zeros(0, bool)
    eg, sg = e[good], sig[good]
    rms_xy_nm = 1e6 * np.sqrt(np.mean(eg[:, :2] ** 2, axis=0)) if len(eg) else np.full(2, np.nan)
    norm = eg[:, :2] / sg if len(eg) else np.zeros((0, 2))
    norm_rms = np.sqrt(np.mean(norm ** 2, axis=0)) if len(eg) else np.full(2, np.nan)
    rms_th = float(np.sqrt(np.mean(eg[:, 2] ** 2))) if len(eg) else math.nan
    rms_s = float(np.sqrt(np.mean(eg[:, 3] ** 2))) if len(eg) else math.nan
    on = [rw for rw in rows if rw["on_screen"]]
    nofix_on = [rw for rw in on if not rw["fix"].ok]
    nofix_all = [rw for rw in rows if not rw["fix"].ok]
    reasons = {}
    for rw in nofix_all:
        key = rw["fix"].reason.split("(")[0].strip()
        reasons[key] = reasons.get(key, 0) + 1
    cold_ratio = np.array([rw["cold_ms"] / rw["blur_ms"] for rw in rows if rw["fix"].ok])
    track_ratio = np.array([rw["track_ms"] / rw["blur_ms"] for rw in rows if rw["track"] is not None])
    blur_med = float(np.median([rw["blur_ms"] for rw in rows]))

    # -- CRLB on a few ok poses -------------------------------------------------------------
    crlb_rows = []
    for rw in [rw for rw in rows[8:] if rw["fix"].ok and rw["on_screen"]][: args.crlb]:
        b = crlb(twin, rw["pose"])
        if b.success:
            ex, ey, _, _ = errors(rw["pose"], rw["fix"])
            crlb_rows.append((b.sigma["x_mm"], b.sigma["y_mm"], rw["fix"].sigma_x_mm, rw["fix"].sigma_y_mm, ex, ey))
    cr = np.array(crlb_rows) if crlb_rows else np.full((1, 6), np.nan)
    crlb_rms_nm = 1e6 * np.sqrt(np.mean(cr[:, :2] ** 2, axis=0))
    sig_over_crlb = np.median(cr[:, 2:4] / cr[:, :2], axis=0)

    # -- paper methods and spiral-only on the same frames ---------------------------------
    cmp_rng = np.random.default_rng(args.seed + 2)
    methods = ("production", "paper1", "paper2", "paper3", "spiral-only")
    stats = {m: {"err": [], "fail": 0, "ms": []} for m in methods}
    cam_exact = {}
    for rw in rows[8: 8 + args.compare]:
        pose = rw["pose"]
        frame = twin.render(pose, cmp_rng).image
        for m in methods:
            cam = camera
            if m == "spiral-only":
                # its best case: the scale known to 0.1 % (it has no lattice to measure it)
                cam = CameraInfo(scale_mm_per_px=pose.scale_mm_per_px, scale_tolerance=0.002)
            t = _clock()
            f = locate(frame, pattern, cam, method=m)
            stats[m]["ms"].append(1e3 * (_clock() - t))
            if f.ok:
                stats[m]["err"].append(math.hypot(f.x_mm - pose.x_mm, f.y_mm - pose.y_mm))
            else:
                stats[m]["fail"] += 1
    del cam_exact

    # -- report -----------------------------------------------------------------------------
    n_all = len(rows)
    n_ok = sum(rw["fix"].ok for rw in rows)

    def yes(c):
        return "met" if c else "**not met**"

    tgt = []
    rms_max = float(np.max(rms_xy_nm))
    tgt.append(("RMS position error (x, y)", "<= 2 nm", f"{rms_xy_nm[0]:.2f}, {rms_xy_nm[1]:.2f} nm", yes(rms_max <= 2.0)))
    ratio = rms_xy_nm / crlb_rms_nm
    tgt.append(("RMS error / CRLB (x, y)", "<= 1.5", f"{ratio[0]:.2f}, {ratio[1]:.2f} (CRLB RMS {crlb_rms_nm[0]:.2f}, "
                f"{crlb_rms_nm[1]:.2f} nm on {len(crlb_rows)} poses)", yes(np.all(ratio <= 1.5))))
    tgt.append(("RMS rotation error", "<= 2 urad", f"{1e6 * rms_th:.2f} urad", yes(rms_th <= 2e-6)))
    tgt.append(("RMS scale error", "<= 1e-6", f"{rms_s:.2e}", yes(rms_s <= 1e-6)))
    tgt.append(("wrong fixes (ok, error > 5 sigma or > 100 nm)", "0",
                f"{len(wrong)} of {len(ok)} ok fixes (cold and tracking)", yes(len(wrong) == 0)))
    frac = len(nofix_on) / max(len(on), 1)
    tgt.append(("no_fix, views wholly on the screen", "<= 0.5 %", f"{100 * frac:.2f} % ({len(nofix_on)} of {len(on)})",
                yes(frac <= 0.005)))
    tgt.append(("normalised error RMS (x, y)", "0.7 .. 1.5", f"{norm_rms[0]:.2f}, {norm_rms[1]:.2f}",
                yes(np.all((norm_rms >= 0.7) & (norm_rms <= 1.5)))))
    cr_med = float(np.median(cold_ratio)) if len(cold_ratio) else math.nan
    tr_med = float(np.median(track_ratio)) if len(track_ratio) else math.nan
    tgt.append(("cold fix time / GaussianBlur 5x5", "<= 20", f"{cr_med:.0f} (median CPU time; blur {blur_med:.2f} ms)",
                yes(cr_med <= 20)))
    tgt.append(("tracking fix time / GaussianBlur 5x5", "<= 5", f"{tr_med:.0f} (median)", yes(tr_med <= 5)))

    md = [f"Twin frames of the paper rig (1280 x 1024 mono 8-bit, 5.2 um/px nominal, scale +-10 %, all "
          f"rotations, whole screen incl. {8} fixed poses at the marker, corners and edges): "
          f"{n_all} cold fixes plus a tracking fix (10 um move, prior = the cold fix) for each ok one; "
          f"{n_ok} ok.  Lattice offsets calibrated on 12 separate frames ({t_cal:.0f} s).  "
          f"Run time {t_run / 60:.1f} min, i.e. {t_run / n_all:.2f} s per pose including two twin renders; "
          f"the issue's 10,000 poses would take {10000 * t_run / n_all / 3600:.1f} h here, so this run uses "
          f"{n_all} (`--poses N` to change).", "",
          "| target | goal | measured | |", "|---|---|---|---|"]
    md += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in tgt]
    md += ["", f"Reported sigma vs the twin's CRLB (median over the CRLB poses): x {sig_over_crlb[0]:.2f}, "
               f"y {sig_over_crlb[1]:.2f} times the bound.", ""]
    if wrong:
        md += ["Wrong fixes: " + "; ".join(
            f"pose ({p.x_mm:.3f}, {p.y_mm:.3f}, {p.theta_rad:.3f}, s {p.scale_mm_per_px:.6f}): error "
            f"({1e6 * (f.x_mm - p.x_mm):.1f}, {1e6 * (f.y_mm - p.y_mm):.1f}) nm, sigma ({1e6 * f.sigma_x_mm:.1f}, "
            f"{1e6 * f.sigma_y_mm:.1f}) nm" for p, f in wrong[:5]), ""]
    if reasons:
        md += ["no_fix reasons: " + "; ".join(f"{k} ({v})" for k, v in sorted(reasons.items(), key=lambda t: -t[1])), ""]
    md += ["Estimators side by side on the same frames "
           f"({args.compare} random poses; the paper's methods get the lattice's scale and rotation; "
           "spiral-only gets the true scale to 0.1 %, its best case):", "",
           "| method | ok | median error | errors > 100 um | median time / blur |", "|---|---|---|---|---|"]
    for m in methods:
        st = stats[m]
        n = len(st["err"]) + st["fail"]
        errs = np.array(st["err"])
        med = float(np.median(errs)) if len(errs) else math.nan
        big = int(np.sum(errs > 0.1)) if len(errs) else 0
        med_s = f"{1e6 * med:.1f} nm" if med < 1e-3 else f"{1e3 * med:.1f} um"
        md.append(f"| {m} | {len(errs)} of {n} | {med_s if len(errs) else '-'} | {big} | "
                  f"{np.median(st['ms']) / blur_med:.0f} |")
    md += ["", "What would close the gaps: see docs/locator.md (performance notes)."]
    text = "\n".join(md)
    print(text)
    if not args.no_write:
        write_section("locate", text)
    return 0


def figures() -> int:
    """Pictures of each stage on one twin frame, for docs/locator.md."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spiralpos import pattern_preset
    from spiralpos.locator import CameraInfo
    from spiralpos.locator.frontend import edge_points, extract_plane, lowpass_decimated
    from spiralpos.locator.lattice import _hann, coarse_lattice, measure_lattice
    from spiralpos.locator.spiral_fit import _arm_lcm, _coherence, fit_spiral, model_residuals, ray_centre_px
    from spiralpos.pose import Pose, camera_to_screen_mm, screen_to_camera_px
    from spiralpos.twin import Twin

    out = Path(__file__).resolve().parent.parent / "docs" / "img"
    out.mkdir(parents=True, exist_ok=True)
    pattern = pattern_preset("default")
    twin = Twin(pattern)
    pose = Pose(30.1, 20.2, 0.3, 0.0052)
    rng = np.random.default_rng(7)
    frame = twin.render(pose, rng).image
    plane = extract_plane(frame)
    p = pattern.screen.pitch_mm
    cam = CameraInfo(scale_mm_per_px=0.0052)

    # 1. the frame and a zoom on the lattice
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.4))
    ax[0].imshow(frame, cmap="gray", vmin=0, vmax=255)
    ax[0].set_title("twin frame, 1280 x 1024 (x=30.1, y=20.2 mm, theta=0.3 rad)")
    ax[1].imshow(frame[400:480, 600:700], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    ax[1].set_title("zoom 100 x 80 px: LCD pixels (RGB stripes, black matrix)")
    for a in ax:
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(out / "locator-frame.png", dpi=90)
    plt.close(fig)

    # 2. front end
    st = coarse_lattice(plane, period_range_px=cam.period_range_px(p))
    period = 2 * math.pi / st[0]
    lp = lowpass_decimated(plane, decimation=4, period_px=period)
    e = edge_points(plane, decimation=4, period_px=period, line_width_px=2 * period)
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    ax[0].imshow(lp, cmap="gray")
    ax[0].set_title("decimated x4, lattice blurred away")
    ax[1].imshow(lp < 0.5 * (e.lit_dn + e.ink_dn), cmap="gray_r")
    ax[1].set_title("ink mask (threshold halfway)")
    ax[2].imshow(lp, cmap="gray", extent=(0, 1280, 1024, 0))
    ax[2].scatter(e.uv_px[:, 0], e.uv_px[:, 1], s=0.3, c="tab:red")
    q = e.uv_px[::60]
    n = e.normal[::60]
    ax[2].quiver(q[:, 0], q[:, 1], n[:, 0], -n[:, 1], color="tab:cyan", scale=40, width=0.003)
    ax[2].set_title(f"{e.n} edge points with their normals")
    for a in ax:
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(out / "locator-frontend.png", dpi=90)
    plt.close(fig)

    # 3. lattice: spectrum of a lit window and the lit weight
    n = 256
    tile = plane[:n, :n] - plane[:n, :n].mean()
    hw = _hann(n)
    spec = np.fft.fftshift(np.abs(np.fft.fft2(tile * hw[:, None] * hw[None, :])))
    wgt = cv2.resize(e.lit_weight, (plane.shape[1], plane.shape[0]))
    lat = measure_lattice(plane, period_range_px=cam.period_range_px(p), start=st, weight=wgt)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.6))
    f = np.fft.fftshift(np.fft.fftfreq(n))
    ax[0].imshow(np.log10(spec + 1), cmap="magma", extent=(f[0], f[-1], f[-1], f[0]))
    for ax_i in range(2):
        for m in (1, 2, 3):
            kk = m * lat.k_rad_per_px[ax_i] / (2 * math.pi)
            for sg in (1, -1):
                ax[0].plot(sg * kk[0], sg * kk[1], "o", mfc="none", mec="cyan", ms=9)
    ax[0].set_xlabel("f_u, cycles/px")
    ax[0].set_ylabel("f_v, cycles/px")
    ax[0].set_title("log spectrum of a lit 256 px window; circles: refined\nlattice harmonics m = 1, 2, 3 of both axes")
    ax[1].imshow(wgt, cmap="viridis")
    ax[1].set_title("weight of the lattice sums (lit, away from edges)")
    ax[1].set_xticks([])
    ax[1].set_yticks([])
    fig.tight_layout()
    fig.savefig(out / "locator-lattice.png", dpi=90)
    plt.close(fig)

    # 4. centre search: rays and log-polar coherence along the ray
    scale = p * lat.kappa_rad_per_px / (2 * math.pi)
    des = pattern.design
    line = ~e.wide
    uvl, nrl = e.uv_px[line], e.normal[line]
    cen, _ = ray_centre_px(uvl, nrl, e.strength[line], des.b)
    ref = uvl.mean(axis=0)
    dirv = (cen - ref) / np.hypot(*(cen - ref))
    dd = np.arange(0.25, 100.0, 0.05)
    cands = ref[None, :] + (dd / scale)[:, None] * dirv
    qc = uvl - 0.5 * (des.line_width_px * p / scale) * nrl
    idx = np.linspace(0, len(qc) - 1, 300).astype(int)
    coh, _ = _coherence(qc[idx], e.strength[line][idx], cands, scale, des.a_mm, des.b, _arm_lcm(des),
                        des.marker_radius_mm + 0.2)
    true_c = screen_to_camera_px(pose, np.array(des.centre_mm), plane.shape)
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    ax.plot(dd, coh, lw=1)
    ax.axvline(np.hypot(*(true_c - ref)) * scale, color="k", ls="--", label="true distance")
    ax.axvline(np.hypot(*(cen - ref)) * scale, color="tab:red", ls=":", label="rays' intersection")
    ax.set_xlabel("distance from the view to the spiral centre along the ray, mm")
    ax.set_ylabel("log-polar coherence |<exp(i N psi)>|")
    ax.legend()
    ax.set_title("finding the spiral centre: coherence of the arms' log-polar phase")
    fig.tight_layout()
    fig.savefig(out / "locator-centre.png", dpi=90)
    plt.close(fig)

    # 5. the fitted model: edge points on the screen, residuals
    _, thetas = (scale, [-lat.phi_rad + m * math.pi / 2 for m in range(4)])
    fit = fit_spiral(pattern, e, plane.shape, thetas=thetas, scale=scale)
    fpose = Pose(fit.x_mm, fit.y_mm, fit.theta_rad, scale)
    s_pts = camera_to_screen_mm(fpose, e.uv_px, plane.shape)
    res, _, _ = model_residuals(pattern, s_pts, fit.line_width_mm)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.6))
    xs = np.linspace(s_pts[:, 0].min() - 0.3, s_pts[:, 0].max() + 0.3, 500)
    ys = np.linspace(s_pts[:, 1].min() - 0.3, s_pts[:, 1].max() + 0.3, 400)
    gx, gy = np.meshgrid(xs, ys)
    from spiralpos.raster import is_ink

    ax[0].imshow(is_ink(pattern, gx, gy), cmap="Greys", extent=(xs[0], xs[-1], ys[-1], ys[0]), alpha=0.5)
    ax[0].scatter(s_pts[:, 0], s_pts[:, 1], s=0.3, c="tab:red")
    ax[0].set_xlabel("screen x, mm")
    ax[0].set_ylabel("screen y, mm")
    ax[0].set_title(f"edge points at the fitted pose on the pattern model ({fit.arms_seen} arm windings)")
    ax[1].hist(1e3 * res, bins=120, range=(-25, 25))
    ax[1].set_xlabel("edge residual, um")
    ax[1].set_title(f"coarse fit: robust RMS {fit.rms_um:.1f} um; error ({1e3 * (fit.x_mm - pose.x_mm):.1f}, "
                    f"{1e3 * (fit.y_mm - pose.y_mm):.1f}) um")
    fig.tight_layout()
    fig.savefig(out / "locator-fit.png", dpi=90)
    plt.close(fig)
    print("figures written to", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
