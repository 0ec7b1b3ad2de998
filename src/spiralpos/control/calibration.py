"""Stage-to-screen calibration: where the step counters point on the screen.

The model maps step counters c = (cx, cy) to the screen point the camera sees:

    S = origin_mm + A @ c,

with A (2 x 2, mm per step) whose columns are the screen directions and lengths of one
step of each axis.  From A follow the angle of each stage axis to the screen x axis, the
steps per mm of each axis (1 / column length) and whether the axes are mirrored.
Backlash is a separate figure per axis, in steps.  This is the one place where steps
and millimetres meet.

:func:`calibrate_stage` measures all of it with a few moves watched by the locator:
per axis a take-up move, ``repeats`` forward moves of ``move_mm`` (which give A's column;
they run in one direction, so backlash does not enter) and ``2 * repeats`` short
reversing moves (each loses the backlash, which is what they measure).  The steps per mm
it finds are the *effective* ones: a stage that misses 5 % of its steps calibrates 5 %
coarse, which is what a loop that commands steps needs.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, SpiralposError
from .sensing import FixSource

__all__ = ["StageCalibration", "CalibrationResult", "calibrate_stage", "CalibrationFileError"]

FORMAT = "spiralpos-stage-calibration"
VERSION = 1


class CalibrationFileError(SpiralposError, ValueError):
    """A stage calibration file that can not be read."""


@dataclass(frozen=True)
class StageCalibration:
    """Affine map between step counters and screen mm, plus backlash.

    Parameters
    ----------
    mm_per_step : 2 x 2 nested tuple
        A: screen mm per counter step; column k is axis k.
    origin_mm : (float, float)
        Screen point seen at counters (0, 0), mm.
    backlash_steps : (float, float)
        Backlash of each axis in steps (>= 0).
    origin_sigma_mm : float
        Standard uncertainty of where the counters put the camera, mm (the spread of the
        origins the calibration's moves gave); 0 when unknown.
    scale_sigma : float
        Relative standard uncertainty of the steps-per-mm (A's columns); 0 when unknown.
        The controller's fix gate grows with both (``Controller.gate_mm``).
    """

    mm_per_step: tuple
    origin_mm: tuple
    backlash_steps: tuple = (0.0, 0.0)
    origin_sigma_mm: float = 0.0
    scale_sigma: float = 0.0

    def __post_init__(self):
        a = np.asarray(self.mm_per_step, float)
        if a.shape != (2, 2) or not np.isfinite(a).all():
            raise ConfigError("calibration.mm_per_step", self.mm_per_step, "a finite 2 x 2 matrix")
        cols = np.hypot(a[0], a[1])
        if not ((cols >= 1e-9) & (cols <= 1.0)).all():
            raise ConfigError("calibration.mm_per_step", self.mm_per_step, "columns of 1e-9 .. 1 mm per step")
        if abs(np.linalg.det(a)) < 1e-14 * max(1e-300, float(np.abs(a).max()) ** 2):
            raise ConfigError("calibration.mm_per_step", self.mm_per_step, "non-singular")
        o = np.asarray(self.origin_mm, float)
        if o.shape != (2,) or not np.isfinite(o).all() or (np.abs(o) > 1e6).any():
            raise ConfigError("calibration.origin_mm", self.origin_mm, "two finite numbers")
        b = np.asarray(self.backlash_steps, float)
        if b.shape != (2,) or not np.isfinite(b).all() or (b < 0).any() or (b > 1e7).any():
            raise ConfigError("calibration.backlash_steps", self.backlash_steps, "two numbers >= 0")
        for name, v, top in (("origin_sigma_mm", self.origin_sigma_mm, 10.0), ("scale_sigma", self.scale_sigma, 0.5)):
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float, np.floating))
                or not (math.isfinite(v) and 0 <= v <= top)
            ):
                raise ConfigError(f"calibration.{name}", v, f"a number in [0, {top}]")
            object.__setattr__(self, name, float(v))
        object.__setattr__(self, "mm_per_step", tuple(map(tuple, a.tolist())))
        object.__setattr__(self, "origin_mm", tuple(o.tolist()))
        object.__setattr__(self, "backlash_steps", tuple(b.tolist()))

    # -- derived figures --------------------------------------------------------------------
    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.mm_per_step, float)

    @property
    def steps_per_mm(self) -> tuple[float, float]:
        a = self.matrix
        return tuple(float(1.0 / np.hypot(*a[:, k])) for k in range(2))

    @property
    def step_um(self) -> tuple[float, float]:
        return tuple(1e3 / v for v in self.steps_per_mm)

    @property
    def axis_angles_rad(self) -> tuple[float, float]:
        """Angle of the x axis to screen x, and of the y axis to screen y, rad."""
        a = self.matrix
        ax = math.atan2(a[1, 0], a[0, 0])
        ay = math.atan2(-a[0, 1], a[1, 1]) if not self.mirrored else math.atan2(a[0, 1], -a[1, 1])
        return (ax, ay)

    @property
    def mirrored(self) -> bool:
        return bool(np.linalg.det(self.matrix) < 0)

    @property
    def backlash_mm(self) -> tuple[float, float]:
        return tuple(b / s for b, s in zip(self.backlash_steps, self.steps_per_mm))

    # -- conversions (the one boundary between steps and mm) -------------------------------
    def screen_to_steps(self, xy_mm) -> np.ndarray:
        """Counters (float) at which the camera would see screen point ``xy_mm``."""
        return np.linalg.solve(self.matrix, np.asarray(xy_mm, float) - np.asarray(self.origin_mm))

    def delta_to_steps(self, dxy_mm) -> np.ndarray:
        """Counter change (float) for a screen displacement ``dxy_mm``."""
        return np.linalg.solve(self.matrix, np.asarray(dxy_mm, float))

    def steps_to_screen(self, steps) -> np.ndarray:
        return np.asarray(self.origin_mm) + self.matrix @ np.asarray(steps, float)

    @classmethod
    def nominal(
        cls,
        steps_per_mm,
        origin_mm=(0.0, 0.0),
        *,
        angle_rad: float = 0.0,
        mirror_y: bool = False,
        backlash_steps=(0.0, 0.0),
    ) -> StageCalibration:
        """A calibration from nominal figures (axes along the screen axes)."""
        c, s = math.cos(angle_rad), math.sin(angle_rad)
        f = -1.0 if mirror_y else 1.0
        rot = np.array([[c, -s * f], [s, c * f]])
        a = rot @ np.diag([1.0 / steps_per_mm[0], 1.0 / steps_per_mm[1]])
        return cls(a, origin_mm, backlash_steps)

    def with_origin(self, origin_mm) -> StageCalibration:
        return StageCalibration(
            self.mm_per_step, origin_mm, self.backlash_steps, self.origin_sigma_mm, self.scale_sigma
        )

    # -- files ----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "mm_per_step": [list(r) for r in self.mm_per_step],
            "origin_mm": list(self.origin_mm),
            "backlash_steps": list(self.backlash_steps),
            "origin_sigma_mm": self.origin_sigma_mm,
            "scale_sigma": self.scale_sigma,
            # derived, for people reading the file:
            "steps_per_mm": list(self.steps_per_mm),
            "axis_angles_rad": list(self.axis_angles_rad),
            "backlash_mm": list(self.backlash_mm),
            "mirrored": self.mirrored,
        }

    @classmethod
    def from_dict(cls, d: dict) -> StageCalibration:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise CalibrationFileError(f"not a {FORMAT} file")
        if d.get("version") != VERSION:
            raise CalibrationFileError(
                f"unsupported calibration version {d.get('version')!r} (this spiralpos reads {VERSION})"
            )
        try:
            return cls(
                d["mm_per_step"],
                d["origin_mm"],
                d.get("backlash_steps", (0.0, 0.0)),
                d.get("origin_sigma_mm", 0.0),
                d.get("scale_sigma", 0.0),
            )
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            raise CalibrationFileError(f"bad calibration file: {exc}") from None

    def save(self, path, *, force: bool = False) -> Path:
        """Write the calibration atomically (temporary file, fsync, rename).

        An existing file is not replaced unless ``force``; then the old one is kept beside
        it as ``NAME.prev`` (copied whole first), so a calibration is never lost.
        """
        from ..jsonfile import write_atomic, write_json_atomic

        path = Path(path)
        if path.exists() or path.is_symlink():
            if not force:
                raise CalibrationFileError(
                    f"{path} exists: not replaced (--force replaces it and keeps the old one as {path.name}.prev)"
                )
            if not path.is_file():
                raise CalibrationFileError(f"{path} is not a regular file: not replaced")
            write_atomic(path.with_name(path.name + ".prev"), path.read_bytes())
        d = self.to_dict()
        d["saved"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        return write_json_atomic(path, d)

    @classmethod
    def load(cls, path) -> StageCalibration:
        from ..jsonfile import read_json_object

        d = read_json_object(path, "stage calibration file", CalibrationFileError)
        try:
            return cls.from_dict(d)
        except CalibrationFileError as exc:
            raise CalibrationFileError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class CalibrationResult:
    """Outcome of :func:`calibrate_stage`.

    ``status`` is 'ok' or 'failed' (then ``calibration`` is None and ``reason`` says why).
    ``residual_um`` is the RMS misfit of the forward moves to the affine model;
    ``backlash_spread_steps`` the standard deviation of the single backlash readings.
    """

    status: str
    reason: str
    calibration: StageCalibration | None
    moves: int
    residual_um: float = math.nan
    backlash_spread_steps: tuple = (math.nan, math.nan)
    observations: tuple = field(default=(), repr=False)

    @property
    def success(self) -> bool:
        return self.status == "ok"


def calibrate_stage(
    stage,
    camera,
    locate,
    *,
    move_mm: float = 2.0,
    backlash_move_mm: float = 0.05,
    repeats: int = 3,
    fix_retries: int = 5,
    move_timeout_s: float = 600.0,
    return_to_start: bool = True,
) -> CalibrationResult:
    """Measure the stage-to-screen calibration with a few moves watched by the locator.

    Parameters
    ----------
    stage : Stage
        An enabled stage with room for ``move_mm * (repeats + 1)`` in +x and +y from here.
    camera : Camera
        An open camera on the stage.
    locate : callable
        ``locate(frame, prior) -> fix``.
    move_mm : float
        Length of the forward moves, mm (nominal steps per mm convert it).
    backlash_move_mm : float
        Length of the reversing moves, mm; longer than the backlash.
    repeats : int
        Forward moves per axis (and half the reversing moves).
    fix_retries : int
        Frames without a fix tolerated in a row before a move counts as not located.
    move_timeout_s : float
        The longest wait for one move, s.
    return_to_start : bool
        Move back to the start on each axis after its moves.

    Returns
    -------
    CalibrationResult
        Moves that can not be located make it 'failed', never a guess.

    Raises
    ------
    ConfigError
        ``move_mm``, ``backlash_move_mm`` or ``repeats`` out of range.
    """
    if not (isinstance(move_mm, (int, float)) and math.isfinite(move_mm) and 0 < move_mm <= 25):
        raise ConfigError("calibrate.move_mm", move_mm, "in (0, 25] mm")
    if not (
        isinstance(backlash_move_mm, (int, float))
        and math.isfinite(backlash_move_mm)
        and 0 < backlash_move_mm < move_mm
    ):
        raise ConfigError("calibrate.backlash_move_mm", backlash_move_mm, f"in (0, {move_mm}) mm")
    if isinstance(repeats, bool) or not isinstance(repeats, int) or not 1 <= repeats <= 50:
        raise ConfigError("calibrate.repeats", repeats, "an integer in 1 .. 50")
    spm = stage.steps_per_mm
    n = [int(round(move_mm * s)) for s in spm]
    m = [int(round(backlash_move_mm * s)) for s in spm]
    start = stage.position_steps()
    # Plan every counter the calibration visits and check it before anything moves.
    plan = []
    c = list(start)
    for k in range(2):
        seq = [n[k]] * (repeats + 1) + [-m[k], m[k]] * repeats
        for d in seq:
            c[k] += d
            plan.append((tuple(c), k, d))
        if return_to_start:
            c[k] = start[k]
            plan.append((tuple(c), k, None))
    for target, _, _ in plan:
        stage.check_target(target)

    src = FixSource(camera, locate, fix_retries=fix_retries)
    obs = []  # (counter, fix_xy)
    try:
        fix, frame = src.fresh()
    except SpiralposError as exc:
        return CalibrationResult("failed", f"no fix at the start: {exc}", None, 0)
    obs.append((np.array(start, float), np.array([fix.x_mm, fix.y_mm]), None, None))
    moves = 0
    for target, k, d in plan:
        st = stage.move_to_steps(*target)
        st.wait(move_timeout_s)
        moves += 1
        try:
            fix, frame = src.fresh(after_s=frame.timestamp_s)
        except SpiralposError as exc:
            return CalibrationResult("failed", f"no fix after move {moves}: {exc}", None, moves)
        obs.append((np.array(target, float), np.array([fix.x_mm, fix.y_mm]), k, d))

    # Forward moves: the first move on each axis takes up the play, the next `repeats`
    # run the same way and give the column of A.
    cols = []
    residuals = []
    backlash = []
    spread = []
    i = 1
    for k in range(2):
        seq_len = (repeats + 1) + 2 * repeats + (1 if return_to_start else 0)
        block = obs[i : i + seq_len]
        prev = obs[i - 1]
        steps = []
        for cnt, xy, kk, d in block:
            steps.append((prev, (cnt, xy, kk, d)))
            prev = (cnt, xy, kk, d)
        fwd = steps[1 : repeats + 1]
        dc = np.array([b[0][k] - a[0][k] for a, b in fwd])
        dp = np.array([b[1] - a[1] for a, b in fwd])
        col = (dp.T @ dc) / (dc @ dc)  # least squares through the origin
        cols.append(col)
        residuals.extend(np.linalg.norm(dp - np.outer(dc, col), axis=1).tolist())
        unit = col / np.linalg.norm(col)
        rev = steps[repeats + 1 : repeats + 1 + 2 * repeats]
        bl = []
        for a, b in rev:
            dck = b[0][k] - a[0][k]
            moved_steps = abs(float((b[1] - a[1]) @ unit)) / np.linalg.norm(col)
            bl.append(abs(dck) - moved_steps)
        backlash.append(max(0.0, float(np.mean(bl))))
        spread.append(float(np.std(bl)))
        i += seq_len
    a_mat = np.column_stack(cols)
    if abs(np.linalg.det(a_mat)) < 1e-3 * np.linalg.norm(cols[0]) * np.linalg.norm(cols[1]):
        return CalibrationResult(
            "failed", "the two axes move the view along the same line (is an axis stalled?)", None, moves
        )
    # Origin from the observations that followed a forward move (play taken up the same way).
    origins = [xy - a_mat @ cnt for cnt, xy, kk, d in obs[1:] if d is not None and d > 0]
    origin = np.mean(origins, axis=0)
    rms = float(np.sqrt(np.mean(np.square(residuals)))) * 1e3
    # What the gate needs: how well the counters put the camera (the origins' spread), and
    # how well a column is known (the forward moves' misfit over their length, averaged).
    origin_sigma = float(np.sqrt(np.mean(np.sum((np.asarray(origins) - origin) ** 2, axis=1))))
    scale_sigma = (rms * 1e-3) / move_mm / math.sqrt(repeats)
    cal = StageCalibration(a_mat, origin, backlash, min(origin_sigma, 10.0), min(scale_sigma, 0.5))
    return CalibrationResult(
        "ok", "", cal, moves, rms, tuple(spread), tuple((tuple(c), tuple(xy)) for c, xy, _, _ in obs)
    )
