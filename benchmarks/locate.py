"""Benchmark of the absolute locator on twin frames of the paper's rig.

Writes the ``locate`` section of docs/performance.md (``locate-polish`` with ``--polish``,
``locate-rolling-shutter`` with ``--rolling-shutter``):
every target of issue 4 with its measured figure, and one line per pose to a CSV.  Run from
the repository root:

    .venv/bin/python benchmarks/locate.py --quick --no-write        # ~30 poses, a few minutes
    .venv/bin/python benchmarks/locate.py --poses 10000 --cache DIR --render-only   # frames once
    .venv/bin/python benchmarks/locate.py --poses 10000 --cache DIR --workers 2     # locate only
    .venv/bin/python benchmarks/locate.py --poses 10000 --cache DIR --workers 2 --crlb 60 --polish

Poses: 8 fixed ones first (the marker, corners, edges), then ``--poses`` random ones over
the whole screen.  Pose i, its 10 um move for the tracking frame and the noise of both of
its frames all come from ``np.random.default_rng([seed, i])``, so any subset of the poses,
in any order, in any number of processes, gives the same frames.  With ``--cache DIR`` the
two frames of each pose are rendered once and stored losslessly (``.npy``, uint8), with a
manifest of the twin's settings and each pose's truth; a later run reads them back (after
checking the settings and every pose it uses) instead of rendering, so a run is then
locate-only.

Single thread per process (BLAS and OpenCV), speed as ratios to one cv2.GaussianBlur 5x5
of the same frame in the same process, both in CPU time (the machine is shared; wall time
would charge other processes' load to the longer call).  With ``--workers N`` the poses are
shared among N such processes, each timing its own blur.  The lattice offsets of the camera
are calibrated first on separate frames at known poses (camera.py: calibrate_camera), as a
real rig would be; with ``--polish`` the screen response too, and every fix is polished;
with ``--rolling-shutter`` camera.json says the camera has one (the frames are still: what
modelling the readout costs a still view).
"""

from __future__ import annotations

import os

from spiralpos.locator.models.camera import Readout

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
import csv  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _pool import WorkerPool  # noqa: E402
from _report import blur_ms as _blur_ms, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
N_SPECIAL = 8  # fixed poses first: marker, near the marker, 4 corners, 2 edges
MOVE_MM = 0.01  # sigma of the move between the cold and the tracking frame, mm per axis
MOVE_RAD = 1e-4  # sigma of the turn between them, rad
POSE_MODEL = (
    "1: pose i from numpy default_rng([seed, i]); i < 8 fixed (marker, corners, edges), else x, y "
    "uniform on the screen, theta uniform in [-pi, pi), scale nominal * U(0.9, 1.1); then the move "
    "N(0, 0.01 mm) in x, y and N(0, 1e-4 rad); then the noise of the cold frame, then of the tracking "
    "frame"
)
CACHE_FORMAT = "spiralpos locate-benchmark frames 1"
RESULTS_MAX_BYTES = 2_000_000  # larger per-pose results go to the cache directory, not the repo
POSE_COLUMNS = ("i", "x_mm", "y_mm", "theta_rad", "scale_mm_per_px", "x2_mm", "y2_mm", "theta2_rad", "scale2_mm_per_px")


def _view_on_screen(pattern, pose, shape_hw) -> bool:
    from spiralpos.locator.view import borders_in_view

    return not any(borders_in_view(pattern, pose, shape_hw))


def _random_pose(rng, pattern, nominal):
    from spiralpos.pose import Pose

    return Pose(
        float(rng.uniform(0, pattern.screen.width_mm)),
        float(rng.uniform(0, pattern.screen.height_mm)),
        float(rng.uniform(-math.pi, math.pi)),
        nominal * float(rng.uniform(0.9, 1.1)),
    )


def _special_poses(pattern, nominal):
    from spiralpos.pose import Pose

    cx, cy = pattern.design.centre_mm
    w, h = pattern.screen.width_mm, pattern.screen.height_mm
    return [
        Pose(cx, cy, 0.0, nominal),
        Pose(cx + 0.4, cy - 0.3, 2.0, nominal),
        Pose(4.0, 3.5, 0.3, nominal),
        Pose(w - 4.0, 3.5, -1.2, nominal),
        Pose(4.0, h - 3.5, 2.5, nominal),
        Pose(w - 4.0, h - 3.5, -2.8, nominal),
        Pose(1.0, cy, 0.7, nominal),
        Pose(cx, 0.8, -0.4, nominal),
    ]


def pose_pair(i: int, seed: int, pattern, nominal: float):
    """The true poses of pose ``i``'s cold and tracking frames, and its generator.

    Parameters
    ----------
    i : int
        Pose index; 0-7 are the fixed poses, the rest random.
    seed : int
        Benchmark seed.
    pattern : Pattern
    nominal : float
        Nominal camera scale, mm/px.

    Returns
    -------
    pose, moved : Pose
        Cold frame's pose; tracking frame's pose (a ~10 um, ~0.1 mrad move away).
    rng : numpy.random.Generator
        ``default_rng([seed, i])`` after drawing the poses: the noise of the cold frame,
        then of the tracking frame, comes from it.
    """
    from spiralpos.pose import Pose

    rng = np.random.default_rng([seed, i])
    pose = _special_poses(pattern, nominal)[i] if i < N_SPECIAL else _random_pose(rng, pattern, nominal)
    step = rng.normal(0, MOVE_MM, 2)
    moved = Pose(
        pose.x_mm + float(step[0]),
        pose.y_mm + float(step[1]),
        pose.theta_rad + float(rng.normal(0, MOVE_RAD)),
        pose.scale_mm_per_px,
    )
    return pose, moved, rng


def _pose_tuple(p) -> tuple:
    return (float(p.x_mm), float(p.y_mm), float(p.theta_rad), float(p.scale_mm_per_px))


def render_settings(twin, seed: int) -> dict:
    """Everything that decides the frames (JSON-normalised): seed, pose model, twin."""
    return json.loads(json.dumps({"seed": seed, "pose_model": POSE_MODEL, "twin": twin.params()}, sort_keys=True))


