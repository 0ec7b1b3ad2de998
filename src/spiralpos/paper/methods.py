"""The paper's three ways to find the centre of a logarithmic spiral from samples of it.

de Francisco Ortiz, Ortiz, Bueno (Sensors 2020), section 2:

* :func:`method1_tangent_slope`  -- section 2.1, "slope at the point of tangency";
* :func:`method2_compensated_slope` -- section 2.2, "compensated slope" (Eq. 4);
* :func:`method3_general_system` -- section 2.5, "general system" (system (8), Newton-Raphson).

Every function takes ``points``, an (n, 2) array of spiral samples *in order along the
curve*, in the paper's Matlab frame (ROI origin at its lower-left corner, y up, Matlab
units), and the ROI centre ``roi_centre``.  They return a frozen :class:`CentreResult`; a
poorly posed problem (near-parallel lines, no convergence, a centre on the wrong side of
the curve) comes back as ``success=False`` with a reason and a NaN centre, never as a
far-away answer.  The paper reports errors of the order of 10^3 from exactly these cases.

Shared construction (section 2.1):

* P0 is the sample nearest the ROI centre P_c;
* P_m and P_n are the samples ``offset_points`` samples before and after P0 (the paper's
  "distance of d points": 20 samples in its example, Table 1);
* the tangent at a sample is the difference to its contiguous sample (Eq. 3).  The paper
  does not say which neighbour; ``tangent="forward"`` (the next sample) is the default
  because it reproduces Table 2 (error of method 1 close to d / 2).

Near-parallel test: the lines' directions are unit vectors u_m, u_n; the problem is
refused when ``|sin angle(u_m, u_n)|`` = ``|u_m x u_n|`` < ``min_sin`` (default 1e-7).  An error
delta in a direction moves the intersection by about r delta / sin, so below 1e-7 a
direction error of 1e-10 rad (what rounding leaves at d = 1e-6 units) would already move the
centre by 1e-3 r.

Ill-conditioning test: every method also predicts the centre error that the rounding of the
sample coordinates alone causes (``rounding_bound``: 2^-52 of the coordinates, through the
tangent directions, through the intersection or J^-1 of system (8)) and refuses the problem
when it exceeds ``max_rounding_rel`` (default 1e-3) of the distance to the centre.  Method 3
meets this first: three points 40 d apart fix the centre only through the change of the
curvature between them.

``tangents=`` (methods 1 and 3) replaces Eq. (3) by given tangent vectors, e.g. exact ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

__all__ = [
    "CentreResult",
    "TANGENT_SCHEMES",
    "WINDOW_SIDES",
    "WEIGHTINGS",
    "AVERAGES",
    "nearest_sample_index",
    "tangent_at",
    "method1_tangent_slope",
    "method2_compensated_slope",
    "method3_general_system",
    "circumcentre",
    "spiral_start",
]

TANGENT_SCHEMES = ("forward", "backward", "central")
WINDOW_SIDES = ("forward", "backward", "both")
WEIGHTINGS = ("inverse", "linear", "uniform")
AVERAGES = ("angle", "slope")
DEFAULT_MIN_SIN = 1e-7
DEFAULT_MAX_ROUNDING_REL = 1e-3

_NAN2 = (math.nan, math.nan)


@dataclass(frozen=True)
class CentreResult:
    """Outcome of one centre estimate.

    Attributes
    ----------
    method : str
        ``"method1"``, ``"method2"`` or ``"method3"``.
    centre : tuple of float
        Estimated spiral centre (x, y) in the input frame; (nan, nan) when not successful.
    success : bool
        True when the estimate is well posed and (method 3) the iteration converged.
    message : str
        Why it failed, or a short account of success.
    iterations : int
        Newton iterations (method 3); 0 for the closed-form methods 1 and 2.
    points_used : ndarray, shape (k, 2)
        The samples the estimate rests on: (P_m, P0, P_n) for methods 1 and 2, the three
        points P1, P2, P3 for method 3.
    indices : tuple of int
        Indices of ``points_used`` in the input array.
    directions : ndarray, shape (k, 2)
        Unit directions of the lines through the points: the rotated tangents (methods 1
        and 2), the approximated tangents T_i (method 3).
    sin_angle : float
        ``|sin|`` of the angle between the two lines' directions (methods 1, 2) or between
        T_1 and T_3 (method 3): the conditioning figure that the near-parallel test uses.
    alpha_rad : float
        The constant angle used (methods 1, 2) or estimated at the solution (method 3).
    residual : float
        Method 3: ``|F|`` of system (8) at the returned centre; 0 for methods 1 and 2.
    rounding_bound : float
        Predicted RMS centre error from the rounding of the sample coordinates alone
        (2^-52 of their magnitude), propagated through the tangent directions: the floor
        below which no d helps.  NaN when not computed.
    """

    method: str
    centre: tuple[float, float]
    success: bool
    message: str
    iterations: int
    points_used: np.ndarray
    indices: tuple[int, ...]
    directions: np.ndarray
    sin_angle: float
    alpha_rad: float
    residual: float = 0.0
    rounding_bound: float = math.nan


# -- input checks ------------------------------------------------------------------------
def _check_points(points) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ConfigError("points", f"array of shape {p.shape}", "an array of shape (n, 2)")
    if not np.all(np.isfinite(p)):
        raise ConfigError("points", "non-finite values", "finite coordinates")
    return p


def _check_xy(name: str, value) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise ConfigError(name, value, "two finite numbers")
    return v


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ConfigError(name, value, "one of " + ", ".join(allowed))


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ConfigError(name, value, f"an integer >= {minimum}")
    return int(value)


def _check_positive(name: str, value) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "a finite number > 0")
    return float(value)


def _check_alpha(alpha_rad) -> float:
    if not (math.isfinite(alpha_rad) and 0.0 < alpha_rad < math.pi):
        raise ConfigError("alpha_rad", alpha_rad, "in (0, pi)")
    return float(alpha_rad)


# -- shared pieces -----------------------------------------------------------------------
def nearest_sample_index(points, roi_centre) -> int:
    """Index of the sample nearest the ROI centre (the paper's P0).

    Parameters
    ----------
    points : array_like (n, 2)
        Spiral samples in order along the curve, Matlab units.
    roi_centre : (float, float)
        The ROI centre, Matlab units.

    Returns
    -------
    int
        The index.

    Raises
    ------
    ConfigError
        ``points`` is not a finite (n, 2) array, or ``roi_centre`` not a finite point.
    """
    p = _check_points(points)
    c = _check_xy("roi_centre", roi_centre)
    return int(np.argmin(np.hypot(p[:, 0] - c[0], p[:, 1] - c[1])))


def tangent_at(points: np.ndarray, i: int, scheme: str) -> np.ndarray | None:
    """Approximate tangent at sample ``i`` by Eq. (3): the difference to a contiguous sample.

    ``forward``: P[i+1] - P[i]; ``backward``: P[i] - P[i-1]; ``central``: (P[i+1] -
    P[i-1]) / 2.  All point in the direction of increasing index.

    Parameters
    ----------
    points : ndarray (n, 2)
        Spiral samples in order along the curve, Matlab units.
    i : int
        The sample's index.
    scheme : str
        ``"forward"``, ``"backward"`` or ``"central"``.

    Returns
    -------
    ndarray (2,) or None
        The tangent, Matlab units (not normalised); None when the needed neighbour does not
        exist or coincides with the point.
    """
    n = len(points)
    lo, hi = {"forward": (i, i + 1), "backward": (i - 1, i), "central": (i - 1, i + 1)}[scheme]
    if lo < 0 or hi >= n:
        return None
    v = points[hi] - points[lo]
    if not np.any(v):
        return None
    return v


def _check_tangents(tangents, p: np.ndarray):
    if tangents is None:
        return None
    t = np.asarray(tangents, dtype=float)
    if t.shape != p.shape or not np.all(np.isfinite(t)):
        raise ConfigError("tangents", f"array of shape {t.shape}", f"finite, of the points' shape {p.shape}")
    return t


def _tangents(p: np.ndarray, indices, scheme: str, given):
    """Tangent vectors at ``indices`` and the RMS noise of their directions (rad).

    From ``given`` (exact tangents supplied by the caller; noise of a few eps) or by
    Eq. (3) (noise from the rounding of the two samples differenced).  (None, reason)
    when a tangent is missing or zero.
    """
    if given is not None:
        vs = [given[i] for i in indices]
        if any(not np.any(v) for v in vs):
            return None, "a given tangent is zero"
        return vs, 4.0 * np.finfo(float).eps
    vs = [tangent_at(p, i, scheme) for i in indices]
    if any(v is None for v in vs):
        return None, f"no {scheme} neighbour (or a repeated sample) for a tangent"
    chord = min(float(math.hypot(v[0], v[1])) for v in vs)
    if scheme == "central":
        chord *= 2.0  # (P[i+1] - P[i-1]) / 2 differences samples 2 chords apart
    return vs, _direction_noise_rad(p[list(indices)], chord)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / math.hypot(v[0], v[1])


def _rotate(v: np.ndarray, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _cross(u, v) -> float:
    return float(u[0] * v[1] - u[1] * v[0])


def _failure(
    method: str,
    message: str,
    *,
    points_used=None,
    indices=(),
    directions=None,
    sin_angle=math.nan,
    alpha_rad=math.nan,
    iterations=0,
    residual=math.nan,
    rounding_bound=math.nan,
) -> CentreResult:
    empty = np.empty((0, 2))
    return CentreResult(
        method=method,
        centre=_NAN2,
        success=False,
        message=message,
        iterations=iterations,
        points_used=empty if points_used is None else np.asarray(points_used),
        indices=tuple(indices),
        directions=empty if directions is None else np.asarray(directions),
        sin_angle=sin_angle,
        alpha_rad=alpha_rad,
        residual=residual,
        rounding_bound=rounding_bound,
    )


def _select_mpn(p: np.ndarray, roi_centre, offset_points: int):
    """(i_m, i_0, i_n) or a reason why the samples do not allow them."""
    i0 = nearest_sample_index(p, roi_centre)
    im, i_n = i0 - offset_points, i0 + offset_points
    if im < 0 or i_n >= len(p):
        return None, (
            f"P0 is sample {i0} of {len(p)}: P_m and P_n, {offset_points} samples away, fall outside the samples given"
        )
    return (im, i0, i_n), ""


def _contiguity_problem(p: np.ndarray, lo: int, hi: int) -> str:
    """Reason text when the samples lo..hi are not one contiguous run of the curve.

    The paper's ROI holds samples of several turns, and a clipped curve jumps where it
    leaves and re-enters the ROI; a "contiguous" sample across such a gap gives a tangent
    that is garbage.  We refuse a run whose steps differ by more than a factor 2.
    """
    lo, hi = max(lo, 0), min(hi, len(p) - 1)
    if hi - lo < 1:
        return ""
    steps = np.hypot(*np.diff(p[lo : hi + 1], axis=0).T)
    smallest, largest = float(steps.min()), float(steps.max())
    if smallest <= 0.0 or largest > 2.0 * smallest:
        return f"samples {lo}..{hi} are not one contiguous run (steps from {smallest:.3g} to {largest:.3g})"
    return ""


def _direction_noise_rad(points: np.ndarray, chord_mm: float) -> float:
    """RMS angle noise of a direction taken as a difference of two rounded samples."""
    eps_coord = np.finfo(float).eps * float(np.max(np.abs(points)))
    return math.sqrt(2.0) * eps_coord / chord_mm if chord_mm > 0 else math.inf


def _rounding_problem(bound: float, centre, ref_point, max_rel: float) -> str:
    dist = float(math.hypot(centre[0] - ref_point[0], centre[1] - ref_point[1]))
    if not (bound <= max_rel * dist):
        return (
            f"ill-conditioned: rounding of the samples alone moves the centre by about "
            f"{bound:.3g} (> {max_rel:g} of its distance {dist:.3g}); use samples further apart"
        )
    return ""


def _toward_centre(
    tm: np.ndarray, tn: np.ndarray, alpha: float, handedness: str, min_sin: float, local_turn: float = 0.0
):
    """Directions from P_m and P_n towards the centre, or a reason why there are none.

    ``tm``, ``tn`` are tangents pointing along the order of the samples.  Whether the
    samples run outwards or inwards follows from the way they turn (the sign of tm x tn,
    left = +) and the spiral's handedness: a counter-clockwise spiral (Eq. 1, y up) turns
    left as it grows.  Walking outwards, the centre lies at pi - alpha from the walking
    direction, on the side the curve turns to; walking inwards, at alpha.
    """
    um, un = _unit(tm), _unit(tn)
    s = _cross(um, un)
    if not abs(s) >= min_sin:
        return None, abs(s), (f"near-parallel lines: |sin angle| = {abs(s):.3g} < {min_sin:.3g}")
    # Which way the samples turn, from the local tangents (P_m and P_n may be more than
    # half a turn apart on a tight arm, so tm x tn alone can have the wrong sign).
    turn = 1.0 if (s if local_turn == 0.0 else local_turn) > 0 else -1.0
    outward = (turn > 0) == (handedness == "ccw")
    beta = turn * ((math.pi - alpha) if outward else alpha)
    return np.array([_rotate(um, beta), _rotate(un, beta)]), abs(s), ""


def _intersect(
    method: str,
    pts: np.ndarray,
    idx,
    dirs: np.ndarray,
    alpha_rad: float,
    min_sin: float,
    noise_rad: float,
    max_rounding_rel: float,
) -> CentreResult:
    """Intersection of the lines pts[0] + lam dirs[0] and pts[2] + mu dirs[1] (P_m, P_n).

    ``dirs`` point from P_m and P_n towards the centre; the intersection must lie ahead
    on both lines (lam > 0, mu > 0), else the lines meet on the wrong side.
    """
    um, un = dirs
    s = _cross(um, un)
    if not abs(s) >= min_sin:
        return _failure(
            method,
            f"near-parallel lines: |sin angle| = {abs(s):.3g} < {min_sin:.3g}",
            points_used=pts,
            indices=idx,
            directions=dirs,
            sin_angle=abs(s),
            alpha_rad=alpha_rad,
        )
    w = pts[2] - pts[0]
    lam = _cross(w, un) / s
    mu = _cross(w, um) / s
    centre = pts[0] + lam * um
    if not np.all(np.isfinite(centre)):
        return _failure(
            method,
            "intersection is not finite",
            points_used=pts,
            indices=idx,
            directions=dirs,
            sin_angle=abs(s),
            alpha_rad=alpha_rad,
        )
    # Turning line m by delta moves the intersection by lam delta / sin along line n.
    bound = noise_rad * math.hypot(lam, mu) / abs(s)
    why = _rounding_problem(bound, centre, pts[1], max_rounding_rel)
    if why:
        return _failure(
            method,
            why,
            points_used=pts,
            indices=idx,
            directions=dirs,
            sin_angle=abs(s),
            alpha_rad=alpha_rad,
            rounding_bound=bound,
        )
    if not (lam > 0 and mu > 0):
        return _failure(
            method,
            "the lines meet on the convex side of the curve (wrong "
            "handedness, or the samples do not turn like a spiral)",
            points_used=pts,
            indices=idx,
            directions=dirs,
            sin_angle=abs(s),
            alpha_rad=alpha_rad,
            rounding_bound=bound,
        )
    return CentreResult(
        method=method,
        centre=(float(centre[0]), float(centre[1])),
        success=True,
        message="intersection of the rotated tangents",
        iterations=0,
        points_used=pts,
        indices=tuple(idx),
        directions=dirs,
        sin_angle=abs(s),
        alpha_rad=alpha_rad,
        rounding_bound=bound,
    )


# -- method 1 ----------------------------------------------------------------------------
def method1_tangent_slope(
    points,
    roi_centre,
    *,
    alpha_rad: float,
    offset_points: int = 20,
    tangent: str = "forward",
    tangents=None,
    handedness: str = "ccw",
    min_sin: float = DEFAULT_MIN_SIN,
    max_rounding_rel: float = DEFAULT_MAX_ROUNDING_REL,
) -> CentreResult:
    """Method 1 (section 2.1): intersect the tangents at P_m and P_n, turned by alpha.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Spiral samples in order along the curve (Matlab frame, units).
    roi_centre : (float, float)
        The ROI centre P_c; P0 is the sample nearest to it.
    alpha_rad : float
        The spiral's constant angle arctan(1 / b) (Eq. 2), known in advance.
    offset_points : int
        P_m and P_n are this many samples before and after P0 (20 in the paper's example).
    tangent : {"forward", "backward", "central"}
        Which contiguous sample Eq. (3) differences with (see :func:`tangent_at`).
    tangents : array_like, shape (n, 2), optional
        Tangent vectors at the samples (e.g. exact ones) to use instead of Eq. (3).
    handedness : {"ccw", "cw"}
        "ccw": the spiral turns counter-clockwise as it grows outwards, as Eq. (1) in a
        y-up frame.  With the way the samples turn it decides whether they run outwards
        or inwards, hence the sense of the rotation by alpha.
    min_sin : float
        Near-parallel threshold on ``|sin|`` of the angle between the two rotated lines.
    max_rounding_rel : float
        Refuse (success=False) when the centre error that the rounding of the samples
        alone can cause (``rounding_bound``) exceeds this fraction of the distance from
        P0 to the centre (default 1e-3).

    Returns
    -------
    CentreResult
        O1; ``points_used`` = (P_m, P0, P_n).
    """
    p = _check_points(points)
    _check_xy("roi_centre", roi_centre)
    alpha = _check_alpha(alpha_rad)
    k = _check_int("offset_points", offset_points, 1)
    _check_choice("tangent", tangent, TANGENT_SCHEMES)
    _check_choice("handedness", handedness, ("ccw", "cw"))
    min_sin = _check_positive("min_sin", min_sin)
    max_rounding_rel = _check_positive("max_rounding_rel", max_rounding_rel)
    given = _check_tangents(tangents, p)
    idx, why = _select_mpn(p, roi_centre, k)
    if idx is None:
        return _failure("method1", why, alpha_rad=alpha)
    im, i0, i_n = idx
    pts = p[[im, i0, i_n]]
    why = _contiguity_problem(p, im - 1, i_n + 1)
    if why:
        return _failure("method1", why, points_used=pts, indices=idx, alpha_rad=alpha)
    tg, noise = _tangents(p, (im, i_n), tangent, given)
    if tg is None:
        return _failure("method1", noise, points_used=pts, indices=idx, alpha_rad=alpha)
    tm, tn = tg
    local_turn = _cross(p[i0] - p[i0 - 1], p[i0 + 1] - p[i0])
    dirs, sin_a, why = _toward_centre(tm, tn, alpha, handedness, min_sin, local_turn)
    if dirs is None:
        return _failure("method1", why, points_used=pts, indices=idx, sin_angle=sin_a, alpha_rad=alpha)
    return _intersect("method1", pts, idx, dirs, alpha, min_sin, noise, max_rounding_rel)


# -- method 2 ----------------------------------------------------------------------------
def _weights(n: int, weighting: str) -> np.ndarray:
    i = np.arange(1, n + 1, dtype=float)
    if weighting == "inverse":
        return 1.0 / i
    if weighting == "linear":
        return n + 1.0 - i
    return np.ones(n)


def _compensated_direction(
    p: np.ndarray, i: int, lines: int, window: str, weighting: str, average: str, reference: np.ndarray
) -> np.ndarray:
    """Weighted mean direction of the chords from P[i] to its neighbours (Eq. 4).

    Chord to P[i+j] (j = 1..lines forward, or P[i-j] backward) has weight w_j; the mean is
    normalised by the sum of the weights.  ``average="angle"`` averages the chords' angles
    measured from ``reference`` (so vertical lines are no problem); ``"slope"`` averages
    dy/dx as the paper prints it (unusable near vertical tangents).
    """
    w = _weights(lines, weighting)
    offs = []
    if window in ("forward", "both"):
        offs.append((np.arange(1, lines + 1), w))
    if window in ("backward", "both"):
        offs.append((-np.arange(1, lines + 1), w))
    j = np.concatenate([o for o, _ in offs])
    ww = np.concatenate([x for _, x in offs])
    chords = p[i + j] - p[i]
    # All chords point in the direction of increasing index.
    chords = chords * np.sign(j)[:, None]
    if average == "slope":
        with np.errstate(divide="ignore", invalid="ignore"):
            m = chords[:, 1] / chords[:, 0]
        m_bar = float(np.sum(ww * m) / np.sum(ww))
        v = np.array([1.0, m_bar]) * math.copysign(1.0, float(np.sum(chords[:, 0])))
        return v
    ang = np.arctan2(chords[:, 1], chords[:, 0]) - math.atan2(reference[1], reference[0])
    ang = (ang + math.pi) % (2.0 * math.pi) - math.pi
    a_bar = float(np.sum(ww * ang) / np.sum(ww)) + math.atan2(reference[1], reference[0])
    return np.array([math.cos(a_bar), math.sin(a_bar)])


def method2_compensated_slope(
    points,
    roi_centre,
    *,
    alpha_rad: float,
    offset_points: int = 20,
    lines: int = 60,
    window: str = "forward",
    weighting: str = "inverse",
    average: str = "angle",
    handedness: str = "ccw",
    min_sin: float = DEFAULT_MIN_SIN,
    max_rounding_rel: float = DEFAULT_MAX_ROUNDING_REL,
) -> CentreResult:
    """Method 2 (section 2.2): as method 1, with the tangent a weighted mean of chord slopes.

    At P_m (and P_n) the lines through P_m and its neighbours P_{m+j} are drawn and their
    slopes averaged with weights that fall with j, Eq. (4).  Eq. (4) as printed divides by
    n, the number of lines; that is not a mean unless the weights sum to n, so here the
    weighted mean is normalised by the SUM OF THE WEIGHTS, sum(w_j m_j) / sum(w_j).

    The paper says lines are drawn to "adjacent points at both sides", 100 lines in one
    example, 60 slopes in another, with more weight for closer points.  A window on both
    sides cancels the chords' bias to second order and would make method 2 far better than
    method 1, the opposite of Table 2.  The defaults, one-sided ``window="forward"``,
    ``lines=60`` and weights w_j = 1 / j, give a bias of sum(w_j j) / sum(w_j) = 60 / H_60
    = 12.8 times method 1's, against the ratio of about 11 in Table 2.

    Parameters
    ----------
    points, roi_centre, alpha_rad, offset_points, handedness, min_sin, max_rounding_rel
        As :func:`method1_tangent_slope`.
    lines : int
        Number of chords per side (n in Eq. 4).
    window : {"forward", "backward", "both"}
        Which neighbours the chords go to.
    weighting : {"inverse", "linear", "uniform"}
        w_j = 1 / j, n + 1 - j, or 1.
    average : {"angle", "slope"}
        Average the chords' angles (default, equal to the slope average to first order
        and safe for vertical lines) or their slopes dy/dx as printed.

    Returns
    -------
    CentreResult
        O2; ``points_used`` = (P_m, P0, P_n).
    """
    p = _check_points(points)
    _check_xy("roi_centre", roi_centre)
    alpha = _check_alpha(alpha_rad)
    k = _check_int("offset_points", offset_points, 1)
    n_lines = _check_int("lines", lines, 1)
    _check_choice("window", window, WINDOW_SIDES)
    _check_choice("weighting", weighting, WEIGHTINGS)
    _check_choice("average", average, AVERAGES)
    _check_choice("handedness", handedness, ("ccw", "cw"))
    min_sin = _check_positive("min_sin", min_sin)
    max_rounding_rel = _check_positive("max_rounding_rel", max_rounding_rel)
    idx, why = _select_mpn(p, roi_centre, k)
    if idx is None:
        return _failure("method2", why, alpha_rad=alpha)
    im, i0, i_n = idx
    pts = p[[im, i0, i_n]]
    lo = im - (n_lines if window != "forward" else 0)
    hi = i_n + (n_lines if window != "backward" else 0)
    if lo < 0 or hi >= len(p):
        return _failure(
            "method2",
            f"the {window} window of {n_lines} lines at P_m or P_n runs past the samples given",
            points_used=pts,
            indices=idx,
            alpha_rad=alpha,
        )
    why = _contiguity_problem(p, lo, hi)
    if why:
        return _failure("method2", why, points_used=pts, indices=idx, alpha_rad=alpha)
    ref_m, ref_n = p[im + 1] - p[im - 1 if im > 0 else im], p[i_n + 1] - p[i_n - 1]
    tm = _compensated_direction(p, im, n_lines, window, weighting, average, ref_m)
    tn = _compensated_direction(p, i_n, n_lines, window, weighting, average, ref_n)
    if not (np.all(np.isfinite(tm)) and np.all(np.isfinite(tn))):
        return _failure(
            "method2",
            "a mean slope is not finite (vertical chords: use average='angle')",
            points_used=pts,
            indices=idx,
            alpha_rad=alpha,
        )
    local_turn = _cross(p[i0] - p[i0 - 1], p[i0 + 1] - p[i0])
    dirs, sin_a, why = _toward_centre(tm, tn, alpha, handedness, min_sin, local_turn)
    if dirs is None:
        return _failure("method2", why, points_used=pts, indices=idx, sin_angle=sin_a, alpha_rad=alpha)
    noise = _direction_noise_rad(pts, float(min(np.hypot(*(p[im + 1] - p[im])), np.hypot(*(p[i_n + 1] - p[i_n])))))
    return _intersect("method2", pts, idx, dirs, alpha, min_sin, noise, max_rounding_rel)


# -- method 3 ----------------------------------------------------------------------------
def circumcentre(p1, p2, p3) -> np.ndarray | None:
    """Centre of the circle through three points, or None when they are collinear.

    Parameters
    ----------
    p1, p2, p3 : array_like (2,)
        The points (any one unit of length).

    Returns
    -------
    ndarray (2,) or None
        The centre, in the points' unit.
    """
    a, b, c = (np.asarray(v, dtype=float) for v in (p1, p2, p3))
    bx, by = b - a
    cx, cy = c - a
    den = 2.0 * (bx * cy - by * cx)
    if den == 0.0:
        return None
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    return a + np.array([(cy * b2 - by * c2) / den, (bx * c2 - cx * b2) / den])


def _signed_angle(u: np.ndarray, v: np.ndarray) -> float:
    return math.atan2(_cross(u, v), float(np.dot(u, v)))


def spiral_start(pts: np.ndarray, t_hat: np.ndarray):
    """A parameter-free start for system (8) from the three points and their tangents.

    For a log spiral the radius of curvature is R = r sqrt(1 + b^2) and grows along the
    curve as dR/ds = b.  R at the two half-way points follows from the turn of the
    tangents, R = chord / angle; their difference over the distance gives b, hence alpha
    and r at P2, hence the centre.  Its error is of the order of the tangents' own error,
    against about b r for the circumcentre, whose Newton basin is too small when the
    points are close (the Jacobian of (8) degenerates like their spread).

    Parameters
    ----------
    pts : ndarray (3, 2)
        The three points in order along the curve, Matlab units.
    t_hat : ndarray (3, 2)
        Their unit tangents.

    Returns
    -------
    ndarray (2,) or None
        The start centre, Matlab units; None when the tangents do not turn.
    """
    th12, th23 = _signed_angle(t_hat[0], t_hat[1]), _signed_angle(t_hat[1], t_hat[2])
    l12 = float(math.hypot(*(pts[1] - pts[0])))
    l23 = float(math.hypot(*(pts[2] - pts[1])))
    if th12 == 0.0 or th23 == 0.0 or (th12 > 0) != (th23 > 0):
        return None
    r12, r23 = l12 / abs(th12), l23 / abs(th23)
    slope = (r23 - r12) / (0.5 * (l12 + l23))
    b = abs(slope)
    if not (math.isfinite(b) and b > 0):
        return None
    alpha = math.atan(1.0 / b)
    r2 = 0.5 * (r12 + r23) / math.hypot(1.0, b)
    turn = 1.0 if th12 > 0 else -1.0
    beta = turn * ((math.pi - alpha) if slope > 0 else alpha)
    c = pts[1] + r2 * _rotate(t_hat[1], beta)
    return c if np.all(np.isfinite(c)) else None


def _system8(c: np.ndarray, pts: np.ndarray, t_hat: np.ndarray):
    """F(c) of system (8) and its Jacobian.

    g_i(c) = <c - P_i, T_i> / (``|c - P_i|`` ``|T_i|``) is the cosine of the angle at P_i;
    F = (g_1 - g_2, g_2 - g_3).  dg_i/dc = (T^_i - g_i e_i) / rho_i with e_i the unit
    vector from P_i to c and rho_i the distance.
    """
    v = c[None, :] - pts
    rho = np.hypot(v[:, 0], v[:, 1])
    e = v / rho[:, None]
    g = np.sum(e * t_hat, axis=1)
    grad = (t_hat - g[:, None] * e) / rho[:, None]
    f = np.array([g[0] - g[1], g[1] - g[2]])
    jac = np.array([grad[0] - grad[1], grad[1] - grad[2]])
    return f, jac, g, rho


def method3_general_system(
    points,
    roi_centre,
    *,
    offset_points: int = 20,
    tangent: str = "forward",
    tangents=None,
    start=None,
    max_iterations: int = 50,
    xtol: float = 1e-13,
    ftol: float = 1e-15,
    min_sin: float = DEFAULT_MIN_SIN,
    max_rounding_rel: float = DEFAULT_MAX_ROUNDING_REL,
) -> CentreResult:
    """Method 3 (section 2.5): solve system (8) for the centre by damped Newton-Raphson.

    The three points are P1 = P_m, P2 = P0, P3 = P_n of method 1 (the paper does not say
    which three; these make the methods comparable), with tangents T_i approximated by
    Eq. (3).  The unknowns are the centre only: no spiral parameter is needed, and the
    constant angle comes out at the solution (``alpha_rad`` of the result).

    Start point (the paper gives none): :func:`spiral_start`, the centre implied by the
    change of the radius of curvature between the three points (no spiral parameter
    needed); the circumcentre of P1, P2, P3 if the tangents do not turn consistently.
    Damping: a full Newton step is halved (up to 30 times) until max ``|F|``
    decreases.  Convergence: the step is below ``xtol`` times (1 + the distance to P2), or
    max ``|F|`` <= ``ftol``.

    Failure (``success=False``) when T1 and T3 are near-parallel (``|T1 x T3|`` < ``min_sin``),
    when the Jacobian is singular, when no damped step decreases ``|F|``, after
    ``max_iterations`` without convergence, or when the solution lies on the convex side
    of the curve (where no spiral centre can be).

    Parameters
    ----------
    points, roi_centre, offset_points, tangent, tangents, min_sin, max_rounding_rel
        As :func:`method1_tangent_slope`.
    start : (float, float), optional
        Newton start point instead of the circumcentre.
    max_iterations : int
    xtol, ftol : float
        Convergence tolerances (relative step, absolute residual).

    Returns
    -------
    CentreResult
        O3; ``iterations`` Newton steps, ``residual`` max ``|F|`` at the centre.
    """
    p = _check_points(points)
    _check_xy("roi_centre", roi_centre)
    k = _check_int("offset_points", offset_points, 1)
    _check_choice("tangent", tangent, TANGENT_SCHEMES)
    max_it = _check_int("max_iterations", max_iterations, 1)
    xtol = _check_positive("xtol", xtol)
    ftol = _check_positive("ftol", ftol)
    min_sin = _check_positive("min_sin", min_sin)
    max_rounding_rel = _check_positive("max_rounding_rel", max_rounding_rel)
    if start is not None:
        start = _check_xy("start", start)
    given = _check_tangents(tangents, p)
    idx, why = _select_mpn(p, roi_centre, k)
    if idx is None:
        return _failure("method3", why)
    pts = p[list(idx)]
    why = _contiguity_problem(p, idx[0] - 1, idx[2] + 1)
    if why:
        return _failure("method3", why, points_used=pts, indices=idx)
    tans, noise = _tangents(p, idx, tangent, given)
    if tans is None:
        return _failure("method3", noise, points_used=pts, indices=idx)
    t_hat = np.array([_unit(t) for t in tans])
    s13 = _cross(t_hat[0], t_hat[2])
    if not abs(s13) >= min_sin:
        return _failure(
            "method3",
            f"near-parallel tangents: |sin angle(T1, T3)| = {abs(s13):.3g} < {min_sin:.3g}",
            points_used=pts,
            indices=idx,
            directions=t_hat,
            sin_angle=abs(s13),
        )
    if start is not None:
        c = start.copy()
    else:
        c = spiral_start(pts, t_hat)
        if c is None:
            c = circumcentre(*pts)
    if c is None:
        return _failure(
            "method3",
            "the three points are collinear: no start point",
            points_used=pts,
            indices=idx,
            directions=t_hat,
            sin_angle=abs(s13),
        )
    scale = float(np.hypot(*(c - pts[1]))) + 1.0

    def fail(msg, it, res):
        return _failure(
            "method3",
            msg,
            points_used=pts,
            indices=idx,
            directions=t_hat,
            sin_angle=abs(s13),
            iterations=it,
            residual=res,
        )

    f, jac, g, rho = _system8(c, pts, t_hat)
    phi = float(f @ f)
    converged = math.sqrt(phi) <= ftol
    it = 0
    while not converged and it < max_it:
        it += 1
        det = jac[0, 0] * jac[1, 1] - jac[0, 1] * jac[1, 0]
        if not (math.isfinite(det) and det != 0.0):
            return fail("singular Jacobian of system (8)", it, math.sqrt(phi))
        step = -np.array([jac[1, 1] * f[0] - jac[0, 1] * f[1], -jac[1, 0] * f[0] + jac[0, 0] * f[1]]) / det
        # Damping: halve the Newton step until |F|^2 falls by the Armijo fraction.
        lam, accepted = 1.0, False
        while lam >= 2.0**-40:
            c_new = c + lam * step
            f_new, jac_new, g_new, rho_new = _system8(c_new, pts, t_hat)
            phi_new = float(f_new @ f_new)
            if np.all(rho_new > 0) and phi_new <= (1.0 - 1e-4 * lam) * phi:
                accepted = True
                break
            lam *= 0.5
        step_len = float(math.hypot(step[0], step[1]))
        if not accepted:
            # No step lowers |F|: at the rounding floor when the full step is negligible.
            if step_len <= 1e3 * xtol * scale:
                converged = True
                break
            return fail(
                f"no damped Newton step decreases |F| (|F| = {math.sqrt(phi):.3g}, step {step_len:.3g})",
                it,
                math.sqrt(phi),
            )
        c, f, jac, g, rho, phi = c_new, f_new, jac_new, g_new, rho_new, phi_new
        converged = (lam == 1.0 and step_len <= xtol * scale) or math.sqrt(phi) <= ftol
    fnorm = math.sqrt(phi)
    if not converged:
        return fail(f"Newton-Raphson did not converge in {max_it} iterations (|F| = {fnorm:.3g})", it, fnorm)
    if not np.all(np.isfinite(c)):
        return fail("Newton-Raphson left the finite numbers", it, fnorm)
    # A spiral's centre is on the concave side at every point: the side T turns towards.
    turn = math.copysign(1.0, s13)
    if any(turn * _cross(t_hat[i], c - pts[i]) <= 0 for i in range(3)):
        return fail("the solution lies on the convex side of the curve (a spurious root)", it, fnorm)
    # Rounding floor: a tangent turned by delta_i changes g_i by (T_i x e_i) delta_i, so
    # dc = -J^-1 dF/dtheta delta; RMS over independent delta_i of the given noise.
    e = (c[None, :] - pts) / rho[:, None]
    sens = np.array([_cross(t_hat[i], e[i]) for i in range(3)])
    dfdth = np.array([[sens[0], -sens[1], 0.0], [0.0, sens[1], -sens[2]]])
    try:
        bound = noise * float(np.linalg.norm(np.linalg.solve(jac, dfdth)))
    except np.linalg.LinAlgError:
        bound = math.inf
    why = _rounding_problem(bound, c, pts[1], max_rounding_rel)
    if why:
        return _failure(
            "method3",
            why,
            points_used=pts,
            indices=idx,
            directions=t_hat,
            sin_angle=abs(s13),
            iterations=it,
            residual=fnorm,
            rounding_bound=bound,
        )
    # The angle between the line to the centre and the tangent line (acute, as Eq. 2's
    # arctan(1/b)); which way the tangent points does not matter.
    alpha = math.acos(min(1.0, abs(float(np.mean(g)))))
    return CentreResult(
        method="method3",
        centre=(float(c[0]), float(c[1])),
        success=True,
        message=f"Newton-Raphson converged in {it} iterations",
        iterations=it,
        points_used=pts,
        indices=tuple(idx),
        directions=t_hat,
        sin_angle=abs(s13),
        alpha_rad=alpha,
        residual=fnorm,
        rounding_bound=bound,
    )
