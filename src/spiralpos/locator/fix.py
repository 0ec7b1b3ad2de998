"""The frozen result of one fix."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..pose import Pose

__all__ = ["Fix", "Diagnostics", "STATUSES"]

STATUSES = ("ok", "no_fix")
PARAMETERS = ("x_mm", "y_mm", "theta_rad", "scale_mm_per_px")


@dataclass(frozen=True)
class Diagnostics:
    """What the stages saw; for reports, integrity and tuning.

    Attributes
    ----------
    edge_points : int
        Edge points from the front end.
    arms_used : int
        Distinct arm windings the coarse fit's inliers lie on.
    spiral_rms_um : float
        Robust RMS of the coarse fit's residuals, micrometres.
    spiral_inlier_fraction : float
        Fraction of edge points the coarse fit explains.
    spiral_ambiguity : float
        Cost of the best rival solution over the chosen one (>= 1; large is clear).
    lattice_contrast : float
        Lattice fundamental amplitude over the mean level (0: no lattice).
    lattice_snr : float
        Lattice peak over its noise floor (amplitude ratio).
    lattice_non_square_ppm : tuple of float
        How far the lattice's image is from square, (anisotropy, shear), ppm
        (:func:`~spiralpos.locator.lattice.non_square_ppm`; NaN: no lattice).
    readout_motion_px : tuple of float
        How far the image of the screen moved from the first row's readout to the last's,
        (u, v) px, for a camera with ``rolling_shutter`` in camera.json
        (:mod:`~spiralpos.locator.lattice.readout`; NaN otherwise, or without a lattice).
    readout_corrected : bool
        The fix models that motion (True), or its reading was within what still views read
        and the fix is the square lattice's, the reading's effect in its sigma (False).
    readout_speed_change_px : tuple of float
        A corrected fix's reading of how the image's speed changed during the readout: A H^2,
        (u, v) px, how much farther the image would have moved over the readout at the last
        row's speed than at the first's (:func:`~spiralpos.locator.lattice.readout.with_acceleration`).
    readout_accel_corrected : bool
        The fix was moved to the centre row's pose for that change (beyond what still views
        read), else its possible effect is in the sigma.
    lattice_bend_ppm : float
        The lattice's scale in the frame's central quarter over the whole frame's, minus 1,
        ppm (:func:`~spiralpos.locator.lattice.lens.lattice_bend`): a lens not in camera.json
        shows here (NaN when not measured: the lens is modelled, or no lattice).
    lattice_keystone_ppm : tuple of float
        How much the lattice's scale changes from the frame's left edge to its right and
        from its top to its bottom, less what camera.json's lens and tilt make of that,
        ppm (:attr:`~spiralpos.locator.lattice.LatticeFine.scale_gradient_per_px`, from the
        curvature of the lattice's phase): a tilt that changed since the calibration shows
        here (NaN when not measured: no lattice, or no lit weight).
    coarse_minus_fine_um : tuple of float
        Coarse (spiral) position minus final position, micrometres (x, y).
    marker_in_view : bool
        The central marker disk overlaps the view at the fitted pose (False without a fit).
    mask_agreement : float
        Fraction of decisive pixels where the fitted model predicts the observed ink.
    polish : str
        What the image-model polish did ("" when the camera has no screen response).
    polish_chi2_reduced : float
        Its weighted residual per pixel (1 for a perfect model; NaN without a polish).
    saturated_fraction : float
        Fraction of the frame's pixels at the sensor's top code
        (:func:`~spiralpos.locator.frontend.saturated_fraction`; NaN: not measured).
    tracked : bool
        Located from the prior (False for a cold fix, a tracking frame that had to start
        cold included).
    timings_ms : tuple of (str, float)
        Time per stage, milliseconds.
    """

    edge_points: int = 0
    arms_used: int = 0
    spiral_rms_um: float = math.nan
    spiral_inlier_fraction: float = math.nan
    spiral_ambiguity: float = math.nan
    lattice_contrast: float = 0.0
    lattice_snr: float = 0.0
    lattice_bend_ppm: float = math.nan
    lattice_non_square_ppm: tuple[float, float] = (math.nan, math.nan)
    lattice_keystone_ppm: tuple[float, float] = (math.nan, math.nan)
    readout_motion_px: tuple[float, float] = (math.nan, math.nan)
    readout_corrected: bool = False
    readout_speed_change_px: tuple[float, float] = (math.nan, math.nan)
    readout_accel_corrected: bool = False
    coarse_minus_fine_um: tuple[float, float] = (math.nan, math.nan)
    marker_in_view: bool = False
    mask_agreement: float = math.nan
    polish: str = ""
    polish_chi2_reduced: float = math.nan
    saturated_fraction: float = math.nan
    tracked: bool = False
    timings_ms: tuple[tuple[str, float], ...] = ()

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["timings_ms"] = dict(self.timings_ms)
        d["coarse_minus_fine_um"] = list(self.coarse_minus_fine_um)
        d["lattice_non_square_ppm"] = list(self.lattice_non_square_ppm)
        d["lattice_keystone_ppm"] = list(self.lattice_keystone_ppm)
        d["readout_motion_px"] = list(self.readout_motion_px)
        d["readout_speed_change_px"] = list(self.readout_speed_change_px)
        return d


@dataclass(frozen=True)
class Fix:
    """One camera frame located on the screen.

    Attributes
    ----------
    status : str
        ``"ok"`` or ``"no_fix"``.
    reason : str
        Why there is no fix (empty when ok).
    x_mm, y_mm : float
        Screen point at the frame centre, mm (NaN without a fix).
    theta_rad : float
        Camera rotation (camera u axis to screen x axis), rad, in [-pi, pi).
    scale_mm_per_px : float
        Object-space size of one camera pixel, mm.
    covariance : ndarray (4, 4)
        Covariance of (x_mm, y_mm, theta_rad, scale_mm_per_px).
    method : str
        Estimator used (``production``, ``spiral-only``, ``paper1`` ...).
    source : str
        Where the fine figures come from: ``"model"`` (the polish), ``"lattice"`` or
        ``"spiral"``.
    diagnostics : Diagnostics
    """

    status: str
    reason: str = ""
    x_mm: float = math.nan
    y_mm: float = math.nan
    theta_rad: float = math.nan
    scale_mm_per_px: float = math.nan
    covariance: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan), repr=False)
    method: str = "production"
    source: str = ""
    diagnostics: Diagnostics = field(default_factory=Diagnostics, repr=False)

    def __post_init__(self):
        cov = np.array(self.covariance, dtype=float).reshape(4, 4)
        cov.setflags(write=False)
        object.__setattr__(self, "covariance", cov)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def _sigma(self, i: int) -> float:
        v = float(self.covariance[i, i])
        return math.sqrt(v) if v >= 0 else math.nan

    @property
    def sigma_x_mm(self) -> float:
        return self._sigma(0)

    @property
    def sigma_y_mm(self) -> float:
        return self._sigma(1)

    @property
    def sigma_theta_rad(self) -> float:
        return self._sigma(2)

    @property
    def sigma_scale_mm_per_px(self) -> float:
        return self._sigma(3)

    @property
    def pose(self) -> Pose | None:
        """The fix as a :class:`~spiralpos.pose.Pose` (None without a fix)."""
        if not self.ok:
            return None
        return Pose(self.x_mm, self.y_mm, self.theta_rad, self.scale_mm_per_px)

    def to_dict(self) -> dict:
        """Flat JSON-ready dict: the CLI's line (NaN stays NaN; print_json makes it null)."""
        return {
            "status": self.status,
            "reason": self.reason,
            "method": self.method,
            "source": self.source,
            "x_mm": self.x_mm,
            "y_mm": self.y_mm,
            "theta_rad": self.theta_rad,
            "scale_mm_per_px": self.scale_mm_per_px,
            "sigma_x_mm": self.sigma_x_mm,
            "sigma_y_mm": self.sigma_y_mm,
            "sigma_theta_rad": self.sigma_theta_rad,
            "sigma_scale_mm_per_px": self.sigma_scale_mm_per_px,
            "covariance": self.covariance.tolist(),
            "diagnostics": self.diagnostics.to_dict(),
        }


def no_fix(reason: str, *, method: str = "production", diagnostics: Diagnostics | None = None) -> Fix:
    return Fix("no_fix", reason, method=method, diagnostics=diagnostics or Diagnostics())