def _diff(a, b, path="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k, "<missing>"), b.get(k, "<missing>"), f"{path}.{k}" if path else str(k))
        return out
    return [] if a == b else [f"{path}: cache {str(a)[:60]} vs now {str(b)[:60]}"]


class CacheMismatch(Exception):
    """The frame cache was made with other settings or poses than this run's."""


class FrameCache:
    """Rendered frames on disk: ``frames/NNN/NNNNN.npy`` (uint8, (2, H, W) or (2, H, W, 3):
    cold frame, tracking frame), ``manifest.json`` (format, render settings) and
    ``poses.csv`` (each stored pose's truth, cold then tracking, exact float reprs).

    Several processes may fill it at once: a frame file appears by an atomic rename before
    its ``poses.csv`` line, lines are appended under a lock, and a pose stored twice is the
    same (it is deterministic), so a reader keeps the last line of each index.

    Parameters
    ----------
    root : path
        Cache directory (created).
    settings : dict
        :func:`render_settings` of this run; a cache made with others is refused.
    """

    def __init__(self, root, settings: dict):
        self.root = Path(root)
        self.csv = self.root / "poses.csv"
        man = self.root / "manifest.json"
        if man.exists():
            old = json.loads(man.read_text())
            if old.get("format") != CACHE_FORMAT:
                raise CacheMismatch(
                    f"{self.root} is not a frame cache of this benchmark "
                    f"(format {old.get('format')!r}); use another --cache directory"
                )
            diffs = _diff(old.get("settings"), settings)
            if diffs:
                raise CacheMismatch(
                    f"{self.root} holds frames rendered with other settings ("
                    + "; ".join(diffs[:4])
                    + (f"; {len(diffs) - 4} more" if len(diffs) > 4 else "")
                    + "); use another --cache directory or delete this one"
                )
        else:
            self.root.mkdir(parents=True, exist_ok=True)
            tmp = man.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(
                json.dumps(
                    {
                        "format": CACHE_FORMAT,
                        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                        "frames": "frames/NNN/NNNNN.npy for pose NNNNN: uint8 array (2, H, W[, 3]): cold frame, "
                        "tracking frame; truth in poses.csv (exact float reprs)",
                        "settings": settings,
                    },
                    indent=1,
                    sort_keys=True,
                )
            )
            os.replace(tmp, man)
        self.rows = self._read_rows()

    def _read_rows(self) -> dict:
        rows = {}
        if not self.csv.exists():
            return rows
        with open(self.csv) as fh:
            for line in fh:
                parts = line.strip().split(",")
                if len(parts) != len(POSE_COLUMNS) or parts[0] == "i":
                    continue  # the header, or a line cut short by a stop mid-write
                try:
                    vals = [float(v) for v in parts[1:]]
                    rows[int(parts[0])] = (tuple(vals[:4]), tuple(vals[4:]))
                except ValueError:
                    continue
        return rows

    def path(self, i: int) -> Path:
        return self.root / "frames" / f"{i // 1000:03d}" / f"{i:05d}.npy"

    def has(self, i: int) -> bool:
        return i in self.rows and self.path(i).exists()

    def check(self, i: int, pose, moved) -> None:
        """Raise :class:`CacheMismatch` unless the stored truth of pose ``i`` is ``pose, moved``."""
        want = (_pose_tuple(pose), _pose_tuple(moved))
        if self.rows.get(i, want) != want:
            raise CacheMismatch(
                f"pose {i} in {self.csv} is {self.rows[i]} but this run's seed and pose model give "
                f"{want}; use another --cache directory"
            )

    def load(self, i: int) -> np.ndarray:
        return np.load(self.path(i))

    def store(self, i: int, pose, moved, frames: np.ndarray) -> None:
        import fcntl

        p = self.path(i)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        with open(tmp, "wb") as fh:
            np.save(fh, np.ascontiguousarray(frames))
        os.replace(tmp, p)
        vals = _pose_tuple(pose) + _pose_tuple(moved)
        line = ",".join([str(i)] + [repr(v) for v in vals]) + "\n"
        with open(self.csv, "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            if fh.tell() == 0:
                fh.write(",".join(POSE_COLUMNS) + "\n")
            fh.write(line)
            fh.flush()
            fcntl.flock(fh, fcntl.LOCK_UN)
        self.rows[i] = (vals[:4], vals[4:])


def calibrated_default_twin(seed: int, n_frames: int):
    """The default twin and its camera.json calibrated on ``n_frames`` still frames at known
    poses (seeded by ``seed``), as every benchmark of the locator starts: (twin, camera)."""
    from spiralpos import pattern_preset
    from spiralpos.calibration import calibrate_camera
    from spiralpos.locator import CameraInfo
    from spiralpos.twin import Twin

    twin = Twin(pattern_preset("default"))
    nominal = twin.camera.nominal_scale_mm_per_px
    frames, poses = calibration_frames(twin, np.random.default_rng(seed), n_frames, nominal)
    return twin, calibrate_camera(frames, poses, twin.pattern, CameraInfo(scale_mm_per_px=nominal))


def calibration_frames(twin, rng, n: int, nominal: float):
    """``n`` twin frames at random poses inside the screen (scale +-5 %) and the poses."""
    from spiralpos.pose import Pose

    frames, poses = [], []
    for _ in range(n):
        p = Pose(
            rng.uniform(12, 76), rng.uniform(10, 40), rng.uniform(-math.pi, math.pi), nominal * rng.uniform(0.95, 1.05)
        )
        frames.append(twin.render(p, rng).image)
        poses.append(p)
    return frames, poses


def _clock():
    # CPU time of this process: everything runs single-threaded, and on a shared machine
    # wall time charges other processes' load to whichever call is preempted
    return time.process_time()


# The CRLB of what the locator estimates: the pose with the scale (+-10 %, measured from
# the lattice in the same frame) and the exposure and dark offset (never told); the bound
# of an estimator that knew those is lower wherever they correlate with x or y (views with
# the screen's edge or the marker off-centre), the same elsewhere.  Its first three are the
# pose block (x, y, theta): the known-scale bound comes from the same Fisher matrix.
CRLB_PARAMETERS = ("x_mm", "y_mm", "theta_rad", "scale_mm_per_px", "brightness", "offset_dn")


# -- work done in each process (the main one with --workers 1) ------------------------------
_W: dict = {}


def _init_worker(cfg: dict) -> None:
    import cv2

    cv2.setNumThreads(1)
    from spiralpos import pattern_preset
    from spiralpos.twin import Twin

    pattern = pattern_preset("default")
    twin = Twin(pattern)
    _W.clear()
    _W.update(
        cfg=cfg,
        pattern=pattern,
        twin=twin,
        nominal=twin.camera.nominal_scale_mm_per_px,
        cache=FrameCache(cfg["cache"], cfg["settings"]) if cfg["cache"] else None,
    )


def _frames(i: int):
    """Pose ``i``'s truth and its two frames, from the cache or rendered (and then stored)."""
    cfg, cache, twin = _W["cfg"], _W["cache"], _W["twin"]
    pose, moved, rng = pose_pair(i, cfg["seed"], _W["pattern"], _W["nominal"])
    if cache is not None and cache.has(i):
        cache.check(i, pose, moved)
        return pose, moved, cache.load(i), False
    frames = np.stack([twin.render(pose, rng).image, twin.render(moved, rng).image])
    if cache is not None:
        cache.store(i, pose, moved, frames)
    return pose, moved, frames, True


def _fix_dict(f) -> dict:
    return {
        "status": f.status,
        "reason": f.reason,
        "x": f.x_mm,
        "y": f.y_mm,
        "theta": f.theta_rad,
        "scale": f.scale_mm_per_px,
        "sx": f.sigma_x_mm,
        "sy": f.sigma_y_mm,
        "sth": f.sigma_theta_rad,
        "src": f.source,
        "polish": f.diagnostics.polish,
        "keystone": tuple(f.diagnostics.lattice_keystone_ppm),
        "non_square": tuple(f.diagnostics.lattice_non_square_ppm),
        "readout": tuple(f.diagnostics.readout_motion_px),
        "stages_ms": dict(f.diagnostics.timings_ms),
    }


def _work(task):
    kind, i = task
    if kind == "render":
        return {"kind": kind, "i": i, "rendered": _frames(i)[3]}
    if kind == "crlb":
        from spiralpos.pose import Pose
        from spiralpos.twin import crlb

        b = crlb(_W["twin"], Pose(*i[1]), parameters=CRLB_PARAMETERS)
        out = {
            "kind": kind,
            "i": i[0],
            "ok": bool(b.success),
            "sx": b.sigma["x_mm"] if b.success else math.nan,
            "sy": b.sigma["y_mm"] if b.success else math.nan,
            "sx_known": math.nan,
            "sy_known": math.nan,
        }
        if b.success:
            # the bound of an estimator told the scale and the exposure: the pose block alone
            known = np.linalg.inv(b.fisher[:3, :3])
            out["sx_known"], out["sy_known"] = (float(math.sqrt(known[j, j])) for j in (0, 1))
        return out
    from spiralpos.locator import CameraInfo, locate

    camera = _W["cfg"]["camera"]
    pattern = _W["pattern"]
    pose, moved, frames, rendered = _frames(i)
    if not _W.get("warm"):
        # the first call in a process loads the compiled kernels (numba's disk cache) and
        # fills lazy tables: a start-up cost of the process, not of a fix
        locate(frames[0], pattern, camera)
        _W["warm"] = True
    if kind == "floor":
        return {"kind": kind, "i": i, **_floor_blurs(frames[1], locate(frames[1], pattern, camera), pattern)}
    if kind == "compare":
        out = {"kind": kind, "i": i, "rendered": rendered, "methods": {}}
        for m in METHODS:
            cam = camera
            if m == "spiral-only":
                # its best case: the scale known to 0.1 % (it has no lattice to measure it)
                cam = CameraInfo(scale_mm_per_px=pose.scale_mm_per_px, scale_tolerance=0.002)
            t = _clock()
            f = locate(frames[0], pattern, cam, method=m)
            ms = 1e3 * (_clock() - t)
            err = math.hypot(f.x_mm - pose.x_mm, f.y_mm - pose.y_mm) if f.ok else math.nan
            out["methods"][m] = (bool(f.ok), err, ms)
        out["blur_ms"] = _blur_ms(frames[0])
        return out
    blur = _blur_ms(frames[0])
    t = _clock()
    fix = locate(frames[0], pattern, camera)
    cold = 1e3 * (_clock() - t)
    row = {
        "kind": kind,
        "i": i,
        "rendered": rendered,
        "pose": _pose_tuple(pose),
        "moved": _pose_tuple(moved),
        "on_screen": _view_on_screen(pattern, pose, frames.shape[1:3]),
        "cold": _fix_dict(fix),
        "blur_ms": blur,
        "cold_ms": cold,
        "track_ms": math.nan,
        "track": None,
    }
    if fix.ok:
        t = _clock()
        tr = locate(frames[1], pattern, camera, prior=fix)
        row["track_ms"] = 1e3 * (_clock() - t)
        row["track"] = _fix_dict(tr)
    return row


METHODS = ("production", "paper1", "paper2", "paper3", "spiral-only")


def _per_call_ms(fn, batches: int = 3, per_batch: int = 5) -> float:
    """CPU time of one call, ms: as the blur is timed (_report.blur_ms), the median over
    batches of the mean of a batch's calls."""
    out = []
    for _ in range(batches):
        t = _clock()
        for _ in range(per_batch):
            fn()
        out.append(1e3 * (_clock() - t) / per_batch)
    return float(np.median(out))


def _floor_blurs(frame, fix, pattern) -> dict:
    """The passes over the frame that a lattice fix of this precision can not skip, timed
    alone in this process, in blurs of the same frame.

    Every pixel is read for the lit mask (the decimation), weighted and demeaned once
    (W (I - c)) and correlated with the six harmonics (three of each lattice axis) and
    their first and second moments, the Newton step's and the keystone's (36 real
    columns); with the harmonics' phases alone, 12.  The lit weight comes from the front
    end, untimed.  ``fix``: a fix of the frame (its scale and rotation set the harmonics).
    """
    from spiralpos.locator.frontend import edge_points, front_end_decimation, line_width_px, select_plane
    from spiralpos.locator.kernels import spiral as kernels
    from spiralpos.locator.lattice.core import HARMONICS, harmonic_sums, joint_k, refinement_window, weighted_frame

    if not fix.ok:
        return {"ok": False}
    plane = np.ascontiguousarray(select_plane(frame, "mono"))
    h, w = plane.shape
    pitch = pattern.screen.pitch_mm
    period = pitch / fix.scale_mm_per_px
    lw = line_width_px(pattern, period)
    d = front_end_decimation(period, lw)
    edges = edge_points(plane, decimation=d, period_px=period, line_width_px=lw, max_points=500)
    if edges.lit_weight is None:
        return {"ok": False}
    hu, hv = refinement_window(w).astype(np.float64), refinement_window(h).astype(np.float64)
    buf = np.empty((h, w), np.float32)
    img, _, _ = weighted_frame(plane, hu, hv, weight_small=(edges.lit_weight, edges.decimation), out=buf)
    ka, kb, _, _ = joint_k(2 * math.pi * fix.scale_mm_per_px / pitch, -fix.theta_rad)
    kvec = np.array([m * k for k in (ka, kb) for m in HARMONICS])
    cols12 = np.ascontiguousarray(np.ones((w, 2 * len(kvec)), np.float32))
    blur = _blur_ms(frame)
    ms = {
        "decimation": _per_call_ms(lambda: kernels.block_mean(plane, d)),
        "weighted": _per_call_ms(lambda: weighted_frame(plane, hu, hv, weight_small=(edges.lit_weight, d), out=buf)),
        "sums36": _per_call_ms(lambda: harmonic_sums(img, kvec, hu, hv)),
        "product12": _per_call_ms(lambda: img @ cols12),
    }
    return {"ok": True, "blur_ms": blur, **{k: v / blur for k, v in ms.items()}}


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="30 poses, 4 CRLB poses, 10 comparison poses")
    ap.add_argument("--poses", type=int, default=400, help="random poses after the 8 fixed ones (default 400)")
    ap.add_argument("--crlb", type=int, default=10, help="poses with a Cramer-Rao bound (1-2 s each)")
    ap.add_argument("--compare", type=int, default=40, help="poses for the paper methods and spiral-only")
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument(
        "--cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="store rendered frames in DIR and read them back on later runs",
    )
    ap.add_argument("--render-only", action="store_true", help="fill the --cache with every pose's frames and exit")
    ap.add_argument(
        "--cached-only",
        action="store_true",
        help="render nothing: cut the run to the poses 0..n-1 already in the --cache (a partial cache)",
    )
    ap.add_argument("--workers", type=int, default=1, help="processes (spawned, single-thread each; default 1)")
    ap.add_argument(
        "--results",
        type=Path,
        default=None,
        metavar="CSV",
        help="per-pose results file (default docs/data/locate-benchmark.csv when under 2 MB and "
        "writing the docs, else DIR/locate-results.csv of --cache)",
    )
    ap.add_argument(
        "--polish",
        action="store_true",
        help="calibrate the screen response too and polish every fix by the image model "
        "(report section locate-polish, per-pose CSV locate-benchmark-polish.csv)",
    )
    ap.add_argument(
        "--rolling-shutter",
        action="store_true",
        help="camera.json says the camera has a rolling shutter (report section locate-rolling-shutter, "
        "per-pose CSV locate-benchmark-rolling-shutter.csv)",
    )
    ap.add_argument("--no-write", action="store_true", help="print, do not write docs/performance.md")
    ap.add_argument("--figures", action="store_true", help="only draw docs/img/locator-*.png (stages on one frame)")
    args = ap.parse_args(argv)
    if args.figures:
        return figures()
    if args.quick:
        args.poses, args.crlb, args.compare = 30, 4, 10
    if (args.render_only or args.cached_only) and args.cache is None:
        ap.error("--render-only and --cached-only need --cache DIR")

    import cv2

    cv2.setNumThreads(1)
    from spiralpos import pattern_preset
    from spiralpos.calibration import calibrate_camera
    from spiralpos.geometry import wrap_angle_rad
    from spiralpos.locator import CameraInfo
    from spiralpos.twin import Twin

    pattern = pattern_preset("default")
    twin = Twin(pattern)
    nominal = twin.camera.nominal_scale_mm_per_px
    n_all = N_SPECIAL + args.poses
    settings = render_settings(twin, args.seed)

    # -- the frame cache: same settings, same poses, or refuse -----------------------------
    n_cached = 0
    if args.cache is not None:
        try:
            cache = FrameCache(args.cache, settings)
            for i in range(n_all):
                if i in cache.rows:
                    pose, moved, _ = pose_pair(i, args.seed, pattern, nominal)
                    cache.check(i, pose, moved)
        except CacheMismatch as exc:
            print(f"locate benchmark: {exc}", file=sys.stderr)
            return 2
        n_cached = sum(cache.has(i) for i in range(n_all))
        if args.cached_only and n_cached < n_all:
            prefix = next(i for i in range(n_all) if not cache.has(i))
            if prefix <= N_SPECIAL:
                print(
                    f"locate benchmark: --cached-only, but {args.cache} holds only poses 0..{prefix - 1}, "
                    f"not past the {N_SPECIAL} fixed ones",
                    file=sys.stderr,
                )
                return 2
            print(
                f"  --cached-only: {args.cache} holds poses 0..{prefix - 1}: --poses {args.poses} cut to "
                f"{prefix - N_SPECIAL}",
                file=sys.stderr,
            )
            args.poses = prefix - N_SPECIAL
            n_all = n_cached = prefix
        print(
            f"  cache {args.cache}: {n_cached} of {n_all} poses stored, {n_all - n_cached} to render",
            file=sys.stderr,
            flush=True,
        )
    cfg = {"seed": args.seed, "cache": str(args.cache) if args.cache else None, "settings": settings, "camera": None}

    if args.render_only:
        todo = [("render", i) for i in range(n_all) if not cache.has(i)]
        print(f"  render-only pid {os.getpid()}: {len(todo)} poses to render", file=sys.stderr, flush=True)
        runner = WorkerPool(_init_worker, (cfg,), _work, args.workers)
        t0 = time.perf_counter()
        runner.map(todo, "render")
        runner.close()
        print(
            f"  rendered {len(todo)} poses in {_hms(time.perf_counter() - t0)}; cache {args.cache} complete for "
            f"{n_all} poses",
            file=sys.stderr,
        )
        return 0

    # -- calibration of the lattice offsets on separate frames --------------------------
    t_cal = time.perf_counter()
    frames, poses = calibration_frames(twin, np.random.default_rng(args.seed + 1), 12, nominal)
    camera = calibrate_camera(
        frames,
        poses,
        pattern,
        CameraInfo(scale_mm_per_px=nominal, readout=Readout(rolling_shutter=args.rolling_shutter)),
        screen_response=args.polish,
    )
    del frames
    t_cal = time.perf_counter() - t_cal
    cfg["camera"] = camera

    # -- the main run (and the estimators side by side on the first random poses' frames) ----
    t_run = time.perf_counter()
    runner = WorkerPool(_init_worker, (cfg,), _work, args.workers)
    n_cmp = max(0, min(args.compare, n_all - N_SPECIAL))
    tasks = [("pose", i) for i in range(n_all)] + [("compare", i) for i in range(N_SPECIAL, N_SPECIAL + n_cmp)]
    tasks += [("floor", i) for i in range(N_SPECIAL, N_SPECIAL + n_cmp)]
    out = runner.map(tasks, "locate")
    rows = sorted((r for r in out if r["kind"] == "pose"), key=lambda r: r["i"])
    cmp_rows = sorted((r for r in out if r["kind"] == "compare"), key=lambda r: r["i"])
    floor_rows = [r for r in out if r["kind"] == "floor" and r["ok"]]
    n_rendered = sum(r["rendered"] for r in rows)
    t_run = time.perf_counter() - t_run

    # -- CRLB on a few ok poses -------------------------------------------------------------
    pick = [rw for rw in rows[N_SPECIAL:] if rw["cold"]["status"] == "ok" and rw["on_screen"]][: args.crlb]
    bounds = {b["i"]: b for b in runner.map([("crlb", (rw["i"], rw["pose"])) for rw in pick], "crlb")}
    runner.close()

    def errors(pose, f):
        ex = f["x"] - pose[0]
        ey = f["y"] - pose[1]
        eth = float(wrap_angle_rad(f["theta"] - pose[2]))
        es = f["scale"] / pose[3] - 1.0
        return ex, ey, eth, es

    def is_wrong(ee, f):
        return abs(ee[0]) > 1e-4 or abs(ee[1]) > 1e-4 or abs(ee[0]) > 5 * f["sx"] or abs(ee[1]) > 5 * f["sy"]

    ok = [(rw["pose"], rw["cold"], rw["i"], "cold") for rw in rows if rw["cold"]["status"] == "ok"]
    ok += [
        (rw["moved"], rw["track"], rw["i"], "tracking")
        for rw in rows
        if rw["track"] is not None and rw["track"]["status"] == "ok"
    ]
    e = np.array([errors(p, f) for p, f, _, _ in ok]).reshape(-1, 4)
    sig = np.array([(f["sx"], f["sy"]) for _, f, _, _ in ok]).reshape(-1, 2)
    wrong = [(o, ee) for o, ee in zip(ok, e) if is_wrong(ee, o[1])]
    good = np.array([not (abs(ee[0]) > 1e-4 or abs(ee[1]) > 1e-4) for ee in e], bool)
    eg, sg = e[good], sig[good]
    rms_xy_nm = 1e6 * np.sqrt(np.mean(eg[:, :2] ** 2, axis=0)) if len(eg) else np.full(2, np.nan)
    norm = eg[:, :2] / sg if len(eg) else np.zeros((0, 2))
    norm_rms = np.sqrt(np.mean(norm**2, axis=0)) if len(eg) else np.full(2, np.nan)
    rms_th = float(np.sqrt(np.mean(eg[:, 2] ** 2))) if len(eg) else math.nan
    rms_s = float(np.sqrt(np.mean(eg[:, 3] ** 2))) if len(eg) else math.nan
    on = [rw for rw in rows if rw["on_screen"]]
    nofix_on = [rw for rw in on if rw["cold"]["status"] != "ok"]
    nofix_all = [rw for rw in rows if rw["cold"]["status"] != "ok"]
    track_nofix = [rw for rw in rows if rw["track"] is not None and rw["track"]["status"] != "ok"]
    reasons = {}
    for f in [rw["cold"] for rw in nofix_all] + [rw["track"] for rw in track_nofix]:
        key = f["reason"].split("(")[0].strip()
        reasons[key] = reasons.get(key, 0) + 1
    cold_ratio = np.array([rw["cold_ms"] / rw["blur_ms"] for rw in rows if rw["cold"]["status"] == "ok"])
    track_ratio = np.array([rw["track_ms"] / rw["blur_ms"] for rw in rows if rw["track"] is not None])
    blur_med = float(np.median([rw["blur_ms"] for rw in rows]))

    crlb_rows = []
    for rw in pick:
        b = bounds.get(rw["i"])
        if b is not None and b["ok"]:
            ex, ey, _, _ = errors(rw["pose"], rw["cold"])
            crlb_rows.append(
                (b["sx"], b["sy"], rw["cold"]["sx"], rw["cold"]["sy"], ex, ey, b["sx_known"], b["sy_known"])
            )
    cr = np.array(crlb_rows) if crlb_rows else np.full((1, 8), np.nan)
    crlb_rms_nm = 1e6 * np.sqrt(np.mean(cr[:, :2] ** 2, axis=0))
    crlb_known_rms_nm = 1e6 * np.sqrt(np.mean(cr[:, 6:8] ** 2, axis=0))
    sig_over_crlb = np.median(cr[:, 2:4] / cr[:, :2], axis=0)
    # the same poses' own errors against their own bounds (the ratio above sets the RMS of
    # every fix, views across the screen's edge included, against on-screen bounds)
    err_over_crlb = np.sqrt(np.mean((cr[:, 4:6] / cr[:, :2]) ** 2, axis=0))

    # -- per-pose results -------------------------------------------------------------------
    results_text = _results_csv(rows, errors)
    results_path = args.results
    if results_path is None:
        if not args.no_write and len(results_text) < RESULTS_MAX_BYTES:
            results_path = ROOT / "docs" / "data" / f"locate-benchmark{_variant(args)}.csv"
        elif args.cache is not None:
            results_path = args.cache / "locate-results.csv"
    if results_path is not None:
        results_path.parent.mkdir(parents=True, exist_ok=True)
        results_path.write_text(results_text)
        print(f"  per-pose results: {results_path} ({len(results_text) / 1e6:.1f} MB)", file=sys.stderr)
    try:
        shown = results_path.resolve().relative_to(ROOT) if results_path is not None else None
    except ValueError:
        shown = results_path

    # -- report -----------------------------------------------------------------------------
    n_ok = sum(rw["cold"]["status"] == "ok" for rw in rows)

    def yes(c):
        return "met" if c else "**not met**"

    tgt = []
    rms_max = float(np.max(rms_xy_nm))
    tgt.append(
        ("RMS position error (x, y)", "<= 2 nm", f"{rms_xy_nm[0]:.2f}, {rms_xy_nm[1]:.2f} nm", yes(rms_max <= 2.0))
    )
    ratio = rms_xy_nm / crlb_rms_nm
    tgt.append(
        (
            "RMS error / CRLB (x, y)",
            "<= 1.5",
            f"{ratio[0]:.2f}, {ratio[1]:.2f} (CRLB RMS {crlb_rms_nm[0]:.2f}, "
            f"{crlb_rms_nm[1]:.2f} nm on {len(crlb_rows)} poses)",
            yes(np.all(ratio <= 1.5)),
        )
    )
    tgt.append(("RMS rotation error", "<= 2 urad", f"{1e6 * rms_th:.2f} urad", yes(rms_th <= 2e-6)))
    tgt.append(("RMS scale error", "<= 1e-6", f"{rms_s:.2e}", yes(rms_s <= 1e-6)))
    tgt.append(
        (
            "wrong fixes (ok, error > 5 sigma or > 100 nm)",
            "0",
            f"{len(wrong)} of {len(ok)} ok fixes (cold and tracking)",
            yes(len(wrong) == 0),
        )
    )
    frac = len(nofix_on) / max(len(on), 1)
    tgt.append(
        (
            "no_fix, views wholly on the screen",
            "<= 0.5 %",
            f"{100 * frac:.2f} % ({len(nofix_on)} of {len(on)})",
            yes(frac <= 0.005),
        )
    )
    tgt.append(
        (
            "normalised error RMS (x, y)",
            "0.7 .. 1.5",
            f"{norm_rms[0]:.2f}, {norm_rms[1]:.2f}",
            yes(np.all((norm_rms >= 0.7) & (norm_rms <= 1.5))),
        )
    )
    cr_med = float(np.median(cold_ratio)) if len(cold_ratio) else math.nan
    tr_med = float(np.median(track_ratio)) if len(track_ratio) else math.nan
    # the milliseconds beside the ratios: the blur moves between runs on a shared machine
    # (1.84-2.99 ms in four runs of one day) more than the locator's own times do; one
    # decimal, so that a ratio just above its target does not print as the target
    cold_ms_all = [rw["cold_ms"] for rw in rows if rw["cold"]["status"] == "ok"]
    track_ms_all = [rw["track_ms"] for rw in rows if rw["track"] is not None]
    cold_ms = float(np.median(cold_ms_all)) if cold_ms_all else math.nan
    track_ms = float(np.median(track_ms_all)) if track_ms_all else math.nan
    tgt.append(
        (
            "cold fix time / GaussianBlur 5x5",
            "<= 20",
            f"{cr_med:.1f} (median; CPU time {cold_ms:.1f} ms, blur {blur_med:.2f} ms)",
            yes(cr_med <= 20),
        )
    )
    tgt.append(
        (
            "tracking fix time / GaussianBlur 5x5",
            "<= 5",
            f"{tr_med:.1f} (median; CPU time {track_ms:.1f} ms)",
            yes(tr_med <= 5),
        )
    )

    n_rand = n_all - N_SPECIAL
    src = (
        f"all {n_all} poses' frames read from the frame cache"
        if n_rendered == 0
        else f"{n_rendered} poses rendered in this run (two twin renders each), {n_all - n_rendered} read from the "
        f"frame cache"
        if args.cache is not None
        else "two twin renders per pose included"
    )
    size_note = (
        ""
        if n_rand >= 10000
        else f"  The issue asks for 10,000 random poses; this run has {n_rand} (`--poses N`, "
        f"`--cache DIR --render-only` to render ahead, `--workers N`)."
    )
    md = [
        (
            "## Locator with the polish (`benchmarks/locate.py --polish`)"
            if args.polish
            else "## Locator, lattice fixes, camera.json with a rolling shutter (`benchmarks/locate.py --rolling-shutter`)"
            if args.rolling_shutter
            else "## Locator, lattice fixes (`benchmarks/locate.py`)"
        ),
        "",
        f"Twin frames of the paper rig (1280 x 1024 mono 8-bit, 5.2 um/px nominal, scale +-10 %, all "
        f"rotations, whole screen): {N_SPECIAL} fixed poses at the marker, corners and edges plus {n_rand} "
        f"random ones, {n_all} cold fixes plus a tracking fix (10 um move, prior = the cold fix) for each ok one; "
        f"{n_ok} ok.  Lattice offsets {'and screen response ' if args.polish else ''}calibrated on 12 separate "
        f"frames ({t_cal:.0f} s).  "
        f"Run time {t_run / 60:.1f} min wall with {runner.workers} single-thread worker(s) "
        f"({src}).{size_note}" + (f"  One line per pose: `{shown}`." if shown is not None else ""),
        "",
        "| target | goal | measured | |",
        "|---|---|---|---|",
    ]
    md += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in tgt]
    md += [
        "",
        f"Reported sigma vs the twin's CRLB (median over the CRLB poses): x {sig_over_crlb[0]:.2f}, "
        f"y {sig_over_crlb[1]:.2f} times the bound.  Their own cold-fix errors against their own bounds, "
        f"RMS of error / CRLB: x {err_over_crlb[0]:.2f}, y {err_over_crlb[1]:.2f} ({len(crlb_rows)} poses, "
        f"views wholly on the screen).  The bound treats the scale, the exposure and the dark offset "
        f"as unknown, as they are to the locator; told them it would be RMS {crlb_known_rms_nm[0]:.2f}, "
        f"{crlb_known_rms_nm[1]:.2f} nm on the same poses (error / that bound: "
        f"{rms_xy_nm[0] / crlb_known_rms_nm[0]:.2f}, {rms_xy_nm[1] / crlb_known_rms_nm[1]:.2f}).",
        "",
    ]
    if wrong:
        md += [
            f"Wrong fixes ({len(wrong)}): "
            + "; ".join(
                f"pose {i} {kind} ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}, s {p[3]:.6f}): error "
                f"({1e6 * ee[0]:.1f}, {1e6 * ee[1]:.1f}) nm, sigma ({1e6 * f['sx']:.1f}, {1e6 * f['sy']:.1f}) nm"
                for (p, f, i, kind), ee in wrong
            ),
            "",
        ]
    if reasons:
        md += [
            f"no_fix reasons ({len(nofix_all)} cold, {len(track_nofix)} tracking): "
            + "; ".join(f"{k} ({v})" for k, v in sorted(reasons.items(), key=lambda t: -t[1])),
            "",
        ]
    # the keystone and squareness tests' readings on the fixes they passed: how far their
    # tails are from the limits
    from spiralpos.locator.limits import DEFAULT_LIMITS as LIMITS

    for key, reading, what, limit in (
        (
            "keystone",
            lambda v: max(abs(x) for x in v),
            "Keystone test (the lattice's scale change across the frame, the larger axis",
            "max_keystone_ppm",
        ),
        (
            "non_square",
            lambda v: math.hypot(*v),
            "Squareness test (the norm of the lattice's anisotropy and shear",
            "max_non_square_ppm",
        ),
    ):
        got = np.array(
            [
                reading(f[key])
                for rw in rows
                for f in (rw["cold"], rw["track"])
                if f is not None and f["status"] == "ok" and all(math.isfinite(v) for v in f[key])
            ]
        )
        if len(got):
            md += [
                f"{what}, on the {len(got)} ok fixes): RMS {math.sqrt(float(np.mean(got**2))):.1f} ppm, 99.9th "
                f"percentile {float(np.percentile(got, 99.9)):.1f} ppm, largest {float(got.max()):.1f} ppm; its "
                f"limit {getattr(LIMITS, limit):.0f} ppm.",
                "",
            ]
    if args.rolling_shutter:
        got = np.array(
            [
                math.hypot(*f["readout"])
                for rw in rows
                for f in (rw["cold"], rw["track"])
                if f is not None and f["status"] == "ok" and all(math.isfinite(v) for v in f["readout"])
            ]
        )
        if len(got):
            md += [
                f"Readout motion read on these still frames (|image motion during the readout|, on the {len(got)} "
                f"ok fixes): RMS {math.sqrt(float(np.mean(got**2))):.4f} px, 99.9th percentile "
                f"{float(np.percentile(got, 99.9)):.4f} px, largest {float(got.max()):.4f} px; its limit "
                f"{LIMITS.max_readout_motion_px:g} px.",
                "",
            ]
    stats = {m: {"err": [], "fail": 0, "ms": []} for m in METHODS}
    for r in cmp_rows:
        for m, (f_ok, err, ms) in r["methods"].items():
            stats[m]["ms"].append(ms / r["blur_ms"])
            if f_ok:
                stats[m]["err"].append(err)
            else:
                stats[m]["fail"] += 1
    md += [
        "Estimators side by side on the same frames "
        f"(the cold frames of the first {n_cmp} random poses; the paper's methods get the lattice's scale and "
        "rotation; spiral-only gets the true scale to 0.1 %, its best case):",
        "",
        "| method | ok | median error | errors > 100 um | median time / blur |",
        "|---|---|---|---|---|",
    ]
    for m in METHODS:
        st = stats[m]
        n = len(st["err"]) + st["fail"]
        errs = np.array(st["err"])
        med = float(np.median(errs)) if len(errs) else math.nan
        big = int(np.sum(errs > 0.1)) if len(errs) else 0
        med_s = f"{1e6 * med:.1f} nm" if med < 1e-3 else f"{1e3 * med:.1f} um"
        tm = f"{np.median(st['ms']):.0f}" if st["ms"] else "-"
        md.append(f"| {m} | {len(errs)} of {n} | {med_s if len(errs) else '-'} | {big} | {tm} |")
    if args.polish:
        polished = [f for _, f, _, _ in ok if f.get("src") == "model"]
        why = {}
        for _, f, _, _ in ok:
            if f.get("src") != "model":
                key = f.get("polish", "").split("(")[0].strip() or "(no message)"
                why[key] = why.get(key, 0) + 1
        md += [
            "",
            f"Polished by the image model: {len(polished)} of {len(ok)} ok fixes (screen response calibrated on "
            f"the same 12 frames as the lattice offsets).  Kept as lattice fixes: "
            + ("; ".join(f"{k} ({v})" for k, v in sorted(why.items(), key=lambda t: -t[1])) or "none")
            + ".",
        ]
    md += [
        "",
        *_speed_report(rows, floor_rows, cr_med, tr_med),
        "",
        "What would close the gaps: see docs/locator.md (performance notes).",
    ]
    if not args.no_write and not (args.polish or args.rolling_shutter) and floor_rows:
        fig_path = ROOT / "docs" / "img" / "locator-speed.png"
        speed_figure(fig_path, rows, floor_rows)
        md += ["", f"![where the time goes]({fig_path.relative_to(ROOT / 'docs')})"]
    text = "\n".join(md)
    print(text)
    if not args.no_write:
        write_section("locate" + _variant(args), text)
    return 0


