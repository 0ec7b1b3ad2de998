"""The paper's simulation protocol: random spirals, ideal samples, the three methods.

One trial (sections 2.1-2.5, as we read them; every reading is listed in
``docs/paper-reproduction.md``):

1. A spiral r = a e^(b t), a = 1, b = 0.05 (Eq. 1, counter-clockwise, y up), with its
   centre O drawn uniformly in the ROI, a ``roi_size`` x ``roi_size`` square (5 x 5 units:
   the example's ROI centre is (2.5, 2.5) and its spiral centre (4, 4)) with its origin at
   the lower-left corner.  Centres closer than ``min_centre_distance`` to the ROI centre P_c
   are drawn again (there the arm through P_c is tighter than the largest d can sample).
2. The point of the spiral nearest P_c is found (to 1e-12 in t), and the arm around it is
   sampled at equal arc length d (``sampling="arc"``, closed form, the paper's "distance
   d between consecutive points") with a random offset of the sampling grid, or at equal
   steps of t whose spacing at P0 is d (``sampling="t"``, an alternative reading).
   Enough samples are kept on both sides for every method; they are not clipped to the ROI.
   P_m and P_n are ``offset_arc`` = 0.2 units of arc from P0 (the example's 20 samples of
   0.01, Table 1), i.e. round(0.2 / d) samples; ``offset_arc=None`` keeps the literal
   ``offset_points`` = 20 samples at every d instead.
3. Methods 1, 2, 3 run on those samples; the error is ``|O_k - O|`` in Matlab units.  A method
   that returns success=False counts as a failure and never enters a mean.

Randomness: every trial draws from its own generator, spawned from ``seed`` by row and
trial (``np.random.default_rng([seed, row, trial])``), so a reduced run is the first trials
of the full run, and rows do not depend on each other.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ConfigError
from ..geometry import LogSpiral
from . import methods as m
from .data import PAPER_A, PAPER_B

__all__ = [
    "Protocol",
    "TrialOutcome",
    "RowResult",
    "METHODS",
    "draw_centre",
    "foot_parameter",
    "sample_arm",
    "run_trial",
    "run_row",
    "run_rows",
]

METHODS = ("o1", "o2", "o3")
SAMPLINGS = ("arc", "t")


@dataclass(frozen=True)
class Protocol:
    """Everything a trial depends on besides d and the random draw (Matlab units)."""

    a: float = PAPER_A
    b: float = PAPER_B
    roi_size: float = 5.0
    min_centre_distance: float = 1.0
    sampling: str = "arc"
    offset_points: int = 20  # used when offset_arc is None
    offset_arc: float | None = 0.2  # P_m, P_n this arc length from P0 (20 x 0.01, Table 1)
    tangent: str = "forward"
    lines: int = 60
    window: str = "forward"
    weighting: str = "inverse"
    average: str = "angle"
    min_sin: float = m.DEFAULT_MIN_SIN
    max_rounding_rel: float = m.DEFAULT_MAX_ROUNDING_REL
    newton_start: str = "own"  # the method's parameter-free start; "method1"/"method2" (use alpha), "truth"
    max_iterations: int = 50
    # Study only (a reading of the paper, not a recommended mode): exactly this many
    # undamped Newton steps on system (8), no convergence test, the last iterate kept.
    newton_steps: int | None = None

    def __post_init__(self):
        for name in ("a", "b", "roi_size"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"protocol.{name}", v, "a finite number > 0")
        if self.offset_arc is not None and not (math.isfinite(self.offset_arc) and self.offset_arc > 0):
            raise ConfigError("protocol.offset_arc", self.offset_arc, "None or a finite number > 0")
        if not (0 <= self.min_centre_distance < self.roi_size / 2):
            raise ConfigError("protocol.min_centre_distance", self.min_centre_distance, f"in [0, {self.roi_size / 2})")
        if self.sampling not in SAMPLINGS:
            raise ConfigError("protocol.sampling", self.sampling, "one of " + ", ".join(SAMPLINGS))
        if self.newton_start not in ("own", "method1", "method2", "truth"):
            raise ConfigError("protocol.newton_start", self.newton_start, "one of own, method1, method2, truth")
        if self.newton_steps is not None and (int(self.newton_steps) != self.newton_steps or self.newton_steps < 1):
            raise ConfigError("protocol.newton_steps", self.newton_steps, "None or an integer >= 1")

    @property
    def roi_centre(self) -> tuple[float, float]:
        return (self.roi_size / 2.0, self.roi_size / 2.0)

    @property
    def alpha_rad(self) -> float:
        return math.atan(1.0 / self.b)

    def offset_for(self, d: float) -> int:
        """Samples between P0 and P_m (P_n) at spacing d."""
        if self.offset_arc is None:
            return self.offset_points
        return max(1, int(round(self.offset_arc / d)))

    def half_window(self, d: float) -> int:
        """Samples kept on each side of P0: enough for P_m, P_n, their tangents and chords."""
        return self.offset_for(d) + self.lines + 3


@dataclass(frozen=True)
class TrialOutcome:
    """One trial: the true centre, each method's estimate, error, status and time."""

    centre: tuple[float, float]
    errors: dict[str, float]  # NaN for a failure
    success: dict[str, bool]
    messages: dict[str, str]
    times_s: dict[str, float]
    iterations: int  # method 3


