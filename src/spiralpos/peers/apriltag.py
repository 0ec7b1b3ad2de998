"""Peer pipeline 1: AprilTag 36h11 with pupil-apriltags, then the pose from all tags in view.

    loc = AprilTagLocator(peer_preset("apriltag"))
    fix = loc.locate(frame)            # a PeerFix; no tag in view is a no_fix, not an error

Steps: grey frame -> block average (see :mod:`.common`: the LCD lattice must go) ->
pupil-apriltags (single thread) -> every corner of every tag known to the layout, in the
order pupil-apriltags reports them (:data:`.patterns.TAG_CORNER_ORDER`) -> the
orthographic least-squares pose (:func:`.fit.fit_pose`).

pupil-apriltags reports corners with the origin at the top-left corner of the top-left
pixel (checked at 1:1 on the pattern itself in tests/peers), the project's convention, so
no half-pixel shift is applied.
"""

from __future__ import annotations

import functools

import numpy as np

from ..errors import ConfigError
from .common import PeerFix, as_grey_u8, detector_input, downscale, no_fix
from .fit import fit_pose
from .patterns import PeerPattern

__all__ = ["AprilTagLocator", "APRILTAG_DEFAULTS"]

# Chosen by benchmarks/peers.py on 40 twin poses of their own seed (the fastest setting within
# 25 % of the best precision; block 5 without quad_sigma was as good): block 3, Gaussian 6
# camera px, quad_sigma 1.5; docs/peers.md.
APRILTAG_DEFAULTS = {
    "downscale": 3,
    "prefilter_sigma_px": 6.0,
    "quad_decimate": 1.0,
    "quad_sigma": 1.5,
    "refine_edges": True,
    "decode_sharpening": 0.25,
    "max_hamming": 1,
    "min_margin": 20.0,
    "reject_floor_px": 2.0,
}


class AprilTagLocator:
    """AprilTag grid locator (one detector, built once, reused for every frame).

    Parameters
    ----------
    pattern : PeerPattern
        An ``"apriltag"`` peer pattern (its layout gives each tag's corners in screen mm).
    model : str
        Pose model for :func:`.fit.fit_pose`: ``"similarity"`` (default) or ``"affine"``.
    nthreads : int
        Detector threads (1 for the benchmark's single-thread figures).
    downscale, prefilter_sigma_px :
        Prefilter block size and Gaussian, camera px (see :func:`.common.prefilter`).
    quad_decimate, quad_sigma, refine_edges, decode_sharpening :
        pupil-apriltags' own options.
    reject_floor_px : float
        Corners nearer than this to the fitted pose are never rejected as outliers, camera
        px (AprilTag corners scatter by about a pixel; one tag has only four).
    max_hamming : int
        Decoded tags with more corrected bits than this are ignored.
    min_margin : float
        Decoded tags with a lower decision margin are ignored.
    """

    method = "apriltag"

    def __init__(self, pattern: PeerPattern, *, model: str = "similarity", nthreads: int = 1, **options):
        import pupil_apriltags

        if not isinstance(pattern, PeerPattern) or pattern.kind != "apriltag":
            raise ConfigError(
                "peer.pattern", getattr(pattern, "kind", type(pattern).__name__), "an 'apriltag' PeerPattern"
            )
        unknown = set(options) - set(APRILTAG_DEFAULTS)
        if unknown:
            raise ConfigError("apriltag option", sorted(unknown)[0], f"one of {', '.join(APRILTAG_DEFAULTS)}")
        self.options = {**APRILTAG_DEFAULTS, **options}
        self.pattern = pattern
        self.model = model
        self._layout = pattern.tag_corners_mm
        o = self.options
        downscale(np.zeros((64, 64), np.uint8), o["downscale"])  # validates the factor
        self._detector = _safe_detector_class(pupil_apriltags)(
            families=pattern.design.family,
            nthreads=int(nthreads),
            quad_decimate=float(o["quad_decimate"]),
            quad_sigma=float(o["quad_sigma"]),
            refine_edges=int(bool(o["refine_edges"])),
            decode_sharpening=float(o["decode_sharpening"]),
        )

    def detect(self, frame) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
        """Tag corners found in ``frame``: (screen_mm (n, 2), camera_px (n, 2), tag ids)."""
        k = self.options["downscale"]
        small = detector_input(frame, self.options)
        if small is None:
            return np.zeros((0, 2)), np.zeros((0, 2)), ()
        dets = self._detector.detect(small)
        scr, img, ids = [], [], []
        for d in dets:
            if (
                d.tag_id not in self._layout
                or d.hamming > self.options["max_hamming"]
                or d.decision_margin < self.options["min_margin"]
            ):
                continue
            scr.append(self._layout[d.tag_id])
            img.append(np.asarray(d.corners, float) * k)
            ids.append(int(d.tag_id))
        if not ids:
            return np.zeros((0, 2)), np.zeros((0, 2)), ()
        return np.concatenate(scr), np.concatenate(img), tuple(ids)

    def locate(self, frame) -> PeerFix:
        """The camera pose from every tag in view; ``no_fix`` when there is none."""
        grey = as_grey_u8(frame)
        scr, img, ids = self.detect(grey)
        if not ids:
            return no_fix(self.method, "no AprilTag of this layout in view")
        fit = fit_pose(
            scr, img, grey.shape, model=self.model, min_points=4, reject_floor_px=self.options["reject_floor_px"]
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


@functools.cache
def _safe_detector_class(pupil_apriltags):
    """pupil_apriltags.Detector, freed in the order the C library needs.

    pupil-apriltags 1.0.4 destroys the tag families before the detector that still refers
    to them (its issue 46; fixed the same way in the duckietown fork), which crashes the
    interpreter now and then when a Detector is garbage-collected.  This subclass frees
    the detector first, then the families, and leaves nothing for the base class to free.
    """

    class SafeDetector(pupil_apriltags.Detector):
        def __del__(self):
            ptr = getattr(self, "tag_detector_ptr", None)
            if ptr is None:
                return
            self.tag_detector_ptr = None
            self.libc.apriltag_detector_destroy.restype = None
            self.libc.apriltag_detector_destroy(ptr)
            for family, tf in self.tag_families.items():
                destroy = getattr(self.libc, f"{family}_destroy")
                destroy.restype = None
                destroy(tf)

    return SafeDetector
