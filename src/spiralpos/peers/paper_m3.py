"""The paper's own approach, as a peer row: its single-arm design and its method 3.

    loc = PaperMethod3Locator(pattern_preset("paper"))
    fix = loc.locate(frame, theta_rad=..., scale_mm_per_px=...)

The paper's rig knows the camera's orientation and magnification (camera axes along the
stage axes, a calibrated scale); its methods give only the spiral centre in the view, hence
the camera's position.  So this row is given the true theta and scale, and reports no
rotation of its own.

Steps:

1. the project's front end (:mod:`spiralpos.locator.frontend`): colour-plane extraction,
   then an area decimation and a Gaussian low-pass that remove the LCD lattice
   ("fuzzy-pixel removal");
2. mask halfway between the lit and the ink levels; connected components; small objects
   and blobs (the central disk, the bezel: ink thicker than 1.5 line widths) dropped;
3. particle analysis: the longest line left is cut into slices ``sample_px`` wide along
   its principal axis, and each slice's mass centre (weighted by darkness) is one sample
   of the curve, in order along it;
4. the samples, mapped to screen millimetres relative to the frame centre with the known
   theta and scale, go to :func:`spiralpos.paper.methods.method3_general_system` (the
   paper's tangent by forward difference, Eq. 3) with P0 the middle sample and P_m, P_n
   as far from it as the samples allow (the widest lever the view gives);
5. camera position = spiral centre on the screen - spiral centre relative to the frame
   centre.

A method-3 failure (near-parallel tangents, no convergence, a centre on the wrong side) is
a ``no_fix`` with its reason, never a far-away answer.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ConfigError
from .common import PeerFix, as_grey_u8, no_fix

__all__ = ["PaperMethod3Locator", "line_samples"]


def line_samples(
    frame,
    *,
    period_px: float,
    line_width_px: float,
    decimation: int = 4,
    sample_px: float = 64.0,
    min_length_px: float = 200.0,
):
    """Ordered mass-centre samples (n, 2) of the longest thin line in ``frame``, camera px.

    Parameters
    ----------
    frame : ndarray
        The camera frame, (H, W) or (H, W, 3) BGR, DN.
    period_px : float
        The LCD lattice period, camera px (the low-pass's width).
    line_width_px : float
        The pattern's line width, camera px.
    decimation : int
        Area decimation factor.
    sample_px : float
        The length of line each sample averages, camera px.
    min_length_px : float
        Shorter lines are not used, camera px.

    Returns
    -------
    samples : ndarray (n, 2)
        The samples (u, v) in order along the line, camera px (empty without a usable
        line).
    reason : str
        Empty, or why there is no usable line.
    """
    import cv2

    from ..locator.frontend import extract_plane, lowpass_decimated

    plane = extract_plane(as_grey_u8(frame))
    d = int(decimation)
    lp = lowpass_decimated(plane, decimation=d, period_px=period_px)
    lit, ink = float(np.percentile(lp, 97.0)), float(np.percentile(lp, 2.0))
    if not lit - ink > 20.0:
        return np.zeros((0, 2)), f"no contrast in view (lit {lit:.0f}, ink {ink:.0f} DN)"
    thr = 0.5 * (lit + ink)
    mask = (lp < thr).astype(np.uint8)
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    dist = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    half_w = 0.5 * line_width_px / d
    best, best_len = -1, 0.0
    for i in range(1, n_lab):
        x, y, w, h, area = stats[i]
        length = math.hypot(w, h)
        if length * d < min_length_px or area < 4:
            continue
        if float(dist[y : y + h, x : x + w][labels[y : y + h, x : x + w] == i].max()) > 1.5 * half_w + 1.0:
            continue  # a blob: the central disk or the bezel
        if length > best_len:
            best, best_len = i, length
    if best < 0:
        return np.zeros((0, 2)), "no line long enough in view"
    rr, cc = np.nonzero(labels == best)
    wgt = (thr - lp[rr, cc]).astype(float)
    pts = np.stack([(cc + 0.5) * d, (rr + 0.5) * d], axis=1)  # full-resolution px
    mean = np.average(pts, axis=0, weights=wgt)
    cov = np.cov((pts - mean).T, aweights=wgt)
    axis = np.linalg.eigh(cov)[1][:, -1]
    t = (pts - mean) @ axis
    bins = np.floor((t - t.min()) / sample_px).astype(int)
    nb = int(bins.max()) + 1
    sw = np.bincount(bins, wgt, nb)
    su = np.bincount(bins, wgt * pts[:, 0], nb)
    sv = np.bincount(bins, wgt * pts[:, 1], nb)
    full = sw > 0.25 * np.median(sw[sw > 0])  # partial end slices move the mass centre
    samples = np.stack([su[full] / sw[full], sv[full] / sw[full]], axis=1)
    return samples, ""


class PaperMethod3Locator:
    """The paper's method 3 on its single-arm design, as a locator with known theta and scale.

    Parameters
    ----------
    pattern : Pattern
        The paper's design (``pattern_preset("paper")``); any single-arm spiral pattern.
    nominal_scale_mm_per_px : float
        Scale the front end's lattice period and line width are derived from, mm/px.
    decimation, sample_px : int, float
        Front-end decimation and the slice width of the mass-centre samples, camera px.
    """

    method = "paper-m3"

    def __init__(
        self, pattern, *, nominal_scale_mm_per_px: float = 0.0052, decimation: int = 4, sample_px: float = 64.0
    ):
        des = getattr(pattern, "design", None)
        if des is None or not hasattr(des, "zones") or des.zones[-1].arms != 1:
            raise ConfigError("paper.pattern", type(pattern).__name__, "a single-arm spiral Pattern")
        if not (isinstance(sample_px, (int, float)) and 1.0 <= sample_px <= 200.0):
            raise ConfigError("paper.sample_px", sample_px, "a number in 1 .. 200 px")
        if not (isinstance(decimation, int) and 1 <= decimation <= 16):
            raise ConfigError("paper.decimation", decimation, "an integer in 1 .. 16")
        self.pattern = pattern
        self.scale0 = float(nominal_scale_mm_per_px)
        self.decimation = decimation
        self.sample_px = float(sample_px)

    def locate(self, frame, *, theta_rad: float, scale_mm_per_px: float) -> PeerFix:
        """The camera position from one line in view, given the camera's theta and scale."""
        from ..paper.methods import method3_general_system

        grey = as_grey_u8(frame)
        h, w = grey.shape
        pitch = self.pattern.screen.pitch_mm
        samples, why = line_samples(
            grey,
            period_px=pitch / self.scale0,
            line_width_px=self.pattern.design.line_width_px * pitch / self.scale0,
            decimation=self.decimation,
            sample_px=self.sample_px,
        )
        if len(samples) < 5:
            return no_fix(self.method, why or f"only {len(samples)} samples on the line")
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        du, dv = samples[:, 0] - w / 2.0, samples[:, 1] - h / 2.0
        rel = scale_mm_per_px * np.stack([c * du - s * dv, s * du + c * dv], axis=1)
        n = len(rel)
        mid = (n - 1) // 2
        k = min(mid, n - 2 - mid)
        if k < 1:
            return no_fix(self.method, f"only {n} samples on the line", 1)
        res = method3_general_system(rel, tuple(rel[mid]), offset_points=k)
        if not res.success:
            return no_fix(self.method, f"method 3: {res.message}", 1)
        cx, cy = self.pattern.design.centre_mm
        x, y = cx - res.centre[0], cy - res.centre[1]
        if not (math.isfinite(x) and math.isfinite(y)):
            return no_fix(self.method, "method 3 gave a non-finite centre", 1)
        return PeerFix(
            self.method, "ok", "", float(x), float(y), float(theta_rad), float(scale_mm_per_px), 1, n, math.nan, ()
        )