def speed_figure(path: Path, rows, floor_rows) -> None:
    """Cold and tracking fixes' stages and the design's floor as stacked bars, in blurs,
    with the two targets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bars = [("cold fix", stage_blurs(rows, "cold")[1]), ("tracking fix", stage_blurs(rows, "track")[1])]
    f = floor_blurs(floor_rows)
    bars.append(
        (
            "floor: the passes\nno code can skip",
            {
                "decimation (lit mask)": f["decimation"],
                "W (I - c)": f["weighted"],
                "lattice sums, 36 columns": f["sums36"],
            },
        )
    )
    colours = dict(
        zip([*STAGES, "decimation (lit mask)", "W (I - c)", "lattice sums, 36 columns"], plt.get_cmap("tab20").colors)
    )
    fig, ax = plt.subplots(figsize=(10, 3.6))
    seen = set()
    for y, (_label, parts) in enumerate(bars):
        left = 0.0
        for name, v in parts.items():
            if v < 0.05:
                continue
            ax.barh(y, v, left=left, color=colours[name], edgecolor="white", label=None if name in seen else name)
            if v > 1.2:
                ax.text(left + v / 2, y, f"{v:.1f}", ha="center", va="center", fontsize=8)
            seen.add(name)
            left += v
    for x, what in ((20, "cold target"), (5, "tracking target")):
        ax.axvline(x, color="k", ls="--", lw=1)
        ax.text(x, -0.62, f" {what} {x}x", fontsize=8, va="center")
    ax.set_yticks(range(len(bars)), [b[0] for b in bars])
    ax.set_ylim(len(bars) - 0.5, -0.8)  # top to bottom, room for the targets' labels
    ax.set_xlabel("CPU time / one 5 x 5 Gaussian blur of the same frame (each stage's median)")
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


STAGES = ("plane", "lattice search", "front end", "lattice", "spiral fit", "integrity", "fusion", "polish")


FLOOR_PASSES = ("decimation", "weighted", "sums36")


def stage_blurs(rows, key: str) -> tuple[int, dict]:
    """(number of ok fixes, {stage: median time / blur}) of the rows' ``key`` fixes
    ("cold" or "track")."""
    fx = [(rw[key], rw["blur_ms"]) for rw in rows if rw[key] is not None and rw[key]["status"] == "ok"]
    med = {}
    for st in STAGES:
        v = [f["stages_ms"][st] / b for f, b in fx if st in f["stages_ms"]]
        if v:
            med[st] = float(np.median(v))
    return len(fx), med


def floor_blurs(floor_rows) -> dict:
    """The floor passes' medians over the floor tasks, in blurs."""
    return {k: float(np.median([r[k] for r in floor_rows])) for k in (*FLOOR_PASSES, "product12")}


