"""The whole system on the twin: pattern, stage, camera, locator, calibration, control.

:func:`run_demo` builds the simulated rig (the paper's stage with the issue's faults:
5 % missed steps, 3 um backlash, 2 % dropped frames), measures the stage calibration
with the locator, runs a tour of absolute moves over the stroke and plots it.

With ``faults=True`` it shows the paper's point instead: the same tour, with the same
missed steps and a power cycle half-way, once by dead reckoning (counting steps, as an
incremental system does) and once closed on the absolute locator; it reports and plots
how far the first drifts from the second.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from ..jsonfile import json_safe, write_json_atomic
from .calibration import calibrate_stage
from .controller import Controller, DeadReckoning, default_tolerance_um
from .rig import sim_rig

__all__ = ["DemoResult", "run_demo"]

#: the tour, as fractions of the reachable box (a star through the spiral's centre)
_TOUR_FRACTIONS = (
    (0.10, 0.10),
    (0.90, 0.15),
    (0.50, 0.50),
    (0.15, 0.90),
    (0.85, 0.85),
    (0.30, 0.45),
    (0.95, 0.55),
    (0.05, 0.60),
    (0.60, 0.05),
    (0.45, 0.95),
    (0.75, 0.35),
    (0.50, 0.52),
)
_POWER_CYCLE_AFTER = 6  # moves


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` did.

    ``moves`` has one dict per move (target, final true error, iterations, time; for the
    fault demo both the dead-reckoning and the absolute run); ``summary`` the figures
    printed in ``lines``; ``plot_path`` the PNG, ``json_path`` the numbers.
    """

    ok: bool
    faults: bool
    seed: int
    locator_name: str
    plot_path: Path
    json_path: Path
    moves: tuple
    summary: dict
    lines: tuple = field(default=())


def _tour(ctl) -> list[tuple[float, float]]:
    box = ctl.reachable_box_mm(200)
    lo, hi = box.min(0) + 0.5, box.max(0) - 0.5
    return [tuple(float(v) for v in lo + f * (hi - lo)) for f in np.array(_TOUR_FRACTIONS)]


def _report(progress, i, n, msg):
    if progress is not None:
        progress(i, n, msg)


def _rig(seed, locator, *, missed=0.05):
    rig = sim_rig(seed, missed_step_probability=missed, backlash_um=3.0, drop_probability=0.02, locator=locator)
    rig.stage.enable()
    rig.camera.open()
    return rig


def run_demo(out_dir, *, faults: bool = False, seed: int = 0, progress=None, locator: str = "real") -> DemoResult:
    """Run the closed-loop demo on the simulated rig and write ``control-demo*.png``/``.json``.

    Parameters
    ----------
    out_dir : str or Path
        Output folder (created).
    faults : bool
        Dead reckoning against the absolute loop, with missed steps and a power cycle.
    seed : int
        Seed of the rig (stage, camera, locator noise).
    progress : callable, optional
        ``progress(step, total, message)`` after each stage of the run.
    locator : {'real', 'stub'}
        'real': every frame is rendered by the digital twin and located by
        ``spiralpos.locate`` (about a second per frame: a minute or two per demo);
        'stub': the truth-based stub on flat frames (a second in all).

    Returns
    -------
    DemoResult
        The moves, the summary, and the paths of the PNG and JSON written.

    Raises
    ------
    ConfigError
        An unknown ``locator`` or a ``seed`` that is not an integer.
    """
    if locator not in ("real", "stub"):
        raise ConfigError("demo.locator", locator, "'real' or 'stub'")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError("demo.seed", seed, "an integer")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return (_fault_demo if faults else _tour_demo)(out, int(seed), progress, locator)


