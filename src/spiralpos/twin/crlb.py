"""Cramer-Rao bound of the camera pose for one twin view.

For independent pixels with expected values mu_k(phi) (DN) and noise variances
sigma_k^2 (DN^2, from the sensor's photon transfer relation), the Fisher information of
the pose parameters phi is

    J = sum_k g_k g_k^T / sigma_k^2,    g_k = d mu_k / d phi,

and any unbiased estimator has cov >= J^-1, so sigma_i >= sqrt((J^-1)_ii).  This is the
Gaussian-noise form; the exact Poisson-Gaussian information adds
(1/2) sum_k (d sigma_k^2 / d phi)(...)^T / sigma_k^4, which relative to the first term is
about 1 / (2 n_e) per pixel (n_e the electrons in it, ~1e-4 here) and is left out.
The derivatives g are central differences of the twin's noise-free frame (which is
smooth in the pose because the blur is applied analytically); the steps default to
1/100 of a camera pixel at the frame's corner (derivation in docs/twin.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ConfigError
from ..pose import Pose

__all__ = ["crlb", "CRLBResult", "invert_fisher", "POSE_PARAMETERS", "NUISANCE_PARAMETERS"]

POSE_PARAMETERS = ("x_mm", "y_mm", "theta_rad", "scale_mm_per_px")
# photometric nuisance parameters an estimator may have to fit too: a relative exposure
# factor (1 = the twin's exposure) and the frame's dark offset, DN
NUISANCE_PARAMETERS = ("brightness", "offset_dn")


@dataclass(frozen=True)
class CRLBResult:
    """The bound for one view.

    Attributes
    ----------
    status : str
        ``"ok"``, or ``"singular"`` when the view does not determine every parameter
        (for example a view off the screen); then the sigmas are inf.
    message : str
        Why, when not ok.
    parameters : tuple of str
        The parameters, in the order of ``fisher``'s rows.
    sigma : dict
        Lower bound on the standard deviation of each parameter, in its unit
        (mm, rad, mm per px).
    fisher : ndarray
        Fisher information matrix J (units 1 / (unit_i unit_j)).
    covariance : ndarray
        J^-1 (inf where singular).
    pose : Pose
        The view.
    steps : dict
        Finite-difference step per parameter.
    """

    status: str
    message: str
    parameters: tuple[str, ...]
    sigma: dict
    fisher: np.ndarray = field(repr=False)
    covariance: np.ndarray = field(repr=False)
    pose: Pose
    steps: dict = field(repr=False)

    @property
    def success(self) -> bool:
        return self.status == "ok"

    def __getattr__(self, name):
        # sigma_x_mm, sigma_theta_rad, ... as attributes
        if name.startswith("sigma_") and name[6:] in self.__dict__.get("sigma", {}):
            return self.sigma[name[6:]]
        raise AttributeError(name)

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "message": self.message,
            "parameters": list(self.parameters),
            "sigma": dict(self.sigma),
            "fisher": self.fisher.tolist(),
            "pose": self.pose.to_dict(),
        }


def default_steps(twin, pose: Pose) -> dict:
    """Central-difference steps: 1/100 camera pixel of displacement at the frame corner."""
    corner_px = twin.camera.half_diagonal_px
    return {
        "x_mm": 0.01 * pose.scale_mm_per_px,
        "y_mm": 0.01 * pose.scale_mm_per_px,
        "theta_rad": 0.01 / corner_px,
        "scale_mm_per_px": 0.01 * pose.scale_mm_per_px / corner_px,
    }


def invert_fisher(fisher: np.ndarray, *, max_condition: float = 1e12) -> np.ndarray | None:
    """The inverse of a Fisher matrix, or None when it is singular.

    Singular is judged on the matrix scaled to unit diagonal (the parameters' correlation
    structure), not on the raw matrix: its entries carry the parameters' units (mm^-2 for
    a position known to 1e-7 mm, one for a relative brightness), so the raw condition
    number of a perfectly determined pose easily exceeds 1e14 on a high-resolution camera.

    Parameters
    ----------
    fisher : ndarray (n, n)
        The Fisher information, in the inverse squares of the parameters' units.
    max_condition : float
        The largest condition number of the unit-diagonal matrix that counts as regular.

    Returns
    -------
    ndarray (n, n) or None
        The covariance (the Cramer-Rao bound), in the parameters' units squared; None when
        the matrix is singular or not finite.
    """
    f = np.asarray(fisher, float)
    d = np.diag(f)
    if not (np.all(np.isfinite(f)) and np.all(d > 0)):
        return None
    s = 1.0 / np.sqrt(d)
    corr = f * np.outer(s, s)
    try:
        if not np.linalg.cond(corr) <= max_condition:
            return None
        cov = np.linalg.inv(corr) * np.outer(s, s)
    except np.linalg.LinAlgError:
        return None
    if not (np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0)):
        return None
    return cov


def crlb(twin, pose: Pose, *, parameters=("x_mm", "y_mm", "theta_rad"), steps: dict | None = None) -> CRLBResult:
    """Cramer-Rao bound on the pose from one frame of ``twin`` at ``pose``.

    Parameters
    ----------
    twin : Twin
        The rig (its sensor gives the noise model).
    pose : Pose
        The true pose.
    parameters : sequence of str
        Any of ``x_mm``, ``y_mm``, ``theta_rad``, ``scale_mm_per_px``, and the photometric
        nuisance parameters ``brightness`` (relative exposure, unitless) and ``offset_dn``
        (the dark offset, DN): an estimator that must fit those too can do no better than
        the bound computed with them.  Note that the spiral alone can not tell scale from
        rotation; the LCD lattice in the frame can.
    steps : dict, optional
        Finite-difference step per parameter (defaults: :func:`default_steps`).

    Returns
    -------
    CRLBResult
    """
    if not isinstance(pose, Pose):
        raise ConfigError("pose", type(pose).__name__, "a spiralpos.pose.Pose")
    params = tuple(parameters)
    known = POSE_PARAMETERS + NUISANCE_PARAMETERS
    if not params or len(set(params)) != len(params) or any(p not in known for p in params):
        raise ConfigError("parameters", parameters, f"distinct names from {', '.join(known)}")
    st = default_steps(twin, pose)
    if steps:
        for k, v in steps.items():
            if k not in POSE_PARAMETERS or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"steps[{k!r}]", v, "a finite step > 0 for a pose parameter")
        st.update(steps)
    sen = twin.sensor
    photons = twin.photons(pose)
    var = sen.variance_dn2(photons).ravel()
    grads = []
    for p in params:
        if p == "brightness":
            h = 1e-4
            g = (sen.expected_dn(photons * (1 + h)) - sen.expected_dn(photons * (1 - h))) / (2 * h)
        elif p == "offset_dn":
            mu = sen.expected_dn(photons)
            g = ((mu > 0) & (mu < sen.max_dn)).astype(float)  # clipped pixels do not move
        else:
            h = st[p]
            up = twin.expected(replace(pose, **{p: getattr(pose, p) + h}))
            dn = twin.expected(replace(pose, **{p: getattr(pose, p) - h}))
            g = (up - dn) / (2.0 * h)
        grads.append(np.asarray(g, float).ravel())
    g = np.array(grads)
    fisher = (g / var) @ g.T
    n = len(params)
    status, message = "ok", ""
    cov = invert_fisher(fisher)
    if cov is None:
        status = "singular"
        message = "the view does not determine every parameter (Fisher matrix singular)"
        cov = np.full((n, n), np.inf)
    sig = np.sqrt(np.diag(cov))
    return CRLBResult(
        status=status,
        message=message,
        parameters=params,
        sigma={p: float(s) for p, s in zip(params, sig)},
        fisher=fisher,
        covariance=cov,
        pose=pose,
        steps={p: st[p] for p in params if p in st},
    )
