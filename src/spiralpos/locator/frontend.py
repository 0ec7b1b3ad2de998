"""The image front end: from a camera frame to line-edge points with sub-pixel positions.

It follows the paper's enhancement chain (section 2.6), each step doing what its name
says on a decimated copy of the frame (the coarse fix needs a few micrometres, not the
full resolution, and the decimated frame is 16 times cheaper):

1. colour-plane extraction: one plane (green of a colour frame, where the screen's centred
   stripe is) -> :func:`extract_plane`;
2. fuzzy-pixel removal: the LCD lattice (period p / s camera px) and the sensor noise are
   what makes pixels "fuzzy" for a threshold; an area decimation plus a Gaussian low-pass
   of about half a lattice period removes them;
3. mask: threshold halfway between the lit level and the ink level;
4. small-object removal and particle analysis: connected components of the ink mask,
   dropping specks and classifying big round blobs (the central marker);
5. edge points: every crossing of the threshold along rows and columns, interpolated to
   a fraction of a (decimated) pixel, with the local gradient direction.

Edge points, not centre points, because one model covers line edges (at +-w/2 from an
arm), the marker's rim and the screen's border alike; a threshold that is slightly off
moves both edges of a line the other way, which the spiral fit absorbs as an effective
line width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import FrameError
from .kernels import spiral as kernels
from .kernels.order_stats import median

__all__ = [
    "EdgePoints",
    "select_plane",
    "extract_plane",
    "lowpass_decimated",
    "edge_points",
    "saturated_fraction",
    "upsample_weight",
    "line_width_px",
    "front_end_decimation",
]


@dataclass(frozen=True)
class EdgePoints:
    """Edge points in full-resolution camera pixels.

    Attributes
    ----------
    uv_px : ndarray (n, 2)
        Sub-pixel positions (u, v) of the threshold crossings.
    normal : ndarray (n, 2)
        Unit image gradient at each point (pointing from ink towards light).
    strength : ndarray (n,)
        Gradient magnitude (DN per full-resolution pixel) -- a weight.
    lit_dn, ink_dn : float
        Levels the threshold was set between.
    decimation : int
        Decimation factor of the image the points came from.
    ink_fraction : float
        Fraction of the view that is ink (lines, marker, off-screen).
    marker_blob : bool
        True when ink much wider than a line (the central marker) is in view.
    wide : ndarray (n,) bool
        The point borders ink much wider than a line (the marker, or the dark bezel
        beyond the screen's edge), not a line: left out of the line-direction search.
    components : int
        Connected ink components kept after small-object removal.
    """

    uv_px: np.ndarray
    normal: np.ndarray
    strength: np.ndarray
    lit_dn: float
    ink_dn: float
    decimation: int
    ink_fraction: float
    marker_blob: bool
    components: int
    wide: np.ndarray = None
    lit_weight: np.ndarray | None = None
    ink_mask: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.uv_px.shape[0])


def _plane_view(frame: np.ndarray, colour: str) -> np.ndarray:
    if frame.ndim == 3:
        if colour == "mono":
            raise FrameError(f"frame has shape {frame.shape}: camera says mono, expected (H, W)")
        return frame[:, :, 1]
    if colour == "bgr":
        raise FrameError(f"frame has shape {frame.shape}: camera says bgr, expected (H, W, 3)")
    return frame


def select_plane(frame: np.ndarray, colour: str = "auto") -> np.ndarray:
    """The one plane of a frame the locator works on, in the frame's own dtype.

    Mono as it is (no copy), green of a BGR frame (a contiguous copy: compiled passes run
    faster on unit-stride rows).  The stages that only read pixels take this directly;
    the 8-bit plane is a quarter of the memory traffic of a float32 copy.

    Parameters
    ----------
    frame : ndarray
        (H, W) uint8/uint16 mono, or (H, W, 3) BGR (OpenCV order), DN.
    colour : str
        ``"auto"`` (from the frame's shape), ``"mono"`` or ``"bgr"``.

    Returns
    -------
    ndarray (H, W)
        The plane, C-contiguous, in the frame's dtype, DN.

    Raises
    ------
    FrameError
        The frame's shape is not the one ``colour`` says.
    """
    return np.ascontiguousarray(_plane_view(frame, colour))


def extract_plane(frame: np.ndarray, colour: str = "auto", out: np.ndarray | None = None) -> np.ndarray:
    """One float32 plane of a frame: mono as is, green of a BGR frame.

    Parameters
    ----------
    frame : ndarray
        (H, W) uint8/uint16 mono, or (H, W, 3) BGR (OpenCV order).
    colour : str
        ``"auto"``, ``"mono"`` or ``"bgr"``.
    out : ndarray (H, W) float32, optional
        Where to write the plane (a work buffer reused between frames).

    Returns
    -------
    ndarray (H, W) float32
        The plane, DN: ``out`` when it has the plane's shape and dtype, else a new array.

    Raises
    ------
    FrameError
        The frame's shape is not the one ``colour`` says.
    """
    src = _plane_view(frame, colour)
    if out is None or out.shape != src.shape or out.dtype != np.float32:
        return src.astype(np.float32)
    np.copyto(out, src, casting="unsafe")
    return out


# The ink and lit levels: these percentiles of the low-passed, decimated plane.  Dark lines
# cover 5-20 % of a view (2 LCD px lines, 5-15 arms), the lit background nearly all the
# rest; the 2nd and 97th percentiles sit inside each population, clear of the blur's ramps
# and of a few clipped or dead pixels.
INK_PERCENTILE, LIT_PERCENTILE = 2.0, 97.0
# No lines to find unless lit - ink stands this many of the plane's noise floors clear of
# the noise (a blank, black or defocused frame gives an empty set of edge points).
MIN_CONTRAST_NOISE_FLOORS = 8.0
# Crossings weaker than this share of the median crossing's gradient are noise wiggles of
# the threshold, not edges.
WEAK_CROSSING_SHARE = 0.25
# The lattice's lit weight: decimated pixels above this share of the way from ink to lit.
LIT_WEIGHT_LEVEL = 0.8
# The smallest low-pass blur, decimated px: below it the Gaussian no longer smooths.
MIN_BLUR_SIGMA_PX = 0.7
# Block means up to this decimation run in one compiled pass (front_end_decimation's cap).
MAX_DECIMATION = 8


# A clip level below the top code (a full well that fills before the ADC's last code, or
# 12-bit data stored MSB-aligned in 16 bits, top value 65520) is seen in the data: the
# frame's largest value holds a pile of pixels, at least this share of those read and this
# many times the next lower value's.  Twin frames with nothing clipped: the largest value
# holds a handful of the 330,000 pixels read, no more than its neighbours.
CLIP_PLATEAU_SHARE = 1e-3
CLIP_PLATEAU_RATIO = 4.0
# ... and in the upper half of the code range (a pile in a dark or black frame is not a
# clip: those frames are refused for what they lack, not told to lower the exposure)
CLIP_MIN_SHARE_OF_TOP = 0.5


def saturated_fraction(plane: np.ndarray, *, row_step: int = 4) -> float:
    """Fraction of the plane's pixels at the sensor's clip level, from every ``row_step``-th row.

    The clip level is the top code (255 for uint8, for uint16 2^k - 1 with k the bit length
    of the largest value seen: a 12-bit camera delivers at most 4095), or, where the
    largest value is below it, that value if the pixels pile up there (a full well below
    the top code, or MSB-aligned data: ``CLIP_PLATEAU_SHARE``, ``CLIP_PLATEAU_RATIO``,
    ``CLIP_MIN_SHARE_OF_TOP``).  A
    clipped lattice is not the calibrated one: at 1.3 times the default twin's exposure
    (5-7 % of the pixels at 255) every fix's harmonics disagreed, at 2 times (40-52 %)
    fixes were 24-36 nm off.

    Parameters
    ----------
    plane : ndarray (H, W) uint8 or uint16
        The frame's plane (:func:`select_plane`), DN.
    row_step : int
        Read every ``row_step``-th row only.

    Returns
    -------
    float
        The clipped share of the pixels read, 0 .. 1 (0 for an empty plane).
    """
    rows = plane[:: max(1, int(row_step))]
    if rows.size == 0:
        return 0.0
    m = int(rows.max())
    top = 255 if rows.dtype == np.uint8 else (1 << max(m.bit_length(), 1)) - 1
    at_max = int(np.count_nonzero(rows == m))
    if m == top:
        return float(at_max) / rows.size
    if at_max < CLIP_PLATEAU_SHARE * rows.size or m < CLIP_MIN_SHARE_OF_TOP * top:
        return 0.0  # (the common case, decided without another pass)
    below = rows[rows < m]
    next_count = int(np.count_nonzero(below == below.max())) if below.size else 0
    return float(at_max) / rows.size if at_max >= CLIP_PLATEAU_RATIO * next_count else 0.0


def lowpass_decimated(plane: np.ndarray, *, decimation: int, period_px: float) -> np.ndarray:
    """Area-decimate by ``decimation``, then blur away what is left of the lattice.

    Parameters
    ----------
    plane : ndarray (H, W)
        The plane, DN: float32, or the frame's uint8 / uint16 plane (:func:`select_plane`),
        whose decimation is computed straight from the integers (the same float32 values).
    decimation : int
        Area decimation factor (1: none).
    period_px : float
        LCD lattice period in camera pixels: the Gaussian's sigma is half of it, in
        decimated px (at least 0.7, at most the decimated frame's size).

    Returns
    -------
    ndarray (H // decimation, W // decimation) float32
        The low-passed decimated plane, DN.
    """
    import cv2

    h, w = plane.shape
    d = int(decimation)
    integer = plane.dtype in (np.uint8, np.uint16)
    if d > 1 and integer and d <= MAX_DECIMATION:
        small = kernels.block_mean(np.ascontiguousarray(plane), d)
    elif d > 1:
        # crop to whole blocks first: the decimated pixel (i, j) must be exactly the
        # d x d block at (d i, d j), else the coordinates are scaled by w / (w // d) / d
        hh, ww = (h // d) * d, (w // d) * d
        small = cv2.resize(np.asarray(plane[:hh, :ww], np.float32), (ww // d, hh // d), interpolation=cv2.INTER_AREA)
    else:
        small = np.asarray(plane, np.float32)
    # (bounded by the frame: a period from a frame without a lattice can be anything)
    sigma = min(max(0.5 * period_px / d, MIN_BLUR_SIGMA_PX), max(small.shape))
    k = 2 * int(math.ceil(3.0 * sigma)) + 1
    return cv2.GaussianBlur(small, (k, k), sigma)


def edge_points(
    plane: np.ndarray,
    *,
    decimation: int,
    period_px: float,
    line_width_px: float,
    max_points: int = 6000,
    line_stride: int = 1,
    wide_ink: bool | None = None,
) -> EdgePoints:
    """Threshold crossings of the low-passed frame (steps 2-5 of the module docstring).

    Parameters
    ----------
    plane : ndarray (H, W) float32, or the frame's uint8 / uint16 plane
        One plane of the frame.
    decimation : int
        Area decimation factor.
    period_px : float
        LCD lattice period in camera pixels (measured, or nominal).
    line_width_px : float
        Width of the pattern's lines in camera pixels (nominal).
    max_points : int
        Keep at most this many points (evenly thinned).
    line_stride : int
        Look for crossings along every ``line_stride``-th decimated row and column only
        (tracking: the fit from the prior needs a few hundred points of the thousands).
    wide_ink : bool, optional
        Whether ink much wider than a line (the marker, the bezel) is in view, when that is
        already known (tracking: from the prior's pose).  Then the wide-ink search (a
        morphological opening) is skipped: ``marker_blob`` is this value and no point is
        flagged ``wide`` (the fit from a prior does not use the flags).

    Returns
    -------
    EdgePoints
        The crossings, in full-resolution camera px; none when the plane has no contrast
        above its noise.
    """
    import cv2

    d = int(decimation)
    lp = lowpass_decimated(plane, decimation=d, period_px=period_px)
    hd, wd = lp.shape
    # one partial sort for both (rounded to the plane's float32 as separate calls would be)
    ink, lit = (float(v) for v in _percentiles(lp, (INK_PERCENTILE, LIT_PERCENTILE)).astype(lp.dtype))
    empty = EdgePoints(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), lit, ink, d, 0.0, False, 0, np.zeros(0, bool))
    if not (lit - ink > MIN_CONTRAST_NOISE_FLOORS * _noise_floor(lp)) or lit - ink <= 0:
        return empty
    thr = 0.5 * (lit + ink)
    mask = (lp < thr).astype(np.uint8)
    ink_fraction = float(mask.mean())

    # small-object removal and particle analysis on the ink mask
    # (the labels alone and their areas counted in a compiled loop: OpenCV's labelling
    # with statistics cost 1.5 ms here, the two 0.35)

    n_lab, labels = cv2.connectedComponents(mask, connectivity=8)
    area = kernels.label_areas(labels, n_lab)
    lw_d = line_width_px / d
    min_area = max(4.0, 0.5 * lw_d * lw_d)
    keep = area >= min_area
    keep[0] = False  # the background label
    if wide_ink is None:
        # wide ink: what survives an opening twice the line width (marker, bezel)
        k = int(max(3, round(2.0 * lw_d))) | 1
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        wide = _open_or_empty(mask, ker)
        marker = bool(wide.sum() > 0.5 * k * k)
        wide_zone = cv2.dilate(wide, np.ones((5, 5), np.uint8)) > 0
    else:
        marker = bool(wide_ink)
        wide_zone = np.zeros(mask.shape, bool)  # no point is wide
    # pixels next to a kept component or lit: crossings between them count (every pixel,
    # when small-object removal dropped nothing: the labels are the mask's components)
    ok = None if keep[1:].all() else keep[labels] | (mask == 0)

    # every crossing along rows (u direction), then along columns (v direction), with
    # its sub-pixel position and gradient (kernels.crossings: the arithmetic of the NumPy
    # version it replaced, in float32 where that was)
    uv, nr, st, wd_ = kernels.crossings(
        lp,
        np.float32(thr),
        np.zeros((1, 1), np.uint8) if ok is None else ok.view(np.uint8),
        ok is not None,
        wide_zone.view(np.uint8),
        d,
        int(line_stride),
    )
    if uv.shape[0] == 0:
        return empty
    # drop weak crossings (noise wiggles around the threshold)
    keep_idx = np.flatnonzero(st > WEAK_CROSSING_SHARE * median(st))
    if keep_idx.shape[0] > max_points:
        keep_idx = keep_idx[np.linspace(0, keep_idx.shape[0] - 1, max_points).astype(int)]
    # one index array and take(): NumPy's boolean / fancy indexing of (n, 2) rows cost
    # ~0.3 ms per array here, take() a tenth of that (the same rows)
    uv, nr, st, wd_ = (a.take(keep_idx, axis=0) for a in (uv, nr, st, wd_))
    return EdgePoints(
        uv,
        nr,
        st,
        lit,
        ink,
        d,
        ink_fraction,
        marker,
        int(keep.sum()),
        wd_,
        lit_weight(lp, lit, ink, period_px / d),
        mask,
    )


def _inscribed_square(ker: np.ndarray) -> int:
    """Side of the largest centred square of ones in an odd structuring element."""
    k = ker.shape[0]
    c = k // 2
    side = 1
    for r in range(1, c + 1):
        if ker[c - r : c + r + 1, c - r : c + r + 1].all():
            side = 2 * r + 1
    return side


def _open_or_empty(mask: np.ndarray, ker: np.ndarray) -> np.ndarray:
    """``cv2.morphologyEx(mask, MORPH_OPEN, ker)``, skipped when it is surely empty.

    The erosion by a centred square inside ``ker`` contains the erosion by ``ker`` (a
    smaller element erodes less), and a square's erosion is separable and cheap: when it
    is empty so is the opening, and when it holds a few pixels only those need the
    elliptic erosion (:func:`.kernels.sparse_open`).  Views of lines alone (no marker, no
    bezel) are the usual case, and there the full elliptic opening cost ~1 ms.
    For 0 / 1 masks (the front end's) and symmetric elements; else OpenCV's opening.
    """
    import cv2

    q = _inscribed_square(ker)
    if q < 3 or ker.shape[0] != ker.shape[1] or not np.array_equal(ker, ker[::-1, ::-1]):
        return cv2.morphologyEx(mask, cv2.MORPH_OPEN, ker)
    sq = cv2.erode(mask, np.ones((q, q), np.uint8))
    n_sq = cv2.countNonZero(sq)  # (np.nonzero of a frame costs more than the erosion)
    if n_sq == 0:
        return np.zeros_like(mask)
    if n_sq > 2000:  # much wide ink (marker, bezel): OpenCV's full passes are cheaper
        return cv2.morphologyEx(mask, cv2.MORPH_OPEN, ker)
    xy = cv2.findNonZero(sq).reshape(-1, 2)
    xs, ys = xy[:, 0], xy[:, 1]
    # a few candidates (lines touching the image's edge leave some, as the erosion does
    # not count pixels beyond it): the elliptic erosion and dilation at those alone

    out = kernels.sparse_open(
        np.ascontiguousarray(mask), np.ascontiguousarray(ker, dtype=np.uint8), ys.astype(np.int64), xs.astype(np.int64)
    )
    return out


def lit_weight(lp: np.ndarray, lit: float, ink: float, period_dec: float) -> np.ndarray:
    """Smooth weight (decimated) that is 1 well inside lit areas and 0 near any ink.

    The lattice's local phase is exact where the screen is uniformly lit; across a line
    edge the optics (blur, pixel box, the aperture's spectrum) turn the amplitude step
    into a small phase excursion, so the lattice sums leave the edges out.
    """
    import cv2

    m = (lp > ink + LIT_WEIGHT_LEVEL * (lit - ink)).astype(np.uint8)
    k = int(max(3, round(2.0 * period_dec))) | 1  # 2 periods: the phase excursion spreads over the blur
    m = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    sig = max(0.5 * period_dec, MIN_BLUR_SIGMA_PX)
    kk = 2 * int(math.ceil(3 * sig)) + 1
    return cv2.GaussianBlur(m.astype(np.float32), (kk, kk), sig)


def _noise_floor(img: np.ndarray) -> float:
    # the second difference at every 4th pixel (the same values as the full difference
    # image taken [::4, ::4], without computing the other 15 of 16)

    if img.dtype == np.float32 and min(img.shape) >= 2:
        d = kernels.second_difference_4(img)  # the values below, in one compiled pass
    else:
        h, w = img.shape
        a, b = img[1::4, 1::4], img[: h - 1 : 4, 1::4]
        c, e = img[1::4, : w - 1 : 4], img[: h - 1 : 4, : w - 1 : 4]
        d = a - b[: a.shape[0], : a.shape[1]] - c[: a.shape[0], : a.shape[1]] + e[: a.shape[0], : a.shape[1]]
    return float(median(np.abs(d))) / 0.6745 / 2.0 + 1e-3


def _percentiles(img: np.ndarray, q, sub: int = 37) -> np.ndarray:
    """``np.percentile(img, q)`` (method "linear"), exact, without partitioning the whole
    image: a strided sample brackets each wanted order statistic, only the values beyond
    the bracket are partitioned (about 5 % of them).  Falls back to np.percentile when a
    bracket misses (never seen; the bracket has a wide margin)."""

    x = img.ravel()
    n = x.size
    q = np.asarray(q, dtype=np.float64)
    if n < 20 * sub or not np.issubdtype(x.dtype, np.floating):
        return np.percentile(img, q)
    vi = (n - 1) * (q / 100.0)
    lo = np.floor(vi).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    gamma = vi - lo
    s = np.sort(x[::sub])
    ns = s.size
    out = np.empty(q.size)
    for j in range(q.size):
        frac = vi[j] / (n - 1)
        if frac <= 0.5:
            # every value below the bracket's top holds order statistics 0 .. m - 1
            top = s[min(ns - 1, int(ns * frac * 1.5) + 8)]
            cand = kernels.values_beyond(x, top, True)  # x[x < top]
            if cand.size <= hi[j] or not np.isfinite(top):
                return np.percentile(img, q)
            sel = np.partition(cand, [lo[j], hi[j]])
            a, b = sel[lo[j]], sel[hi[j]]
        else:
            bot = s[max(0, int(ns - ns * (1.0 - frac) * 1.5) - 8)]
            cand = kernels.values_beyond(x, bot, False)  # x[x > bot]
            off = n - cand.size  # order statistics off .. n - 1 are in cand
            if off > lo[j] or not np.isfinite(bot):
                return np.percentile(img, q)
            sel = np.partition(cand, [lo[j] - off, hi[j] - off])
            a, b = sel[lo[j] - off], sel[hi[j] - off]
        # numpy's _lerp, with its dtypes (float32 difference, float64 gamma)
        diff = b - a
        t = gamma[j]
        out[j] = (b - diff * (1.0 - t)) if t >= 0.5 else (a + diff * t)
    return out


def upsample_weight(small: np.ndarray, shape_hw, decimation: int, out: np.ndarray | None = None) -> np.ndarray:
    """The decimated lit weight back on the full frame, block-aligned (see frontend).

    Parameters
    ----------
    small : ndarray (h, w) float32
        The weight on the decimated grid, relative.
    shape_hw : (int, int)
        The full frame's (H, W), px.
    decimation : int
        The decimation factor of ``small``.
    out : ndarray (H, W) float32, optional
        A work buffer to write into (reused between frames); ignored when its shape or
        dtype do not match.

    Returns
    -------
    ndarray (H, W) float32
        The weight, bilinearly upsampled, edges replicated past the whole blocks.
    """
    import cv2

    h, w = shape_hw
    hs, ws = small.shape
    if out is not None and (out.shape != (h, w) or out.dtype != small.dtype):
        out = None
    if (hs * decimation, ws * decimation) == (h, w):  # whole blocks (1280 x 1024 at d = 4): no copy
        return cv2.resize(small, (w, h), dst=out, interpolation=cv2.INTER_LINEAR)
    full = cv2.resize(small, (ws * decimation, hs * decimation), interpolation=cv2.INTER_LINEAR)
    # edge replication (as np.pad mode="edge")
    return cv2.copyMakeBorder(full, 0, h - full.shape[0], 0, w - full.shape[1], cv2.BORDER_REPLICATE, dst=out)


def line_width_px(pattern, period_px: float) -> float:
    """The pattern's line width in camera pixels at the lattice period ``period_px``.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen (its line width in screen px and pitch in mm).
    period_px : float
        The LCD lattice period in camera px (one screen pixel).

    Returns
    -------
    float
        The line width, camera px.
    """
    pitch = pattern.screen.pitch_mm
    # as the scale (mm per px) times: the same float as the locator has always used
    return pattern.design.line_width_px * pitch / (pitch / period_px)


def front_end_decimation(period_px: float, line_width_px: float) -> int:
    """The front end's decimation: ~1/4 of the lattice period, at most 8.

    The lattice stage's lit weight needs no finer grid; the lines stay >= 3 decimated px
    wide (the coarse stage's crossings).

    Parameters
    ----------
    period_px : float
        The LCD lattice period, camera px.
    line_width_px : float
        The pattern's line width, camera px.

    Returns
    -------
    int
        The decimation factor, 1 .. 8.
    """
    d = int(np.clip(round(period_px / 4.0), 1, MAX_DECIMATION))
    if line_width_px / d < 3:
        d = max(1, int(line_width_px // 3))
    return d