def _tour_demo(out: Path, seed: int, progress, locator) -> DemoResult:
    rig = _rig(seed, locator)
    _report(progress, 0, len(_TOUR_FRACTIONS) + 2, f"simulated rig built; locator: {rig.locator_name}")
    n_steps = len(_TOUR_FRACTIONS) + 2
    cal_res = calibrate_stage(rig.stage, rig.camera, rig.locate)
    if not cal_res.success:
        raise RuntimeError(f"demo: stage calibration failed: {cal_res.reason}")
    cal = cal_res.calibration
    _report(progress, 1, n_steps, f"stage calibrated in {cal_res.moves} moves")
    ctl = Controller(rig.stage, rig.camera, rig.locate, cal, clock=rig.clock)
    moves, traces = [], []
    for i, (x, y) in enumerate(_tour(ctl)):
        res = ctl.move_to(x, y)
        true_err = float(np.hypot(*(rig.true_xy_mm() - (x, y)))) * 1e3
        moves.append(
            {
                "target_mm": [x, y],
                "status": res.status,
                "error_um": res.error_um,
                "true_error_um": true_err,
                "iterations": res.iterations,
                "seconds": res.seconds,
            }
        )
        traces.append(res)
        _report(
            progress,
            i + 2,
            n_steps,
            f"move {i + 1}: ({x:.3f}, {y:.3f}) mm, true error {true_err:.3f} um, {res.iterations} iterations",
        )
    tol = traces[0].tolerance_um
    errs = np.array([m["true_error_um"] for m in moves])
    its = np.array([m["iterations"] for m in moves])
    summary = {
        "moves": len(moves),
        "tolerance_um": tol,
        "all_within_tolerance": bool((errs <= tol).all()),
        "max_true_error_um": float(errs.max()),
        "mean_iterations": float(its.mean()),
        "max_iterations": int(its.max()),
        "simulated_seconds": float(sum(m["seconds"] for m in moves)),
        "frames_dropped": rig.camera.frames_dropped,
        "steps_missed": [int(v) for v in rig.stage.steps_missed],
        "calibration": cal.to_dict(),
        "true_calibration": rig.true_calibration().to_dict(),
        "locator": getattr(rig.locate, "name", rig.locator_name),
    }
    plot = out / "control-demo.png"
    _plot_tour(plot, rig, ctl, moves, traces, tol)
    jpath = out / "control-demo.json"
    write_json_atomic(jpath, json_safe({"summary": summary, "moves": moves}), indent=1)
    _report(progress, n_steps, n_steps, f"plot written to {plot}")
    ax, ay = cal.axis_angles_rad
    lines = (
        f"simulated rig: 50 mm stage, 5 % missed steps, 3 um backlash, 2 % dropped frames; "
        f"locator: {summary['locator']}",
        f"calibration: axes at {ax * 1e3:.3f} / {ay * 1e3:.3f} mrad (true 4.000), "
        f"{cal.steps_per_mm[0]:.0f} / {cal.steps_per_mm[1]:.0f} effective steps/mm, backlash "
        f"{cal.backlash_mm[0] * 1e3:.2f} / {cal.backlash_mm[1] * 1e3:.2f} um",
        f"{len(moves)} moves: all within {tol:.3f} um: {summary['all_within_tolerance']} "
        f"(worst {errs.max():.3f} um), {its.mean():.1f} iterations on average (max {its.max()})",
        f"plot: {plot}",
    )
    return DemoResult(
        summary["all_within_tolerance"], False, seed, summary["locator"], plot, jpath, tuple(moves), summary, lines
    )