def _speed_report(rows, floor_rows, cold_ratio: float, track_ratio: float) -> list[str]:
    """Where an ok fix's time goes (each stage's median, in blurs of its own frame), and the
    floor: the passes over the frame that no code of this design can skip."""
    md = []
    for kind, key, total in (("cold", "cold", cold_ratio), ("tracking", "track", track_ratio)):
        n, med = stage_blurs(rows, key)
        if not n:
            continue
        md.append(
            f"Where a {kind} fix's time goes (median blurs per stage over its {n} ok fixes; the "
            f"whole fix {total:.1f}): " + ", ".join(f"{st} {v:.2f}" for st, v in med.items()) + "."
        )
    if floor_rows:
        f = floor_blurs(floor_rows)
        floor = sum(f[k] for k in FLOOR_PASSES)
        bare = f["decimation"] + f["weighted"] + f["product12"]
        md += [
            "",
            f"The floor of this design ({len(floor_rows)} tracking frames, each pass timed alone in the "
            f"same process as the frame's blur, medians in blurs): the decimation for the lit mask "
            f"{f['decimation']:.2f}, W (I - c) {f['weighted']:.2f}, the lattice sums of the six harmonics "
            f"with the first and second moments of the Newton step and the keystone (one float32 BLAS "
            f"product of 36 columns, with its column and row phasors) {f['sums36']:.2f}: {floor:.2f} blurs "
            f"before the front end's mask, the spiral fit, the checks and the fusion; the harmonics' "
            f"phases alone (a 12-column product) would be {bare:.2f}.  Against the tracking target of 5 "
            f"that leaves {5 - floor:.2f} blurs for everything else (this code: {track_ratio - floor:.2f}).",
        ]
    return md