@dataclass(frozen=True)
class RowResult:
    """All trials at one d, with the statistics the tables print."""

    d: float
    trials: int
    mean: dict[str, float]
    median: dict[str, float]
    std: dict[str, float]
    failures: dict[str, int]
    time_s: dict[str, float]  # mean execution time per call
    failure_reasons: dict[str, list[str]] = field(default_factory=dict)
    errors: dict[str, np.ndarray] = field(default_factory=dict, repr=False)


def draw_centre(rng: np.random.Generator, protocol: Protocol) -> np.ndarray:
    """Spiral centre uniform in the ROI, at least ``min_centre_distance`` from its centre.

    Parameters
    ----------
    rng : numpy.random.Generator
        The random draw.
    protocol : Protocol
        The trials' protocol (Matlab units).

    Returns
    -------
    ndarray (2,)
        The centre, Matlab units.
    """
    pc = np.array(protocol.roi_centre)
    while True:
        c = rng.uniform(0.0, protocol.roi_size, size=2)
        if math.hypot(*(c - pc)) >= protocol.min_centre_distance:
            return c


def foot_parameter(spiral: LogSpiral, point) -> float:
    """Parameter t of the spiral point nearest ``point`` (to about 1e-12 in t).

    Candidates are the crossings of the ray from the centre through ``point``, t = phi +
    2 pi k, on the turns just inside and outside it; each is refined by Newton on
    d/dt ``|P(t) - point|^2`` = 0.

    Parameters
    ----------
    spiral : LogSpiral
        The spiral.
    point : (float, float)
        The point, in the spiral's unit of length.

    Returns
    -------
    float
        t, rad.
    """
    x, y = point[0] - spiral.centre_mm[0], point[1] - spiral.centre_mm[1]
    rho = math.hypot(x, y)
    phi = math.atan2(y, x) - spiral.phase_rad
    t_ray = math.log(rho / spiral.a_mm) / spiral.b
    k0 = math.floor((t_ray - phi) / (2.0 * math.pi))
    best_t, best_d2 = math.nan, math.inf
    p = np.asarray(point, dtype=float)
    for k in (k0 - 1, k0, k0 + 1, k0 + 2):
        t = phi + 2.0 * math.pi * k
        for _ in range(60):
            r = spiral.a_mm * math.exp(spiral.b * t)
            th = t + spiral.phase_rad
            px, py = spiral.centre_mm[0] + r * math.cos(th), spiral.centre_mm[1] + r * math.sin(th)
            # P' = r (b cos - sin, b sin + cos), P'' = r ((b^2-1) cos - 2b sin, (b^2-1) sin + 2b cos)
            d1x, d1y = r * (spiral.b * math.cos(th) - math.sin(th)), r * (spiral.b * math.sin(th) + math.cos(th))
            bb = spiral.b * spiral.b - 1.0
            d2x = r * (bb * math.cos(th) - 2 * spiral.b * math.sin(th))
            d2y = r * (bb * math.sin(th) + 2 * spiral.b * math.cos(th))
            ex, ey = px - p[0], py - p[1]
            g = ex * d1x + ey * d1y
            h = d1x * d1x + d1y * d1y + ex * d2x + ey * d2y
            step = -g / h if h > 0 else -0.1 * math.copysign(1.0, g)
            step = max(-0.5, min(0.5, step))
            t += step
            if abs(step) < 1e-13 * max(1.0, abs(t)):
                break
        d2 = float(np.sum((spiral.point_mm(t) - p) ** 2))
        if d2 < best_d2:
            best_t, best_d2 = t, d2
    return best_t


