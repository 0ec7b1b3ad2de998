"""What both peer pipelines share: the frame check, the prefilter and the result object.

The prefilter exists because the rig's camera resolves the LCD: a lit area is a lattice of
RGB stripes crossed by the black matrix, 15 camera pixels per LCD pixel at the default
magnification.  Both fiducial detectors threshold locally and read that lattice as ink,
so a raw frame gives them nothing (measured: pupil-apriltags at quad_decimate 1 finds no
tag in it).  Averaging blocks of ``k x k`` camera pixels (OpenCV's INTER_AREA at an
integer factor) removes most of the lattice, keeps the tag edges and speeds the detectors
up; a user of either library would have to do the same.

Coordinates: block averaging maps small-image pixel i onto camera pixels [k i, k i + k), so
in the project's convention (pixel centres at half-integers, origin at the top-left
corner) a small-image point P is the camera point k P exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, FrameError

__all__ = ["PeerFix", "as_grey_u8", "downscale", "prefilter", "no_fix", "MIN_DETECT_PX"]

# The detectors are not given images smaller than this (after the prefilter), px: no tag or
# board fits, and pupil-apriltags crashes (segmentation fault) on images of a few pixels.
MIN_DETECT_PX = 16


@dataclass(frozen=True)
class PeerFix:
    """A peer pipeline's answer for one frame.

    Attributes
    ----------
    method : str
        ``"apriltag"`` or ``"charuco"``.
    status : str
        ``"ok"`` or ``"no_fix"``.
    reason : str
        Empty when ``ok``; else why there is no pose.
    x_mm, y_mm, theta_rad, scale_mm_per_px : float
        The pose in the convention of :mod:`spiralpos.pose` (NaN without a fix).
    n_features : int
        Tags (or ChArUco corners) detected and known to the layout.
    n_points : int
        Corner correspondences the pose was fitted to (after outlier rejection).
    rms_residual_px : float
        RMS corner residual of the fit, camera px (NaN without a fix).
    ids : tuple of int
        Ids of the tags (or ChArUco corners) used.
    """

    method: str
    status: str
    reason: str
    x_mm: float
    y_mm: float
    theta_rad: float
    scale_mm_per_px: float
    n_features: int
    n_points: int
    rms_residual_px: float
    ids: tuple[int, ...] = ()

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def no_fix(method: str, reason: str, n_features: int = 0, ids=()) -> PeerFix:
    """A peer answer without a pose (NaN pose, status ``"no_fix"``).

    Parameters
    ----------
    method : str
        ``"apriltag"`` or ``"charuco"``.
    reason : str
        Why there is no pose.
    n_features : int
        Tags (or ChArUco corners) detected and known to the layout.
    ids : sequence of int
        Their ids.

    Returns
    -------
    PeerFix
        The answer.
    """
    nan = math.nan
    return PeerFix(method, "no_fix", reason, nan, nan, nan, nan, n_features, 0, nan, tuple(ids))


def as_grey_u8(frame) -> np.ndarray:
    """The frame as a contiguous 2-D uint8 array.

    Accepts (H, W) uint8 / uint16 / float, or (H, W, 3) BGR.  A uint16 or float frame is
    scaled so that its maximum becomes 255 (the detectors threshold locally, so only the
    range matters).  Anything else raises :class:`FrameError`.

    Parameters
    ----------
    frame : ndarray
        (H, W) uint8 / uint16 / float, or (H, W, 3) BGR uint8 / uint16, DN.

    Returns
    -------
    ndarray (H, W) uint8
        The grey frame, DN (a uint16 or float frame scaled so its maximum is 255).

    Raises
    ------
    FrameError
        Not an array, of another shape or dtype, smaller than 8 x 8 px, or with negative,
        NaN or infinite values.
    """
    import cv2

    if not isinstance(frame, np.ndarray):
        raise FrameError(f"frame must be a numpy array, not {type(frame).__name__}")
    if frame.ndim == 3 and frame.shape[2] == 3:
        if frame.dtype not in (np.uint8, np.uint16):
            raise FrameError(f"a colour frame must be uint8 or uint16, not {frame.dtype}")
        frame = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_BGR2GRAY)
    if frame.ndim != 2:
        raise FrameError(f"frame must be (H, W) or (H, W, 3), not shape {frame.shape}")
    if frame.shape[0] < 8 or frame.shape[1] < 8:
        raise FrameError(f"frame of {frame.shape[1]} x {frame.shape[0]} px is too small (8 x 8 at least)")
    if frame.dtype == np.uint8:
        return np.ascontiguousarray(frame)
    if frame.dtype == np.uint16 or np.issubdtype(frame.dtype, np.floating):
        f = frame.astype(np.float32)
        if not np.all(np.isfinite(f)):
            raise FrameError("frame has NaN or infinite values")
        lo, hi = float(f.min()), float(f.max())
        if lo < 0:
            raise FrameError(f"frame has negative values (min {lo:g})")
        return (f * (255.0 / hi)).round().astype(np.uint8) if hi > 0 else np.zeros(f.shape, np.uint8)
    raise FrameError(f"frame dtype {frame.dtype} is not uint8, uint16 or float")


def downscale(grey: np.ndarray, factor: int) -> np.ndarray:
    """Block-average ``factor x factor`` pixels (the right and bottom remainders are cut).

    Parameters
    ----------
    grey : ndarray (H, W) uint8
        The grey frame, DN.
    factor : int
        The block's side, px (1 .. 64; 1: the frame itself).

    Returns
    -------
    ndarray (H // factor, W // factor) uint8
        The block means, DN.

    Raises
    ------
    ConfigError
        ``factor`` is not an integer in 1 .. 64.
    FrameError
        The frame is smaller than one block.
    """
    import cv2

    if not isinstance(factor, (int, np.integer)) or isinstance(factor, bool) or not 1 <= factor <= 64:
        raise ConfigError("peer.downscale", factor, "an integer in 1 .. 64")
    if factor == 1:
        return grey
    h, w = (grey.shape[0] // factor) * factor, (grey.shape[1] // factor) * factor
    if h == 0 or w == 0:
        raise FrameError(f"frame of {grey.shape[1]} x {grey.shape[0]} px is smaller than one {factor} x {factor} block")
    return cv2.resize(grey[:h, :w], (w // factor, h // factor), interpolation=cv2.INTER_AREA)


def prefilter(grey: np.ndarray, factor: int, sigma_px: float) -> np.ndarray:
    """Block-average by ``factor``, then a Gaussian of ``sigma_px`` camera px (0: none).

    The Gaussian is applied to the small image (sigma ``sigma_px / factor``), which is what
    makes it cheap; an isotropic blur moves neither a straight edge's 50 % level nor an
    X-corner of a chessboard.

    Parameters
    ----------
    grey : ndarray (H, W) uint8
        The grey frame, DN.
    factor : int
        The block's side, px (:func:`downscale`).
    sigma_px : float
        The Gaussian's sigma, camera px (0 .. 100; 0: none).

    Returns
    -------
    ndarray (H // factor, W // factor) uint8
        The filtered small image, DN.

    Raises
    ------
    ConfigError
        ``sigma_px`` or ``factor`` out of range.
    FrameError
        The frame is smaller than one block.
    """
    import cv2

    if not (isinstance(sigma_px, (int, float)) and np.isfinite(sigma_px) and 0 <= sigma_px <= 100):
        raise ConfigError("peer.prefilter_sigma_px", sigma_px, "a number in 0 .. 100")
    small = downscale(grey, factor)
    if sigma_px > 0:
        small = cv2.GaussianBlur(small, (0, 0), sigma_px / factor)
    return small


def detector_input(frame, options) -> np.ndarray | None:
    """The frame as the detectors take it: grey uint8, block-averaged and prefiltered by
    ``options`` (``downscale``, ``prefilter_sigma_px``); None when nothing of a marker's
    size fits in it (pupil-apriltags crashes on a 2 x 2 image)."""
    small = prefilter(as_grey_u8(frame), options["downscale"], options["prefilter_sigma_px"])
    return None if min(small.shape) < MIN_DETECT_PX else small