def _variant(args) -> str:
    """The report section's and the CSV's suffix for the run's options."""
    return "-polish" if args.polish else "-rolling-shutter" if args.rolling_shutter else ""


def _results_csv(rows, errors) -> str:
    """One line per pose: truth, cold fix and tracking fix (errors in nm, urad, ppm), times."""
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    fix_cols = [
        "status",
        "reason",
        "ex_nm",
        "ey_nm",
        "eth_urad",
        "es_ppm",
        "sx_nm",
        "sy_nm",
        "sth_urad",
        "keystone_u_ppm",
        "keystone_v_ppm",
        "anisotropy_ppm",
        "shear_ppm",
        "readout_u_px",
        "readout_v_px",
    ]
    wr.writerow(
        ["i", "x_mm", "y_mm", "theta_rad", "scale_mm_per_px", "on_screen", "blur_ms", "cold_ms", "track_ms"]
        + fix_cols
        + ["t_" + c for c in fix_cols]
    )

    def g(v, fmt):
        return "" if v is None or not math.isfinite(v) else format(v, fmt)

    def fix_part(pose, f):
        if f is None:
            return [""] * len(fix_cols)
        ks = [g(v, ".1f") for v in f.get("keystone", (math.nan, math.nan)) + f.get("non_square", (math.nan, math.nan))]
        ks += [g(v, ".4f") for v in f.get("readout", (math.nan, math.nan))]
        if f["status"] != "ok":
            return [f["status"], f["reason"]] + [""] * (len(fix_cols) - 8) + ks
        ex, ey, eth, es = errors(pose, f)
        return [
            "ok",
            "",
            g(1e6 * ex, ".3f"),
            g(1e6 * ey, ".3f"),
            g(1e6 * eth, ".3f"),
            g(1e6 * es, ".3f"),
            g(1e6 * f["sx"], ".3f"),
            g(1e6 * f["sy"], ".3f"),
            g(1e6 * f["sth"], ".3f"),
        ] + ks

    for rw in rows:
        p = rw["pose"]
        wr.writerow(
            [
                rw["i"],
                f"{p[0]:.7f}",
                f"{p[1]:.7f}",
                f"{p[2]:.7f}",
                f"{p[3]:.9f}",
                int(rw["on_screen"]),
                g(rw["blur_ms"], ".3f"),
                g(rw["cold_ms"], ".2f"),
                g(rw["track_ms"], ".2f"),
            ]
            + fix_part(p, rw["cold"])
            + fix_part(rw["moved"], rw["track"])
        )
    return buf.getvalue()


