"""Regression check of the locator: every fix recorded at full precision, two records compared.

A refactoring that must not change behaviour (modules moved, code shared) is checked by
recording every fix of a fixed set of frames before and after it, and comparing the two
records field by field.  Run ``record`` with each code's own interpreter (the record takes
the ``spiralpos`` that interpreter imports, and by default the ``benchmarks/locate.py`` of
the same repository), then ``compare``:

    cd /tmp/base && /tmp/base/.venv/bin/python /work/main/benchmarks/fix_regression.py \\
        record --poses 240 --cache /tmp/fixcache --out /tmp/golden-base.json
    cd /work/main && .venv/bin/python benchmarks/fix_regression.py \\
        record --poses 240 --cache /tmp/fixcache --out /tmp/golden-new.json
    .venv/bin/python benchmarks/fix_regression.py compare /tmp/golden-base.json /tmp/golden-new.json

``record``: poses 0..N-1 of benchmarks/locate.py's pose model (``pose_pair``: 8 fixed poses,
then random ones over the whole screen; same seed, same frames), their two frames each read
from (or rendered once into) its lossless frame cache (``FrameCache``).  The camera is
calibrated as benchmarks/locate.py calibrates it (``calibration_frames``: 12 frames at known
poses, seed + 1; ``calibrate_camera``), three times: plain, with the screen response (as
``--polish``) and with ``rolling_shutter`` in camera.json (as ``--rolling-shutter``).  Each
pose's cold frame is located with every camera, and its tracking frame with the cold fix as
the prior (when the cold fix is ok), as benchmarks/locate.py does:

    uncal_cold, uncal_track      camera.json with the nominal scale alone (not calibrated)
    cal_cold, cal_track          the calibrated lattice offsets and lens
    polish_cold, polish_track    calibrated with the screen response: the polished fixes
    rs_cold, rs_track            calibrated, camera.json with rolling_shutter true

Every field of each Fix and of its Diagnostics is stored (floats as exact shortest reprs,
NaN as NaN; the covariance's 16 entries; the four sigmas), except the Diagnostics'
``timings_ms`` (CPU times: never the same twice).  The record also holds the four
camera.json dicts (``CameraInfo.to_dict()``), the SHA-256 of every frame (the calibration's
and each pose's) and each pose's truth, so that a difference of the inputs is told from one
of the locator.  One fix per line of the JSON file, so ``diff`` shows them too.

``compare A B``: the fixes matched by (configuration, pose); per configuration the number
compared and the largest difference of each field (positions in nm, angles in urad, the
scale in ppm); every status or reason change; every camera.json difference.  Exit 1 when a
position differs by more than 1e-6 nm, or any other field (or camera.json entry) by more
than 1e-12 relative, or a status, reason or any text or flag differs, or a fix is only in
one record; 0 otherwise.

Single-threaded BLAS and OpenCV in every process (as benchmarks/locate.py); ``--workers N``
spawns N such processes (each pose's fixes depend on that pose's frames alone).
"""

from __future__ import annotations

import os