def _fault_demo(out: Path, seed: int, progress, locator) -> DemoResult:
    runs = {}
    n_steps = 2 * len(_TOUR_FRACTIONS)
    done = 0
    for mode in ("dead_reckoning", "absolute"):
        rig = _rig(seed, locator)  # same seed: the same faults
        cal_res = calibrate_stage(rig.stage, rig.camera, rig.locate)
        cal = cal_res.calibration
        ctl = Controller(rig.stage, rig.camera, rig.locate, cal, clock=rig.clock)
        dr = DeadReckoning(rig.stage, cal, clock=rig.clock)
        tour = _tour(ctl)
        rows = []
        for i, (x, y) in enumerate(tour):
            if i == _POWER_CYCLE_AFTER:
                rig.stage.power_cycle()
                rig.stage.enable()
                if mode == "absolute":
                    # Counters lost: re-established explicitly, from fixes that agree (a
                    # move never re-references from a fix outside its gate by itself).
                    ctl.reference_from_fixes()
            res = dr.move_to(x, y) if mode == "dead_reckoning" else ctl.move_to(x, y)
            true_xy = rig.true_xy_mm()
            err = float(np.hypot(*(true_xy - (x, y)))) * 1e3
            rows.append(
                {
                    "target_mm": [x, y],
                    "true_mm": [float(v) for v in true_xy],
                    "true_error_um": err,
                    "believed_error_um": res.error_um,
                    "iterations": res.iterations,
                    "power_cycled_before": i == _POWER_CYCLE_AFTER,
                }
            )
            done += 1
            _report(progress, done, n_steps, f"{mode.replace('_', ' ')} move {i + 1}: true error {err:.3f} um")
        runs[mode] = {
            "rows": rows,
            "blocked_steps": [int(v) for v in rig.stage.steps_blocked],
            "tolerance_um": default_tolerance_um(cal),
            "locator": getattr(rig.locate, "name", rig.locator_name),
        }
    dr_err = np.array([r["true_error_um"] for r in runs["dead_reckoning"]["rows"]])
    ab_err = np.array([r["true_error_um"] for r in runs["absolute"]["rows"]])
    tol = runs["absolute"]["tolerance_um"]
    k = _POWER_CYCLE_AFTER
    summary = {
        "moves": len(ab_err),
        "power_cycle_before_move": k + 1,
        "tolerance_um": tol,
        "dead_reckoning_error_um": {
            "before_power_cycle_max": float(dr_err[:k].max()),
            "after_power_cycle_max": float(dr_err[k:].max()),
            "final": float(dr_err[-1]),
        },
        "absolute_error_um": {"max": float(ab_err.max()), "final": float(ab_err[-1])},
        "absolute_all_within_tolerance": bool((ab_err <= tol).all()),
        "drift_ratio_final": float(dr_err[-1] / max(ab_err[-1], 1e-6)),
        "dead_reckoning_steps_blocked_by_end_stops": runs["dead_reckoning"]["blocked_steps"],
    }
    moves = tuple(
        {
            "target_mm": a["target_mm"],
            "dead_reckoning_error_um": d["true_error_um"],
            "absolute_error_um": a["true_error_um"],
            "absolute_iterations": a["iterations"],
            "power_cycled_before": a["power_cycled_before"],
        }
        for d, a in zip(runs["dead_reckoning"]["rows"], runs["absolute"]["rows"])
    )
    plot = out / "control-demo-faults.png"
    _plot_faults(plot, runs, tol, k)
    jpath = out / "control-demo-faults.json"
    write_json_atomic(jpath, json_safe({"summary": summary, "moves": list(moves)}), indent=1)
    summary["locator"] = runs["absolute"]["locator"]
    lines = (
        f"locator: {summary['locator']}",
        f"same {len(ab_err)}-move tour, 5 % missed steps, 3 um backlash, 2 % dropped frames, "
        f"power cycle before move {k + 1}",
        f"dead reckoning: worst {dr_err[:k].max():.1f} um before the power cycle, "
        f"{dr_err[k:].max() / 1e3:.3f} mm after it (the counters restarted at 0)",
        f"absolute loop: worst {ab_err.max():.3f} um over all moves, all within {tol:.3f} um: "
        f"{summary['absolute_all_within_tolerance']}",
        f"plot: {plot}",
    )
    return DemoResult(
        summary["absolute_all_within_tolerance"],
        True,
        seed,
        runs["absolute"]["locator"],
        plot,
        jpath,
        moves,
        summary,
        lines,
    )


def _thumbnail(pattern, step: int = 4):
    import cv2

    fb = pattern.framebuffer
    h, w = fb.shape[0] // step, fb.shape[1] // step
    # area averaging: plain decimation would draw moire instead of the spiral
    return cv2.resize(fb, (w, h), interpolation=cv2.INTER_AREA), step * pattern.screen.pitch_mm


