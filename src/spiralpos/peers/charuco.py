"""Peer pipeline 2: a ChArUco board with OpenCV's CharucoDetector, then the pose from all corners.

    loc = CharucoLocator(peer_preset("charuco"))
    fix = loc.locate(frame)

Steps: grey frame -> block average (see :mod:`.common`) -> ``cv2.aruco.CharucoDetector``
(ArUco markers, then the chessboard corners between them, interpolated by local
homographies and refined by ``cornerSubPix`` inside OpenCV) -> optionally one more
``cv2.cornerSubPix`` pass with a window of our choosing -> the orthographic least-squares
pose (:func:`.fit.fit_pose`) from every ChArUco corner.

OpenCV puts pixel centres at integer coordinates; the project puts them at half-integers,
so 0.5 is added to OpenCV's corner coordinates before scaling back by the block size.
OpenCV 5 removed the old free functions (``detectMarkers``, ``interpolateCornersCharuco``);
only the detector classes are used here.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from .common import PeerFix, as_grey_u8, detector_input, downscale, no_fix
from .fit import fit_pose
from .patterns import PeerPattern

__all__ = ["CharucoLocator", "CHARUCO_DEFAULTS"]

# Chosen by benchmarks/peers.py on 40 twin poses of their own seed (the fastest setting within
# 25 % of the best precision): block 2, Gaussian 6 camera px, OpenCV's own sub-pixel step.
CHARUCO_DEFAULTS = {
    "downscale": 2,
    "prefilter_sigma_px": 6.0,
    "subpix_win_px": 0,
    "min_markers": 1,
    "try_refine_markers": True,
    "corner_refinement": "none",
    "reject_floor_px": 0.5,
}
_REFINE = {
    "none": "CORNER_REFINE_NONE",
    "subpix": "CORNER_REFINE_SUBPIX",
    "contour": "CORNER_REFINE_CONTOUR",
    "apriltag": "CORNER_REFINE_APRILTAG",
}


class CharucoLocator:
    """ChArUco board locator (one detector, built once, reused for every frame).

    Parameters
    ----------
    pattern : PeerPattern
        A ``"charuco"`` peer pattern.
    model : str
        ``"similarity"`` (default) or ``"affine"``.
    downscale : int
        Prefilter block size, camera px.
    prefilter_sigma_px : float
        Prefilter Gaussian, camera px (see :func:`.common.prefilter`).
    subpix_win_px : int
        Half-window of an extra ``cv2.cornerSubPix`` pass on the ChArUco corners in the
        block-averaged image, px; 0 for none (OpenCV's own refinement only).
    reject_floor_px : float
        Corners nearer than this to the fitted pose are never rejected as outliers, camera px.
    min_markers : int
        CharucoParameters.minMarkers: adjacent markers a corner needs to be interpolated.
    try_refine_markers : bool
        CharucoParameters.tryRefineMarkers.
    corner_refinement : str
        Marker corner refinement of the ArUco detector: none, subpix, contour, apriltag.
    """

    method = "charuco"

    def __init__(self, pattern: PeerPattern, *, model: str = "similarity", **options):
        import cv2

        if not isinstance(pattern, PeerPattern) or pattern.kind != "charuco":
            raise ConfigError(
                "peer.pattern", getattr(pattern, "kind", type(pattern).__name__), "a 'charuco' PeerPattern"
            )
        unknown = set(options) - set(CHARUCO_DEFAULTS)
        if unknown:
            raise ConfigError("charuco option", sorted(unknown)[0], f"one of {', '.join(CHARUCO_DEFAULTS)}")
        o = self.options = {**CHARUCO_DEFAULTS, **options}
        if o["corner_refinement"] not in _REFINE:
            raise ConfigError("charuco.corner_refinement", o["corner_refinement"], f"one of {', '.join(_REFINE)}")
        downscale(np.zeros((64, 64), np.uint8), o["downscale"])  # validates the factor
        self.pattern = pattern
        self.model = model
        self._corners_mm = pattern.charuco_corners_mm
        cp = cv2.aruco.CharucoParameters()
        cp.minMarkers = int(o["min_markers"])
        cp.tryRefineMarkers = bool(o["try_refine_markers"])
        dp = cv2.aruco.DetectorParameters()
        dp.cornerRefinementMethod = getattr(cv2.aruco, _REFINE[o["corner_refinement"]])
        self._detector = cv2.aruco.CharucoDetector(pattern.cv_board(), cp, dp)

    def detect(self, frame) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
        """ChArUco corners found in ``frame``: (screen_mm (n, 2), camera_px (n, 2), corner ids)."""
        import cv2

        k = self.options["downscale"]
        small = detector_input(frame, self.options)
        if small is None:
            return np.zeros((0, 2)), np.zeros((0, 2)), ()
        corners, ids, _, _ = self._detector.detectBoard(small)
        if ids is None or len(ids) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2)), ()
        ids = ids.ravel().astype(int)
        pts = np.asarray(corners, np.float32).reshape(-1, 1, 2)
        w = int(self.options["subpix_win_px"])
        if w > 0:
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
            pts = cv2.cornerSubPix(small, pts, (w, w), (-1, -1), crit)
        good = (ids >= 0) & (ids < len(self._corners_mm))
        img = (pts.reshape(-1, 2).astype(float)[good] + 0.5) * k
        return self._corners_mm[ids[good]], img, tuple(int(i) for i in ids[good])

    def locate(self, frame) -> PeerFix:
        """The camera pose from every ChArUco corner in view; ``no_fix`` when too few."""
        grey = as_grey_u8(frame)
        scr, img, ids = self.detect(grey)
        if len(ids) < 3:
            return no_fix(self.method, f"{len(ids)} ChArUco corner(s) in view, need 3", len(ids), ids)
        fit = fit_pose(
            scr, img, grey.shape, model=self.model, min_points=3, reject_floor_px=self.options["reject_floor_px"]
        )
        if not fit.success:
            return no_fix(self.method, f"pose fit failed: {fit.reason}", len(ids), ids)
        return PeerFix(
            self.method,
            "ok",
            "",
            fit.x_mm,
            fit.y_mm,
            fit.theta_rad,
            fit.scale_mm_per_px,
            len(ids),
            fit.n_used,
            fit.rms_residual_px,
            ids,
        )