def sample_arm(
    spiral: LogSpiral, t_foot: float, d: float, half_count: int, grid_offset: float, sampling: str
) -> np.ndarray:
    """2 half_count + 1 samples around t_foot, spacing d, in order of increasing t.

    Parameters
    ----------
    spiral : LogSpiral
        The spiral.
    t_foot : float
        The parameter of the foot point, rad.
    d : float
        The samples' spacing, in the spiral's unit of length.
    half_count : int
        Samples on each side of the foot point.
    grid_offset : float
        In [-1/2, 1/2): shifts the sampling grid by that fraction of a step, so that P0 is
        not the foot point itself.
    sampling : str
        ``"arc"``: equal arc length; otherwise equal steps of t (spacing d at the foot).

    Returns
    -------
    ndarray (2 half_count + 1, 2)
        The samples, in the spiral's unit of length.

    Raises
    ------
    ConfigError
        With ``"arc"``, the window reaches the centre.
    """
    j = np.arange(-half_count, half_count + 1, dtype=float) + grid_offset
    if sampling == "arc":
        k = spiral.a_mm * math.hypot(1.0, spiral.b) / spiral.b
        s_foot = k * math.exp(spiral.b * t_foot)
        s = s_foot + d * j
        if s[0] <= 0:
            raise ConfigError("d", d, "small enough that the window stays outside the centre")
        t = spiral.t_at_arc_length(s)
    else:
        r_foot = spiral.a_mm * math.exp(spiral.b * t_foot)
        dt = d / (r_foot * math.hypot(1.0, spiral.b))
        t = t_foot + dt * j
    return spiral.point_mm(t)


def _fixed_newton_steps(pts: np.ndarray, r1: m.CentreResult, start, protocol: Protocol):
    """Study only: ``newton_steps`` plain Newton steps on system (8) from ``start``.

    Uses method 1's points (P_m, P0, P_n) and Eq. (3) tangents; no damping, no
    convergence test.  It models a solver that stops early, one reading of the paper's
    method-3 figures; it is not a method anyone should use.
    """
    if not r1.success or start is None:
        return m._failure("method3", "study: no start point (method 1 or 2 failed)")
    idx = r1.indices
    tans, _ = m._tangents(pts, idx, protocol.tangent, None)
    if tans is None:
        return m._failure("method3", "study: no tangent")
    t_hat = np.array([m._unit(t) for t in tans])
    p3 = pts[list(idx)]
    c = np.array(start, dtype=float)
    for _ in range(protocol.newton_steps):
        f, jac, _, _ = m._system8(c, p3, t_hat)
        try:
            c = c - np.linalg.solve(jac, f)
        except np.linalg.LinAlgError:
            return m._failure("method3", "study: singular Jacobian")
    if not np.all(np.isfinite(c)):
        return m._failure("method3", "study: non-finite iterate")
    return m.CentreResult(
        method="method3",
        centre=(float(c[0]), float(c[1])),
        success=True,
        message=f"study: {protocol.newton_steps} fixed Newton steps",
        iterations=protocol.newton_steps,
        points_used=p3,
        indices=idx,
        directions=t_hat,
        sin_angle=math.nan,
        alpha_rad=math.nan,
    )


def _timed(fn, *args, **kw):
    t0 = time.perf_counter()
    res = fn(*args, **kw)
    return res, time.perf_counter() - t0


def run_trial(d: float, rng: np.random.Generator, protocol: Protocol) -> TrialOutcome:
    """One random spiral, one sampling at spacing d, the three methods.

    Parameters
    ----------
    d : float
        The samples' spacing, Matlab units.
    rng : numpy.random.Generator
        The random draw.
    protocol : Protocol
        The trials' protocol (Matlab units).

    Returns
    -------
    TrialOutcome
        The true centre and each method's estimate, error, status and time.
    """
    centre = draw_centre(rng, protocol)
    spiral = LogSpiral(
        a_mm=protocol.a, b=protocol.b, arms=1, phase_rad=0.0, centre_mm=(float(centre[0]), float(centre[1]))
    )
    pc = protocol.roi_centre
    t_foot = foot_parameter(spiral, pc)
    pts = sample_arm(spiral, t_foot, d, protocol.half_window(d), float(rng.uniform(-0.5, 0.5)), protocol.sampling)
    common = dict(
        offset_points=protocol.offset_for(d), min_sin=protocol.min_sin, max_rounding_rel=protocol.max_rounding_rel
    )
    r1, t1 = _timed(m.method1_tangent_slope, pts, pc, alpha_rad=protocol.alpha_rad, tangent=protocol.tangent, **common)
    r2, t2 = _timed(
        m.method2_compensated_slope,
        pts,
        pc,
        alpha_rad=protocol.alpha_rad,
        lines=protocol.lines,
        window=protocol.window,
        weighting=protocol.weighting,
        average=protocol.average,
        **common,
    )
    start = None
    if protocol.newton_start == "method1" and r1.success:
        start = r1.centre
    elif protocol.newton_start == "method2" and r2.success:
        start = r2.centre
    elif protocol.newton_start == "truth":
        start = tuple(centre)
    if protocol.newton_steps is not None:
        r3, t3 = _timed(_fixed_newton_steps, pts, r1, start, protocol)
    else:
        r3, t3 = _timed(
            m.method3_general_system,
            pts,
            pc,
            tangent=protocol.tangent,
            start=start,
            max_iterations=protocol.max_iterations,
            **common,
        )
    results = {"o1": r1, "o2": r2, "o3": r3}
    errors = {
        k: (float(math.hypot(r.centre[0] - centre[0], r.centre[1] - centre[1])) if r.success else math.nan)
        for k, r in results.items()
    }
    return TrialOutcome(
        centre=(float(centre[0]), float(centre[1])),
        errors=errors,
        success={k: r.success for k, r in results.items()},
        messages={k: r.message for k, r in results.items()},
        times_s={"o1": t1, "o2": t2, "o3": t3},
        iterations=r3.iterations,
    )