def figures() -> int:
    """Pictures of each stage on one twin frame, for docs/locator.md."""
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spiralpos import pattern_preset
    from spiralpos.locator import CameraInfo
    from spiralpos.locator.frontend import edge_points, extract_plane, lowpass_decimated
    from spiralpos.locator.lattice.core import hann_window
    from spiralpos.locator.lattice.square import coarse_lattice, measure_lattice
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
    hw = hann_window(n)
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
    coh, _ = _coherence(
        qc[idx], e.strength[line][idx], cands, scale, des.a_mm, des.b, _arm_lcm(des), des.marker_radius_mm + 0.2
    )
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
    ax[1].set_title(
        f"coarse fit: robust RMS {fit.rms_um:.1f} um; error ({1e3 * (fit.x_mm - pose.x_mm):.1f}, "
        f"{1e3 * (fit.y_mm - pose.y_mm):.1f}) um"
    )
    fig.tight_layout()
    fig.savefig(out / "locator-fit.png", dpi=90)
    plt.close(fig)
    _polish_figure(out, twin, pattern, frame, pose)
    print("figures written to", out)
    return 0


def _polish_figure(out: Path, twin, pattern, frame, pose) -> None:
    """The polish on the figures' frame: frame, model, normalised residual; and the error
    distributions of the lattice and the polished benchmark fixes (from their CSVs)."""
    import matplotlib.pyplot as plt

    from spiralpos.calibration import calibrate_camera
    from spiralpos.locator import CameraInfo, locate
    from spiralpos.locator.kernels.model import rounding_bias_array
    from spiralpos.locator.models.screen_response import linear_light, model_field

    cal_f, cal_p = calibration_frames(twin, np.random.default_rng(11), 4, 0.0052)
    cam = calibrate_camera(
        cal_f, cal_p, pattern, CameraInfo(scale_mm_per_px=0.0052), screen_response=True, response_step=6
    )
    fix = locate(frame, pattern, cam)
    r = cam.screen_response
    light = linear_light(pattern.framebuffer, r.black_level, r.gamma)
    f = model_field(r, light, pattern.screen.pitch_mm, frame.shape, fix.pose, 1)
    # the brightness and offset of this frame, as the polish fitted them (least squares)
    a = np.vstack([f.ravel(), np.ones(f.size)]).T
    g, o = np.linalg.lstsq(a, frame.ravel().astype(float), rcond=None)[0]
    var = r.noise_gain_dn * np.maximum(g * f, 0) + r.noise_floor_dn2  # before the ADC's rounding
    model = o + g * f + rounding_bias_array(o + g * f, var)  # the mean of the rounded value
    sig = np.sqrt(var + 1 / 12)
    # the 80 x 60 px window (on a 20 px grid) with the widest spread of values: a line edge
    best = max((frame[r : r + 60, c : c + 80].std(), r, c) for r in range(100, 900, 20) for c in range(100, 1100, 20))
    win = (slice(best[1], best[1] + 60), slice(best[2], best[2] + 80))
    fig, ax = plt.subplots(1, 4, figsize=(17, 3.9))
    ax[0].imshow(frame[win], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    ax[0].set_title("frame (80 x 60 px at a line edge)")
    ax[1].imshow(model[win], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    ax[1].set_title("the image model at the polished pose")
    im = ax[2].imshow(((frame - model) / sig)[win], cmap="RdBu_r", vmin=-3, vmax=3, interpolation="nearest")
    ax[2].set_title(f"(frame - model) / sigma; chi2/n {fix.diagnostics.polish_chi2_reduced:.3f}")
    fig.colorbar(im, ax=ax[2], fraction=0.046)
    for a_ in ax[:3]:
        a_.set_xticks([])
        a_.set_yticks([])
    data = ROOT / "docs" / "data"
    for name, label in (("locate-benchmark.csv", "lattice fix"), ("locate-benchmark-polish.csv", "polished")):
        path = data / name
        if not path.exists():
            continue
        ex = [float(row["ex_nm"]) for row in csv.DictReader(path.open()) if row["status"] == "ok" and row["ex_nm"]]
        ax[3].hist(
            ex,
            bins=160,
            range=(-8, 8),
            histtype="step",
            density=True,
            label=f"{label}: RMS {np.sqrt(np.mean(np.square(ex))):.2f} nm",
        )
    ax[3].set_xlabel("x error of the cold fixes, nm (benchmark)")
    ax[3].legend(fontsize=8)
    ax[3].set_title("10,008 poses: lattice vs polished")
    fig.tight_layout()
    fig.savefig(out / "locator-polish.png", dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
