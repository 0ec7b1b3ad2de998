"""The camera pose from point correspondences under the rig's orthographic model.

The rig's camera looks at the screen face on through a telecentric-like (orthographic)
model, so screen points S and camera points (u, v) are related by the pose convention of
:mod:`spiralpos.pose`:

    S = (x, y) + s R(theta) (u - W/2, v - H/2).

With a = s cos(theta), b = s sin(theta) this is linear in (x, y, a, b):

    X = x + a du - b dv,    Y = y + b du + a dv,    du = u - W/2, dv = v - H/2,

a 4-parameter similarity solved by linear least squares.  The 6-parameter affine model
(X = x + A du, A any 2 x 2) is offered too, for views that are not quite square-on; its
(x, y) is read directly, theta and s from the similarity closest to A.

Outliers (a mis-decoded corner, a corner pulled by a neighbour) are removed by iterated
refits: points whose residual exceeds ``max(k * 1.4826 MAD, floor_px)`` are dropped until
none is, or too few remain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

__all__ = ["PoseFit", "fit_pose", "FIT_MODELS"]

FIT_MODELS = ("similarity", "affine")


@dataclass(frozen=True)
class PoseFit:
    """Result of :func:`fit_pose`.

    Attributes
    ----------
    success : bool
    reason : str
        Empty on success, else why there is no pose.
    x_mm, y_mm, theta_rad, scale_mm_per_px : float
        The pose (NaN without success).  theta is in (-pi, pi].
    n_points, n_used : int
        Correspondences given, and kept after outlier rejection.
    rms_residual_px : float
        RMS distance between the measured and the fitted camera points of the kept
        points, camera px (NaN without success).
    affine : tuple or None
        The fitted 2 x 2 matrix (mm per px) for ``model="affine"``, else None.
    """

    success: bool
    reason: str
    x_mm: float
    y_mm: float
    theta_rad: float
    scale_mm_per_px: float
    n_points: int
    n_used: int
    rms_residual_px: float
    affine: tuple | None = None


def _failure(reason: str, n: int, n_used: int = 0) -> PoseFit:
    nan = math.nan
    return PoseFit(False, reason, nan, nan, nan, nan, n, n_used, nan, None)


def _solve(screen: np.ndarray, du: np.ndarray, dv: np.ndarray, model: str):
    """Least-squares parameters and the 2 x 2 matrix; None when the points are degenerate."""
    n = len(du)
    one, zero = np.ones(n), np.zeros(n)
    if model == "similarity":
        # unknowns x, y, a, b
        m = np.block(
            [
                [one[:, None], zero[:, None], du[:, None], -dv[:, None]],
                [zero[:, None], one[:, None], dv[:, None], du[:, None]],
            ]
        )
    else:
        # unknowns x, y, A11, A12, A21, A22
        m = np.block(
            [
                [one[:, None], zero[:, None], du[:, None], dv[:, None], zero[:, None], zero[:, None]],
                [zero[:, None], one[:, None], zero[:, None], zero[:, None], du[:, None], dv[:, None]],
            ]
        )
    rhs = np.concatenate([screen[:, 0], screen[:, 1]])
    # centre and scale the columns so that the rank test means something
    norm = np.sqrt((m * m).sum(axis=0))
    if np.any(norm == 0):
        return None
    sol, _, rank, sv = np.linalg.lstsq(m / norm, rhs, rcond=None)
    if rank < m.shape[1] or sv[-1] < 1e-9 * sv[0]:
        return None
    p = sol / norm
    if model == "similarity":
        x, y, a, b = p
        mat = np.array([[a, -b], [b, a]])
    else:
        x, y = p[:2]
        mat = p[2:].reshape(2, 2)
    return x, y, mat


def fit_pose(
    screen_mm,
    image_px,
    frame_shape_hw,
    *,
    model: str = "similarity",
    reject_k: float = 4.0,
    reject_floor_px: float = 0.5,
    min_points: int = 3,
) -> PoseFit:
    """Fit the camera pose to correspondences of screen points and camera points.

    Parameters
    ----------
    screen_mm : (n, 2) array
        Screen points (x, y), mm.
    image_px : (n, 2) array
        Where they are seen, camera px (u, v), in the project's convention (pixel centres
        at half-integers).
    frame_shape_hw : (int, int)
        Frame height and width, px.
    model : str
        ``"similarity"`` (the rig's model: x, y, theta, s) or ``"affine"``.
    reject_k, reject_floor_px : float
        Outlier threshold: residual above ``max(reject_k * 1.4826 MAD, reject_floor_px)``.
        ``reject_k = inf`` keeps every point.
    min_points : int
        Fewer kept points than this (at least 2 for the similarity, 3 for the affine
        model) is a failure.

    Returns
    -------
    PoseFit
        Never raises on a poorly posed problem (too few or collinear points).
    """
    if model not in FIT_MODELS:
        raise ConfigError("fit.model", model, f"one of {', '.join(FIT_MODELS)}")
    need = 2 if model == "similarity" else 3
    if not isinstance(min_points, (int, np.integer)) or min_points < need:
        raise ConfigError("fit.min_points", min_points, f"an integer >= {need} for the {model} model")
    if not (reject_k > 0 and reject_floor_px >= 0):
        raise ConfigError("fit.reject_k", (reject_k, reject_floor_px), "reject_k > 0 and reject_floor_px >= 0")
    s = np.asarray(screen_mm, float).reshape(-1, 2)
    q = np.asarray(image_px, float).reshape(-1, 2)
    if len(s) != len(q):
        raise ConfigError("fit.image_px", f"{len(q)} points", f"as many as screen_mm ({len(s)})")
    n = len(s)
    ok = np.all(np.isfinite(s), axis=1) & np.all(np.isfinite(q), axis=1)
    h, w = frame_shape_hw
    du_all = q[:, 0] - w / 2.0
    dv_all = q[:, 1] - h / 2.0
    keep = ok.copy()
    # extreme inputs may overflow; the result is checked for finiteness below
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for _ in range(20):
            if keep.sum() < min_points:
                return _failure(
                    f"{int(keep.sum())} usable point(s) (after outlier rejection), need {min_points}",
                    n,
                    int(keep.sum()),
                )
            sol = _solve(s[keep], du_all[keep], dv_all[keep], model)
            if sol is None:
                return _failure("the points are degenerate (coincident or collinear)", n, int(keep.sum()))
            x, y, mat = sol
            det = float(np.linalg.det(mat))
            if not (math.isfinite(det) and det != 0):
                return _failure("the fitted map is singular", n, int(keep.sum()))
            # residuals in camera px: the screen points mapped back through the inverse
            pred = (s - (x, y)) @ np.linalg.inv(mat).T
            res = np.hypot(pred[:, 0] - du_all, pred[:, 1] - dv_all)
            res[~ok] = np.inf
            r_kept = res[keep]
            mad = float(np.median(np.abs(r_kept - np.median(r_kept))))
            thr = max(reject_k * 1.4826 * mad, reject_floor_px) if math.isfinite(reject_k) else math.inf
            new_keep = ok & (res <= thr)
            if np.array_equal(new_keep, keep):
                break
            keep = new_keep
        else:
            return _failure("outlier rejection did not settle", n, int(keep.sum()))
    if det < 0:
        return _failure("the fitted map is mirrored: the view can not be of this screen", n, int(keep.sum()))
    a = 0.5 * (mat[0, 0] + mat[1, 1])
    b = 0.5 * (mat[1, 0] - mat[0, 1])
    theta = math.atan2(b, a)
    scale = math.hypot(a, b) if model == "similarity" else math.sqrt(det)
    rms = float(np.sqrt(np.mean(res[keep] ** 2)))
    if not all(math.isfinite(v) for v in (x, y, theta, scale, rms)):
        return _failure("the fit overflowed (coordinates out of range)", n, int(keep.sum()))
    return PoseFit(
        True,
        "",
        float(x),
        float(y),
        theta,
        float(scale),
        n,
        int(keep.sum()),
        rms,
        None if model == "similarity" else tuple(map(tuple, mat.tolist())),
    )