def _check_trials(trials) -> int:
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or trials < 1:
        raise ConfigError("trials", trials, "an integer >= 1")
    return int(trials)


def run_row(d: float, trials: int, seed: int, row_index: int, protocol: Protocol, progress=None) -> RowResult:
    """``trials`` trials at spacing d; ``progress`` (a tqdm bar or None) is advanced per trial.

    Parameters
    ----------
    d : float
        The samples' spacing, Matlab units.
    trials : int
        The number of trials.
    seed : int
        The random seed (with ``row_index`` and the trial's index).
    row_index : int
        The row's index in its table.
    protocol : Protocol
        The trials' protocol (Matlab units).
    progress : tqdm, optional
        A bar advanced per trial.

    Returns
    -------
    RowResult
        The trials' statistics.

    Raises
    ------
    ConfigError
        ``trials`` is not an integer >= 1, or d not a finite number > 0.
    """
    trials = _check_trials(trials)
    if not (isinstance(d, (int, float)) and math.isfinite(d) and d > 0):
        raise ConfigError("d", d, "a finite number > 0")
    errs = {k: np.full(trials, math.nan) for k in METHODS}
    times = {k: np.zeros(trials) for k in METHODS}
    reasons: dict[str, list[str]] = {k: [] for k in METHODS}
    for i in range(trials):
        rng = np.random.default_rng([int(seed), int(row_index), i])
        out = run_trial(d, rng, protocol)
        for k in METHODS:
            errs[k][i] = out.errors[k]
            times[k][i] = out.times_s[k]
            if not out.success[k] and len(reasons[k]) < 5:
                reasons[k].append(out.messages[k])
        if progress is not None:
            progress.update(1)

    def stat(fn, k):
        ok = errs[k][np.isfinite(errs[k])]
        return float(fn(ok)) if ok.size else math.nan

    return RowResult(
        d=float(d),
        trials=trials,
        mean={k: stat(np.mean, k) for k in METHODS},
        median={k: stat(np.median, k) for k in METHODS},
        std={k: stat(lambda x: np.std(x, ddof=1) if x.size > 1 else math.nan, k) for k in METHODS},
        failures={k: int(np.sum(~np.isfinite(errs[k]))) for k in METHODS},
        time_s={k: float(np.mean(times[k])) for k in METHODS},
        failure_reasons=reasons,
        errors=errs,
    )


def run_rows(
    ds, trials: int, seed: int, protocol: Protocol | None = None, *, progress: bool = False, desc: str = "trials"
) -> list[RowResult]:
    """One :class:`RowResult` per d; a tqdm bar on stderr when ``progress``.

    Parameters
    ----------
    ds : iterable of float
        The spacings, Matlab units.
    trials : int
        Trials per spacing.
    seed : int
        The random seed.
    protocol : Protocol, optional
        The trials' protocol (default the paper's reading).
    progress : bool
        Show a tqdm bar on stderr.
    desc : str
        The bar's label.

    Returns
    -------
    list of RowResult
        One per d.

    Raises
    ------
    ConfigError
        ``trials`` is not an integer >= 1, or a d not a finite number > 0.
    """
    protocol = protocol or Protocol()
    trials = _check_trials(trials)
    ds = list(ds)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(ds) * trials, desc=desc, unit="trial", leave=False)
    try:
        return [run_row(d, trials, seed, i, protocol, bar) for i, d in enumerate(ds)]
    finally:
        if bar is not None:
            bar.close()


def with_options(protocol: Protocol, **changes) -> Protocol:
    """A copy of ``protocol`` with some fields changed (validated)."""
    return replace(protocol, **changes)