# before numpy is imported, here and in every spawned worker (they import this module)
for _v in (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _pool import WorkerPool  # noqa: E402

FORMAT = "spiralpos fix-regression 1"
SEED = 2026  # benchmarks/locate.py's default seed
CALIBRATION_FRAMES = 12  # as benchmarks/locate.py: 12 frames at known poses, seed + 1
CAMERAS = ("uncal", "cal", "polish", "rs")
CONFIGS = tuple(f"{c}_{k}" for c in CAMERAS for k in ("cold", "track"))
POSITION_TOL_MM = 1e-12  # 1e-6 nm
REL_TOL = 1e-12
SKIPPED_FIELDS = ("diagnostics.timings_ms",)  # CPU times
# display units of the main fields: (scale factor, unit); "ppm" is relative to the value
UNITS = {
    "x_mm": (1e6, "nm"),
    "y_mm": (1e6, "nm"),
    "sigma_x_mm": (1e6, "nm"),
    "sigma_y_mm": (1e6, "nm"),
    "theta_rad": (1e6, "urad"),
    "sigma_theta_rad": (1e6, "urad"),
    "scale_mm_per_px": (None, "ppm"),
    "sigma_scale_mm_per_px": (None, "ppm"),
}
POSITION_FIELDS = ("x_mm", "y_mm")


# -- flattening of fixes and camera.json dicts ---------------------------------------------
def _plain(v):
    """A JSON-ready scalar: numpy scalars to Python ones, the rest as is."""
    if isinstance(v, (bool, str)) or v is None:
        return v
    try:
        import numpy as np

        if isinstance(v, np.bool_):
            return bool(v)
        if isinstance(v, np.integer):
            return int(v)
        if isinstance(v, np.floating):
            return float(v)
    except ImportError:  # pragma: no cover
        pass
    if isinstance(v, int):
        return int(v)
    if isinstance(v, float):
        return float(v)
    return str(v)


def flatten(obj, prefix: str = "", out: dict | None = None) -> dict:
    """{dotted.name[i][j]: scalar} of a dataclass, dict, sequence or array, depth first."""
    import dataclasses

    out = {} if out is None else out
    if prefix in SKIPPED_FIELDS:
        return out
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            flatten(getattr(obj, f.name), f"{prefix}.{f.name}" if prefix else f.name, out)
    elif isinstance(obj, dict):
        for k in obj:
            flatten(obj[k], f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(obj, (list, tuple)) or (hasattr(obj, "tolist") and not _is_scalar(obj)):
        seq = obj.tolist() if hasattr(obj, "tolist") else obj
        for j, v in enumerate(seq):
            flatten(v, f"{prefix}[{j}]", out)
        if not seq:
            out[prefix] = []
    else:
        out[prefix] = _plain(obj)
    return out


def _is_scalar(v) -> bool:
    return getattr(v, "ndim", 1) == 0


def fix_record(config: str, i: int, fix) -> dict:
    """One line of the record: the fix's every field (and its sigmas), flattened."""
    d = {"config": config, "i": i}
    d.update(flatten(fix))
    for name in ("sigma_x_mm", "sigma_y_mm", "sigma_theta_rad", "sigma_scale_mm_per_px"):
        d[name] = _plain(getattr(fix, name))
    return d


# -- the work of each process ---------------------------------------------------------------
_W: dict = {}


def _load_locate_benchmark(benchmarks: str):
    """benchmarks/locate.py of the given directory as a module (its pose model, frame cache
    and calibration frames)."""
    import importlib.util

    path = Path(benchmarks) / "locate.py"
    name = "locate_benchmark_for_fix_regression"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _calibrate_camera():
    """calibrate_camera from where it is: spiralpos.calibration (after the move), else
    spiralpos.locator.camera; and where it came from."""
    try:
        from spiralpos.calibration import calibrate_camera

        return calibrate_camera, "spiralpos.calibration"
    except ImportError:
        from spiralpos.locator.camera import calibrate_camera

        return calibrate_camera, "spiralpos.locator.camera"


def _init_worker(cfg: dict) -> None:
    import cv2

    cv2.setNumThreads(1)
    from spiralpos import pattern_preset
    from spiralpos.twin import Twin

    lb = _load_locate_benchmark(cfg["benchmarks"])
    pattern = pattern_preset("default")
    twin = Twin(pattern)
    _W.clear()
    _W.update(
        cfg=cfg,
        lb=lb,
        pattern=pattern,
        twin=twin,
        nominal=twin.camera.nominal_scale_mm_per_px,
        cache=lb.FrameCache(cfg["cache"], lb.render_settings(twin, cfg["seed"])),
    )


def _sha256(a) -> str:
    import hashlib

    import numpy as np

    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str} {a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _work(task):
    kind = task[0]
    if kind == "calibrate":
        from spiralpos.locator import CameraInfo

        _, name, frames, poses, rolling, response = task
        calibrate_camera, _ = _calibrate_camera()
        try:  # camera.json format 2 (the records nested), else format 1 (flat)
            from spiralpos.locator.models.camera import Readout

            start = CameraInfo(scale_mm_per_px=_W["nominal"], readout=Readout(rolling_shutter=rolling))
        except ImportError:
            start = CameraInfo(scale_mm_per_px=_W["nominal"], rolling_shutter=rolling)
        cam = calibrate_camera(frames, poses, _W["pattern"], start, screen_response=response)
        return {"kind": kind, "name": name, "camera": cam}
    from spiralpos.locator import locate

    _, i, cameras = task
    lb, cache, twin, pattern = _W["lb"], _W["cache"], _W["twin"], _W["pattern"]
    pose, moved, rng = lb.pose_pair(i, _W["cfg"]["seed"], pattern, _W["nominal"])
    rendered = not cache.has(i)
    if rendered:
        import numpy as np

        frames = np.stack([twin.render(pose, rng).image, twin.render(moved, rng).image])
        cache.store(i, pose, moved, frames)
    else:
        cache.check(i, pose, moved)
        frames = cache.load(i)
    fixes = []
    for cname in CAMERAS:
        cam = cameras[cname]
        cold = locate(frames[0], pattern, cam)
        fixes.append(fix_record(f"{cname}_cold", i, cold))
        if cold.ok:
            fixes.append(fix_record(f"{cname}_track", i, locate(frames[1], pattern, cam, prior=cold)))
    inputs = {
        "i": i,
        "pose": [float(v) for v in (pose.x_mm, pose.y_mm, pose.theta_rad, pose.scale_mm_per_px)],
        "moved": [float(v) for v in (moved.x_mm, moved.y_mm, moved.theta_rad, moved.scale_mm_per_px)],
        "frames_sha256": _sha256(frames),
    }
    return {"kind": kind, "i": i, "rendered": rendered, "inputs": inputs, "fixes": fixes}


def _git(root: Path, *args) -> str:
    import subprocess

    try:
        return subprocess.run(
            ["git", "-C", str(root), *args], check=False, capture_output=True, text=True, timeout=30
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _default_benchmarks_dir() -> Path:
    """benchmarks/ of the repository the imported spiralpos lives in (src/spiralpos), else
    this script's own directory."""
    import spiralpos

    root = Path(spiralpos.__file__).resolve().parents[2]
    cand = root / "benchmarks"
    return cand if (cand / "locate.py").exists() else Path(__file__).resolve().parent


def _json_line(obj) -> str:
    return json.dumps(obj, sort_keys=True, allow_nan=True)


def write_record(path: Path, record: dict) -> None:
    """The record as JSON, one fix (and one pose's inputs) per line."""
    lines = ["{"]
    head = [k for k in ("format", "meta", "settings", "cameras") if k in record]
    for k in head:
        lines.append(f"{json.dumps(k)}: {json.dumps(record[k], sort_keys=True, indent=1, allow_nan=True)},")
    inp = record["inputs"]
    lines.append(f'"inputs": {{"calibration_frames_sha256": {json.dumps(inp["calibration_frames_sha256"])}, "poses": [')
    lines.append(",\n".join(_json_line(p) for p in inp["poses"]))
    lines.append("]},")
    lines.append('"fixes": [')
    lines.append(",\n".join(_json_line(f) for f in record["fixes"]))
    lines.append("]}")
    tmp = path.with_suffix(path.suffix + f".{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)


def record(args) -> int:
    import cv2
    import numpy as np

    cv2.setNumThreads(1)
    import spiralpos
    from spiralpos import pattern_preset
    from spiralpos.locator import CameraInfo
    from spiralpos.twin import Twin

    t_start = time.perf_counter()
    if args.poses < 1:
        print("fix_regression: --poses must be at least 1", file=sys.stderr)
        return 2
    bench_dir = (args.benchmarks or _default_benchmarks_dir()).resolve()
    lb = _load_locate_benchmark(str(bench_dir))
    pkg = Path(spiralpos.__file__).resolve()
    repo = pkg.parents[2]
    _, cal_from = _calibrate_camera()
    print(
        f"fix_regression record: spiralpos {pkg}\n  benchmarks/locate.py from {bench_dir}\n"
        f"  calibrate_camera from {cal_from}",
        file=sys.stderr,
    )
    if bench_dir.parent != repo:
        print(f"  warning: {bench_dir} is not the benchmarks/ of the repository of spiralpos ({repo})", file=sys.stderr)

    pattern = pattern_preset("default")
    twin = Twin(pattern)
    nominal = twin.camera.nominal_scale_mm_per_px
    settings = lb.render_settings(twin, args.seed)
    try:
        cache = lb.FrameCache(args.cache, settings)
        for i in range(args.poses):
            if i in cache.rows:
                pose, moved, _ = lb.pose_pair(i, args.seed, pattern, nominal)
                cache.check(i, pose, moved)
    except lb.CacheMismatch as exc:
        print(f"fix_regression: {exc}", file=sys.stderr)
        return 2
    n_cached = sum(cache.has(i) for i in range(args.poses))
    print(
        f"  cache {args.cache}: {n_cached} of {args.poses} poses stored, {args.poses - n_cached} to render",
        file=sys.stderr,
        flush=True,
    )

    # the calibration frames, as benchmarks/locate.py makes them
    t0 = time.perf_counter()
    cal_frames, cal_poses = lb.calibration_frames(
        twin, np.random.default_rng(args.seed + 1), CALIBRATION_FRAMES, nominal
    )
    cal_sha = _sha256(np.stack([np.asarray(f) for f in cal_frames]))
    cfg = {"seed": args.seed, "cache": str(args.cache), "benchmarks": str(bench_dir)}
    runner = WorkerPool(_init_worker, (cfg,), _work, args.workers)
    try:
        cams = {"uncal": CameraInfo(scale_mm_per_px=nominal)}
        tasks = [
            ("calibrate", "polish", cal_frames, cal_poses, False, True),
            ("calibrate", "cal", cal_frames, cal_poses, False, False),
            ("calibrate", "rs", cal_frames, cal_poses, True, False),
        ]
        for r in runner.map(tasks, "calibrate"):
            cams[r["name"]] = r["camera"]
        del cal_frames
        t_cal = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = runner.map([("pose", i, cams) for i in range(args.poses)], "locate")
        t_loc = time.perf_counter() - t0
    finally:
        runner.close()
    out.sort(key=lambda r: r["i"])
    order = {c: j for j, c in enumerate(CONFIGS)}
    fixes = sorted((f for r in out for f in r["fixes"]), key=lambda f: (f["i"], order[f["config"]]))
    counts = {c: {"fixes": 0, "ok": 0} for c in CONFIGS}
    for f in fixes:
        counts[f["config"]]["fixes"] += 1
        counts[f["config"]]["ok"] += f["status"] == "ok"
    total = time.perf_counter() - t_start
    rec = {
        "format": FORMAT,
        "meta": {  # not compared
            "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "spiralpos": str(pkg),
            "repo": str(repo),
            "git_head": _git(repo, "rev-parse", "HEAD"),
            "git_dirty_src": bool(_git(repo, "status", "--porcelain", "--", "src")),
            "benchmarks": str(bench_dir),
            "calibrate_camera_from": cal_from,
            "python": sys.executable,
            "workers": runner.workers,
            "rendered": sum(r["rendered"] for r in out),
            "seconds": {"calibration": round(t_cal, 1), "locate": round(t_loc, 1), "total": round(total, 1)},
            "counts": counts,
        },
        "settings": {
            "seed": args.seed,
            "poses": args.poses,
            "calibration_frames": CALIBRATION_FRAMES,
            "configurations": list(CONFIGS),
            "render": settings,
        },
        "cameras": {c: cams[c].to_dict() for c in CAMERAS},
        "inputs": {"calibration_frames_sha256": cal_sha, "poses": [r["inputs"] for r in out]},
        "fixes": fixes,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_record(args.out, rec)
    print(f"fix_regression record: {len(fixes)} fixes of {args.poses} poses written to {args.out}", file=sys.stderr)
    for c in CONFIGS:
        print(f"  {c:13s} {counts[c]['fixes']:5d} fixes, {counts[c]['ok']:5d} ok", file=sys.stderr)
    print(
        f"  calibration {t_cal:.0f} s, locate {t_loc:.0f} s ({rec['meta']['rendered']} poses rendered), "
        f"total {total:.0f} s with {runner.workers} worker(s)",
        file=sys.stderr,
    )
    return 0


# -- compare --------------------------------------------------------------------------------
def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _same_value(field: str, a, b) -> tuple[bool, float | None]:
    """(within tolerance, |a - b| or None for non-numbers) of one field's two values."""
    if _num(a) and _num(b):
        fa, fb = float(a), float(b)
        if math.isnan(fa) or math.isnan(fb):
            return math.isnan(fa) and math.isnan(fb), (0.0 if math.isnan(fa) and math.isnan(fb) else math.inf)
        if fa == fb:
            return True, 0.0
        d = abs(fa - fb)
        if math.isinf(d):
            return False, math.inf
        if field in POSITION_FIELDS:
            return d <= POSITION_TOL_MM, d
        return d <= REL_TOL * max(abs(fa), abs(fb)), d
    return (type(a) is type(b) and a == b), None


def _shown(field: str, a, b, d: float) -> tuple[float, str]:
    """The difference in the field's display unit."""
    scale, unit = UNITS.get(field, (1.0, ""))
    if scale is None:  # ppm of the value
        ref = max(abs(float(a)), abs(float(b)))
        return (1e6 * d / ref if ref > 0 else (0.0 if d == 0 else math.inf)), unit
    return scale * d, unit


def _fmt(v: float) -> str:
    return "0" if v == 0 else f"{v:.3g}"


def load_record(path) -> dict:
    rec = json.loads(Path(path).read_text())
    if not isinstance(rec, dict) or rec.get("format") != FORMAT or "fixes" not in rec:
        raise ValueError(f"{path} is not a fix-regression record (format {FORMAT!r})")
    return rec


def _compare_flat(a: dict, b: dict, skip=("config", "i")) -> list[tuple[str, bool, float | None]]:
    """(field, within tolerance, |difference|) of every field in either dict: the
    difference None for texts, flags and a field in one dict only (always a difference)."""
    out = []
    for k in sorted(set(a) | set(b), key=str):
        if k in skip:
            continue
        if k not in a or k not in b:
            out.append((k, False, None))
        else:
            out.append((k, *_same_value(k, a[k], b[k])))
    return out


def _canonical_camera(d: dict) -> dict:
    """A camera.json dict in the newest format the running spiralpos writes (format 1, flat,
    and format 2, nested, hold the same numbers), so that records of either compare; the
    dict as it is where the running spiralpos can not read it."""
    try:
        from spiralpos.locator import CameraInfo

        return CameraInfo.from_dict(d).to_dict()
    except Exception:
        return d


def _camera_report(ca: dict, cb: dict, out, max_listed: int) -> int:
    """Report the camera.json dicts' differences; the number of cameras that differ."""
    failures = 0
    ca = {k: _canonical_camera(v) for k, v in ca.items()}
    cb = {k: _canonical_camera(v) for k, v in cb.items()}
    for cam in sorted(set(ca) | set(cb)):
        if cam not in ca or cam not in cb:
            failures += 1
            out(f"camera.json {cam}: only in {'A' if cam in ca else 'B'}")
            continue
        xa, xb = flatten(ca[cam]), flatten(cb[cam])
        res = _compare_flat(xa, xb, skip=())
        bad = [(k, d) for k, ok, d in res if not ok]
        if not bad:
            out(f"camera.json {cam}: identical ({len(res)} entries)")
            continue
        failures += 1

        def what(k, d):
            if k not in xa or k not in xb:
                return f"{k} only in {'A' if k in xa else 'B'}"
            return f"{k} {xa[k]!r} -> {xb[k]!r}" + ("" if d is None else f" (|diff| {_fmt(d)})")

        out(
            f"camera.json {cam}: {len(bad)} of {len(res)} entries differ: "
            + "; ".join(what(k, d) for k, d in bad[:max_listed])
        )
    return failures


def compare_records(a: dict, b: dict, out=print, max_listed: int = 20) -> bool:
    """Compare two records (dicts as :func:`load_record` reads them); print the report
    through ``out``.  True when they agree within the tolerances."""
    failures = 0
    sa, sb = a.get("settings", {}), b.get("settings", {})
    for k in sorted(set(sa) | set(sb)):
        if sa.get(k) != sb.get(k):
            failures += 1
            out(f"settings differ: {k}: A {str(sa.get(k))[:80]} vs B {str(sb.get(k))[:80]}")

    # the inputs: a frame that differs makes the differences of its fixes the twin's
    ia, ib = a.get("inputs", {}), b.get("inputs", {})
    if ia.get("calibration_frames_sha256") != ib.get("calibration_frames_sha256"):
        failures += 1
        out("inputs differ: the calibration frames' SHA-256 (the twin rendered other frames)")
    pa = {p["i"]: p for p in ia.get("poses", [])}
    pb = {p["i"]: p for p in ib.get("poses", [])}
    bad_in = sorted(i for i in set(pa) & set(pb) if pa[i] != pb[i])
    if bad_in:
        failures += 1
        out(f"inputs differ for {len(bad_in)} poses (truth or frames' SHA-256): {bad_in[:max_listed]}")
    elif pa or pb:
        out(f"inputs: {len(set(pa) & set(pb))} poses' truth and frames identical")

    failures += _camera_report(a.get("cameras", {}), b.get("cameras", {}), out, max_listed)

    # the fixes, matched by (configuration, pose)
    fa = {(f["config"], f["i"]): f for f in a["fixes"]}
    fb = {(f["config"], f["i"]): f for f in b["fixes"]}
    order = {c: j for j, c in enumerate(CONFIGS)}
    configs = sorted({k[0] for k in fa} | {k[0] for k in fb}, key=lambda c: (order.get(c, len(order)), c))
    status_changes, only = [], []
    for cfg in configs:
        keys = sorted({k for k in fa if k[0] == cfg} | {k for k in fb if k[0] == cfg}, key=lambda k: k[1])
        n, n_bad = 0, 0
        worst: dict = {}  # field: (shown difference, unit, pose)
        changed: dict = {}  # field: poses where a text, flag or presence changed
        texts: set = set()  # the texts and flags (and fields in one fix only)
        beyond: dict = {}  # field: number of fixes beyond the tolerance
        for key in keys:
            if key not in fa or key not in fb:
                only.append((key, "A" if key in fa else "B"))
                continue
            n += 1
            x, y = fa[key], fb[key]
            if x.get("status") != y.get("status") or x.get("reason") != y.get("reason"):
                status_changes.append((key, x.get("status"), x.get("reason"), y.get("status"), y.get("reason")))
            bad = False
            for k, ok, d in _compare_flat(x, y):
                if d is None:
                    texts.add(k)
                    if not ok:
                        changed.setdefault(k, []).append(key[1])
                else:
                    sh, unit = _shown(k, x[k], y[k], d)
                    if k not in worst or sh > worst[k][0]:
                        worst[k] = (sh, unit, key[1])
                if not ok:
                    bad = True
                    beyond[k] = beyond.get(k, 0) + 1
            n_bad += bad
        ok_a = sum(fa[k].get("status") == "ok" for k in keys if k in fa)
        ok_b = sum(fb[k].get("status") == "ok" for k in keys if k in fb)
        out(
            f"{cfg}: {n} fixes compared (ok: A {ok_a}, B {ok_b}); "
            + (f"{n_bad} differ beyond the tolerances" if n_bad else "all identical within the tolerances")
        )
        main = [k for k in UNITS if k in worst]
        if main:
            out("    max |diff|: " + ", ".join(f"{k} {_fmt(worst[k][0])} {worst[k][1]}" for k in main))
        moved = sorted(k for k in worst if k not in main and worst[k][0] != 0)
        for k in moved:
            sh, unit, i = worst[k]
            out(
                f"    {k}: max |diff| {_fmt(sh)}{(' ' + unit) if unit else ''} (pose {i})"
                + (f", beyond the tolerance in {beyond[k]} fixes" if k in beyond else "")
            )
        for k in sorted(changed):
            out(f"    {k}: changed in {len(changed[k])} fixes (poses {changed[k][:max_listed]})")
        same = [k for k in worst if k not in main and worst[k][0] == 0]
        out(
            f"    the other {len(same)} numeric fields: identical; "
            + (
                f"{len(texts) - len(changed)} of {len(texts)} texts and flags identical"
                if changed
                else f"the {len(texts)} texts and flags identical"
            )
        )
        failures += n_bad
    if status_changes:
        out(f"status/reason changes: {len(status_changes)}")
        for (cfg, i), s1, r1, s2, r2 in status_changes[:max_listed]:
            out(f"    {cfg} pose {i}: {s1} {r1!r} -> {s2} {r2!r}")
    else:
        out("status/reason changes: none")
    if only:
        failures += len(only)
        out(
            f"fixes in one record only: {len(only)}: "
            + ", ".join(f"{c} pose {i} (only {w})" for (c, i), w in only[:max_listed])
        )
    n_cmp = sum(1 for k in fa if k in fb)
    out(
        f"compare: {'PASS' if not failures else 'FAIL'}: {n_cmp} fixes compared, {failures} difference(s) beyond "
        f"the tolerances (positions 1e-6 nm, other fields 1e-12 relative, texts and flags exact)"
    )
    return failures == 0


def compare(path_a, path_b, out=print) -> int:
    """Exit status of ``compare A B``: 0 the same within the tolerances, 1 not."""
    a, b = load_record(path_a), load_record(path_b)
    out(f"A: {path_a} ({a.get('meta', {}).get('spiralpos', '?')}, {a.get('meta', {}).get('git_head', '?')[:10]})")
    out(f"B: {path_b} ({b.get('meta', {}).get('spiralpos', '?')}, {b.get('meta', {}).get('git_head', '?')[:10]})")
    return 0 if compare_records(a, b, out=out) else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="locate every pose in every configuration; write the record")
    r.add_argument("--poses", type=int, default=240, help="poses 0..N-1 (8 fixed, then random; default 240)")
    r.add_argument(
        "--cache",
        type=Path,
        required=True,
        metavar="DIR",
        help="frame cache directory (benchmarks/locate.py's format; outside the repository)",
    )
    r.add_argument("--out", type=Path, required=True, metavar="FILE.json")
    r.add_argument("--seed", type=int, default=SEED)
    r.add_argument("--workers", type=int, default=2, help="spawned single-thread processes (default 2)")
    r.add_argument(
        "--benchmarks",
        type=Path,
        default=None,
        metavar="DIR",
        help="where benchmarks/locate.py is (default: benchmarks/ of the repository the imported spiralpos is in)",
    )
    c = sub.add_parser("compare", help="compare two records; exit 1 on any difference beyond the tolerances")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "record":
        return record(args)
    try:
        return compare(args.a, args.b)
    except (OSError, ValueError) as exc:
        print(f"fix_regression compare: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