def _plot_tour(path, rig, ctl, moves, traces, tol):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..presets import pattern_preset

    pat = pattern_preset("default")
    img, px = _thumbnail(pat)
    last = rig.camera._last
    show_frame = last is not None and last.image.shape[0] >= 64
    fig = plt.figure(figsize=(16 if show_frame else 12, 5.2), constrained_layout=True)
    gs = fig.add_gridspec(1, 3 if show_frame else 2, width_ratios=(1.55, 1, 0.9) if show_frame else (1.55, 1))
    ax = fig.add_subplot(gs[0])
    ax.imshow(img, cmap="gray", extent=(0, img.shape[1] * px, img.shape[0] * px, 0), vmin=0, vmax=255)
    box = ctl.reachable_box_mm(0)
    ax.plot(*np.vstack([box, box[:1]]).T, "c--", lw=1, label="soft limits")
    pts = [(traces[0].trace[0].x_mm, traces[0].trace[0].y_mm)]
    for r in traces:
        pts.extend((t.x_mm, t.y_mm) for t in r.trace[1:])
    pts = np.array(pts)
    ax.plot(pts[:, 0], pts[:, 1], "-", color="tab:orange", lw=1.2, label="fixes along the way")
    tg = np.array([m["target_mm"] for m in moves])
    ax.plot(tg[:, 0], tg[:, 1], "o", mfc="none", mec="tab:red", ms=9, label="targets")
    for i, (x, y) in enumerate(tg):
        ax.annotate(str(i + 1), (x, y), textcoords="offset points", xytext=(6, 4), color="tab:red")
    ax.set_xlabel("screen x (mm)")
    ax.set_ylabel("screen y (mm, down)")
    ax.set_title("absolute moves on the screen (twin rig)")
    ax.legend(loc="lower right", fontsize=8)
    ax2 = fig.add_subplot(gs[1])
    for i, r in enumerate(traces):
        e = [max(t.error_um, 1e-3) for t in r.trace]
        ax2.semilogy(range(len(e)), e, "-o", ms=3, lw=1, label=f"move {i + 1}" if i < 6 else None)
    ax2.axhline(tol, color="k", ls="--", lw=1)
    ax2.text(0.2, tol * 1.3, f"tolerance {tol:.2f} um", fontsize=8)
    ax2.set_xlabel("iteration")
    ax2.set_ylabel("distance to target from the fix (um)")
    ax2.set_title("convergence of each move\n(5 % missed steps, 3 um backlash, 2 % dropped frames)", fontsize=10)
    ax2.legend(fontsize=7, ncol=2)
    if show_frame:
        ax3 = fig.add_subplot(gs[2])
        ax3.imshow(last.image, cmap="gray")
        f = traces[-1]
        ax3.set_title(
            f"the camera's last frame (twin, {last.image.shape[1]} x {last.image.shape[0]})\n"
            f"fix ({f.x_mm:.5f}, {f.y_mm:.5f}) mm, true error "
            f"{moves[-1]['true_error_um']:.3f} um",
            fontsize=9,
        )
        ax3.set_xticks([])
        ax3.set_yticks([])
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_faults(path, runs, tol, k):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dr = runs["dead_reckoning"]["rows"]
    ab = runs["absolute"]["rows"]
    n = np.arange(1, len(dr) + 1)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.8), constrained_layout=True)
    a1.semilogy(
        n, [max(r["true_error_um"], 1e-3) for r in dr], "s-", color="tab:red", label="dead reckoning (counting steps)"
    )
    a1.semilogy(
        n, [max(r["true_error_um"], 1e-3) for r in ab], "o-", color="tab:green", label="closed on the absolute locator"
    )
    a1.axhline(tol, color="k", ls="--", lw=1)
    a1.text(len(dr) + 0.4, tol * 1.15, f"tolerance {tol:.2f} um", fontsize=8, ha="right")
    a1.axvline(k + 0.5, color="tab:purple", ls=":", lw=1.5)
    a1.text(k + 0.6, tol * 3, "power cycle", color="tab:purple", fontsize=9)
    a1.set_xlabel("move")
    a1.set_ylabel("true distance to target after the move (um)")
    a1.set_title("drift: 5 % missed steps, 3 um backlash, power cycle")
    a1.legend(fontsize=8, loc="center left")
    for rows, c, lab in ((dr, "tab:red", "dead reckoning"), (ab, "tab:green", "absolute")):
        p = np.array([r["true_mm"] for r in rows])
        a2.plot(p[:, 0], p[:, 1], "-", color=c, lw=1, label=f"{lab}: where it went")
    t = np.array([r["target_mm"] for r in ab])
    a2.plot(t[:, 0], t[:, 1], "o", mfc="none", mec="k", ms=9, label="targets")
    a2.invert_yaxis()
    a2.set_aspect("equal")
    a2.set_xlabel("screen x (mm)")
    a2.set_ylabel("screen y (mm, down)")
    a2.set_title("where the camera really ended")
    a2.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
