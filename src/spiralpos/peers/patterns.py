"""Peer patterns: an AprilTag 36h11 grid and a ChArUco board for the spiral's screen.

These are what a user would show instead of the spiral to get an absolute camera position
over a screen.  Both are drawn at the LCD's native resolution with every edge on an LCD
pixel boundary, so their framebuffer is exact (0 or 255, no anti-aliasing) and the layout
(tag ids, tag corners, ChArUco corners, in screen mm) is exact too.

Sizing for the default camera view (1280 x 1024 px at 5.2 um/px = 6.66 x 5.32 mm, i.e.
85 x 68 LCD pixels of the phone screen, 15 camera pixels per LCD pixel):

* AprilTag 36h11 has 587 ids.  Unique ids over 1136 x 640 LCD px need a tag pitch of at
  least sqrt(1136 * 640 / 587) = 35.2 px; 35 px gives 32 x 18 = 576 tags.  Each tag is
  8 x 8 cells (6 x 6 data bits and a black border) of 2 x 2 LCD px: 16 px (1.25 mm, 240
  camera px) of black, 19 px of white between tags.  A view then holds about 3 complete
  tags (at least one at any pose on the screen).  Cells of 1 LCD px would give more tags
  per view but not more ids, and a camera resolving the LCD lattice sees a 1-px cell as a
  striped, black-matrix-crossed blob; cells of 3 px would fit 1 tag or 2 in a view.
* ChArUco with DICT_5X5_1000 (1000 markers, one per white square): squares of 20 LCD px
  (1.56 mm, 300 camera px), 56 x 32 squares (896 markers), markers of 7 x 7 cells of 2 px
  (14 px).  A view holds about 12 chessboard corners.

Polarity is that of the default spiral: dark ink on a lit screen.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import ConfigError, PatternFileError
from ..jsonfile import read_json_object
from ..pattern import Screen

__all__ = [
    "TagGridDesign",
    "CharucoDesign",
    "PeerPattern",
    "peer_preset",
    "load_peer_pattern",
    "PEER_KINDS",
    "TAG_FAMILIES",
    "CHARUCO_DICTIONARIES",
    "TAG_CORNER_ORDER",
]

FORMAT_NAME = "spiralpos.peer-pattern"
PHONE_PITCH_MM = 25.4 / 326.0  # the screen the default sizes are laid out for
FORMAT_VERSION = 1
PEER_KINDS = ("apriltag", "charuco")

# AprilTag family -> (OpenCV dictionary name, number of ids, cells across the black border)
TAG_FAMILIES = {"tag36h11": ("DICT_APRILTAG_36h11", 587, 8)}
# ChArUco dictionary -> (number of markers, cells across the marker including its border)
CHARUCO_DICTIONARIES = {"DICT_4X4_1000": (1000, 6), "DICT_5X5_1000": (1000, 7), "DICT_6X6_1000": (1000, 8)}

# The order in which pupil-apriltags reports the corners of a tag seen upright (tested in
# tests/peers/test_patterns.py by detecting the framebuffer itself): in screen terms,
# (right, top), (left, top), (left, bottom), (right, bottom) of the black square.
TAG_CORNER_ORDER = ((1, 0), (0, 0), (0, 1), (1, 1))


def _int_in(name: str, value, lo: int, hi: int) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not lo <= value <= hi:
        raise ConfigError(name, value, f"an integer in {lo} .. {hi}")
    return int(value)


@dataclass(frozen=True)
class TagGridDesign:
    """A grid of AprilTags, ids in row-major order from ``first_id``.

    Parameters
    ----------
    family : str
        AprilTag family; ``"tag36h11"``.
    cell_px : int
        LCD pixels per tag bit cell (a tag's black square is 8 cells across).
    pitch_px : int
        LCD pixels from one tag's top-left corner to the next one's, both axes.
    cols, rows : int or None
        Tags across and down; None fits as many as the screen takes.
    first_id : int
        Id of the top-left tag.
    """

    family: str = "tag36h11"
    cell_px: int = 2
    pitch_px: int = 35
    cols: int | None = None
    rows: int | None = None
    first_id: int = 0

    def check(self, screen: Screen) -> tuple[int, int]:
        """Validate against ``screen``; return (cols, rows) actually drawn."""
        if self.family not in TAG_FAMILIES:
            raise ConfigError("peer.family", self.family, f"one of {', '.join(TAG_FAMILIES)}")
        _, n_ids, cells = TAG_FAMILIES[self.family]
        _int_in("peer.cell_px", self.cell_px, 1, 1000)
        tag_px = cells * self.cell_px
        # a tag needs one white cell all round; neighbours may share it
        _int_in("peer.pitch_px", self.pitch_px, tag_px + self.cell_px, 100_000)
        cols = self.cols if self.cols is not None else screen.width_px // self.pitch_px
        rows = self.rows if self.rows is not None else screen.height_px // self.pitch_px
        _int_in("peer.cols", cols, 1, max(1, screen.width_px // self.pitch_px))
        _int_in("peer.rows", rows, 1, max(1, screen.height_px // self.pitch_px))
        _int_in("peer.first_id", self.first_id, 0, n_ids - 1)
        if self.first_id + cols * rows > n_ids:
            raise ConfigError(
                "peer.pitch_px",
                self.pitch_px,
                f"large enough for {cols} x {rows} tags to fit in the "
                f"{n_ids - self.first_id} ids of {self.family} from id {self.first_id}",
            )
        return cols, rows


@dataclass(frozen=True)
class CharucoDesign:
    """A ChArUco board (OpenCV's current, non-legacy layout) centred on the screen.

    Parameters
    ----------
    dictionary : str
        OpenCV ArUco dictionary name, e.g. ``"DICT_5X5_1000"``.
    square_px, marker_px : int
        Chessboard square and marker side, LCD pixels.
    squares_x, squares_y : int or None
        Squares across and down; None fits as many as the screen takes.
    """

    dictionary: str = "DICT_5X5_1000"
    square_px: int = 20
    marker_px: int = 14
    squares_x: int | None = None
    squares_y: int | None = None

    def check(self, screen: Screen) -> tuple[int, int]:
        """Validate against ``screen``; return (squares_x, squares_y) actually drawn."""
        if self.dictionary not in CHARUCO_DICTIONARIES:
            raise ConfigError("peer.dictionary", self.dictionary, f"one of {', '.join(CHARUCO_DICTIONARIES)}")
        n_markers, cells = CHARUCO_DICTIONARIES[self.dictionary]
        _int_in("peer.square_px", self.square_px, 4, 100_000)
        _int_in("peer.marker_px", self.marker_px, cells, self.square_px - 2)
        if self.marker_px % cells or (self.square_px - self.marker_px) % 2:
            raise ConfigError(
                "peer.marker_px",
                self.marker_px,
                f"a multiple of {cells} (the marker's cells) with an even margin "
                f"to square_px = {self.square_px}, so that every edge is on an LCD "
                f"pixel boundary",
            )
        sx = self.squares_x if self.squares_x is not None else screen.width_px // self.square_px
        sy = self.squares_y if self.squares_y is not None else screen.height_px // self.square_px
        _int_in("peer.squares_x", sx, 2, max(2, screen.width_px // self.square_px))
        _int_in("peer.squares_y", sy, 2, max(2, screen.height_px // self.square_px))
        if (sx * sy) // 2 > n_markers:
            raise ConfigError(
                "peer.square_px",
                self.square_px,
                f"large enough for the {(sx * sy) // 2} markers of {sx} x {sy} "
                f"squares to fit in the {n_markers} of {self.dictionary}",
            )
        return sx, sy


def _dictionary(name: str):
    import cv2

    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@dataclass(frozen=True)
class PeerPattern:
    """A peer fiducial pattern on a screen: what the twin renders and the layout to solve against.

    Like :class:`spiralpos.Pattern`, it has ``screen`` and an exact 8-bit ``framebuffer``,
    so :class:`spiralpos.twin.Twin` renders it unchanged.

    Parameters
    ----------
    screen : Screen
    kind : str
        ``"apriltag"`` or ``"charuco"``.
    design : TagGridDesign or CharucoDesign
    """

    screen: Screen = field(default_factory=Screen)
    kind: str = "apriltag"
    design: TagGridDesign | CharucoDesign = field(default_factory=TagGridDesign)

    def __post_init__(self):
        if self.kind not in PEER_KINDS:
            raise ConfigError("peer.kind", self.kind, f"one of {', '.join(PEER_KINDS)}")
        want = TagGridDesign if self.kind == "apriltag" else CharucoDesign
        if not isinstance(self.design, want):
            raise ConfigError("peer.design", type(self.design).__name__, want.__name__)
        self.design.check(self.screen)

    # -- geometry -------------------------------------------------------------------------
    @cached_property
    def grid_shape(self) -> tuple[int, int]:
        """(cols, rows) of tags, or (squares_x, squares_y) of the board."""
        return self.design.check(self.screen)

    @cached_property
    def origin_px(self) -> tuple[int, int]:
        """LCD (col, row) of the top-left corner of the drawing; it is centred on the screen."""
        cols, rows = self.grid_shape
        if self.kind == "apriltag":
            d = self.design
            tag_px = TAG_FAMILIES[d.family][2] * d.cell_px
            w = (cols - 1) * d.pitch_px + tag_px
            h = (rows - 1) * d.pitch_px + tag_px
        else:
            w = cols * self.design.square_px
            h = rows * self.design.square_px
        return ((self.screen.width_px - w) // 2, (self.screen.height_px - h) // 2)

    @cached_property
    def tag_corners_mm(self) -> dict[int, np.ndarray]:
        """Tag id -> (4, 2) screen mm of its black square's corners, in pupil-apriltags' order.

        For a ChArUco board, marker id -> (4, 2) in OpenCV's order (top-left, top-right,
        bottom-right, bottom-left of the upright marker).
        """
        p = self.screen.pitch_mm
        ox, oy = self.origin_px
        out: dict[int, np.ndarray] = {}
        if self.kind == "apriltag":
            d = self.design
            cols, rows = self.grid_shape
            tag_px = TAG_FAMILIES[d.family][2] * d.cell_px
            for r in range(rows):
                for c in range(cols):
                    x0, y0 = ox + c * d.pitch_px, oy + r * d.pitch_px
                    out[d.first_id + r * cols + c] = np.array(
                        [[(x0 + i * tag_px) * p, (y0 + j * tag_px) * p] for i, j in TAG_CORNER_ORDER]
                    )
        else:
            board = self.cv_board()
            for mid, obj in zip(board.getIds().ravel(), board.getObjPoints()):
                xy = np.asarray(obj, float).reshape(-1, 3)[:, :2]
                out[int(mid)] = (xy + (ox, oy)) * p
        return out

    @cached_property
    def charuco_corners_mm(self) -> np.ndarray:
        """(N, 2) screen mm of ChArUco corner id k in row k (empty for a tag grid)."""
        if self.kind != "charuco":
            return np.zeros((0, 2))
        xy = np.asarray(self.cv_board().getChessboardCorners(), float)[:, :2]
        return (xy + self.origin_px) * self.screen.pitch_mm

    def cv_board(self):
        """The OpenCV CharucoBoard, in units of LCD pixels (ChArUco only)."""
        import cv2

        if self.kind != "charuco":
            raise ConfigError("peer.kind", self.kind, "'charuco' for a ChArUco board")
        d = self.design
        return cv2.aruco.CharucoBoard(
            self.grid_shape, float(d.square_px), float(d.marker_px), _dictionary(d.dictionary)
        )

    # -- drawing ----------------------------------------------------------------------------
    @cached_property
    def framebuffer(self) -> np.ndarray:
        """The exact 8-bit framebuffer (rows, cols): 0 for ink, 255 for lit."""
        import cv2

        fb = np.full((self.screen.height_px, self.screen.width_px), 255, np.uint8)
        ox, oy = self.origin_px
        if self.kind == "apriltag":
            d = self.design
            dic = _dictionary(TAG_FAMILIES[d.family][0])
            cols, rows = self.grid_shape
            tag_px = TAG_FAMILIES[d.family][2] * d.cell_px
            for r in range(rows):
                for c in range(cols):
                    img = cv2.aruco.generateImageMarker(dic, d.first_id + r * cols + c, tag_px, borderBits=1)
                    x0, y0 = ox + c * d.pitch_px, oy + r * d.pitch_px
                    fb[y0 : y0 + tag_px, x0 : x0 + tag_px] = img
        else:
            sx, sy = self.grid_shape
            w, h = sx * self.design.square_px, sy * self.design.square_px
            img = self.cv_board().generateImage((w, h), marginSize=0, borderBits=1)
            fb[oy : oy + h, ox : ox + w] = img
        # generateImage* draw with nearest-neighbour cells; with whole-pixel cells it is 0/255
        fb[fb < 128] = 0
        fb[fb >= 128] = 255
        fb.setflags(write=False)
        return fb

    # -- persistence --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        cols, rows = self.grid_shape
        d = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "kind": self.kind,
            "screen": asdict(self.screen),
            "design": asdict(self.design),
            "grid_shape": [cols, rows],
            "origin_px": list(self.origin_px),
            "conventions": "screen frame: mm, origin top-left corner of LCD pixel (0,0), x right, "
            "y down; tag corners in pupil-apriltags' order for an upright tag "
            "(right-top, left-top, left-bottom, right-bottom); marker corners in "
            "OpenCV's order (top-left, top-right, bottom-right, bottom-left)",
            # rounded to 1e-10 mm (0.1 pm): far below anything measured, and half the file
            "tags": [{"id": k, "corners_mm": np.round(v, 10).tolist()} for k, v in sorted(self.tag_corners_mm.items())],
        }
        if self.kind == "charuco":
            d["charuco_corners"] = [
                {"id": i, "xy_mm": np.round(xy, 10).tolist()} for i, xy in enumerate(self.charuco_corners_mm)
            ]
        return d

    def save(self, out_dir) -> Path:
        """Write ``pattern.png`` and ``pattern.json`` (the layout) into ``out_dir``; return the json path."""
        import cv2

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        png = out / "pattern.png"
        if not cv2.imwrite(str(png), self.framebuffer):
            raise PatternFileError(f"{png}: could not write the PNG")
        d = self.to_dict()
        d["png"] = png.name
        d["png_sha256"] = hashlib.sha256(self.framebuffer.tobytes()).hexdigest()
        js = out / "pattern.json"
        # the header one field a line, the long layout lists one entry a line
        lists = {k: d.pop(k) for k in ("tags", "charuco_corners") if k in d}
        text = json.dumps(d, indent=1)[:-2]
        for k, items in lists.items():
            text += f',\n "{k}": [\n' + ",\n".join(json.dumps(it, separators=(",", ":")) for it in items) + "\n ]"
        js.write_text(text + "\n}\n")
        return js

    @classmethod
    def from_dict(cls, d: dict) -> PeerPattern:
        if d.get("format") != FORMAT_NAME:
            raise PatternFileError(f"format = {d.get('format')!r}: must be {FORMAT_NAME!r}")
        if d.get("format_version") != FORMAT_VERSION:
            raise PatternFileError(
                f"format_version = {d.get('format_version')!r}: this spiralpos reads version {FORMAT_VERSION}"
            )
        try:
            screen = Screen(**d["screen"])
            kind = d["kind"]
            design = (TagGridDesign if kind == "apriltag" else CharucoDesign)(**d["design"])
        except (KeyError, TypeError) as exc:
            raise PatternFileError(f"peer pattern.json is missing or has a malformed field: {exc}") from None
        return cls(screen, kind, design)


def load_peer_pattern(path) -> PeerPattern:
    """Load a peer pattern.json (or the directory holding it); the PNG is checked, not trusted.

    Parameters
    ----------
    path : str or PathLike
        The pattern.json, or its folder.

    Returns
    -------
    PeerPattern
        The pattern.

    Raises
    ------
    PatternFileError
        The file can not be read, is not a peer pattern.json, or its PNG checksum does not
        match the drawing.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "pattern.json"
    d = read_json_object(p, "pattern.json", PatternFileError)
    pat = PeerPattern.from_dict(d)
    if "png_sha256" in d and hashlib.sha256(pat.framebuffer.tobytes()).hexdigest() != d["png_sha256"]:
        raise PatternFileError(f"{p}: its PNG checksum does not match this version's drawing")
    return pat


def peer_preset(kind: str, screen: Screen | None = None) -> PeerPattern:
    """The peer pattern ``kind`` ("apriltag" or "charuco") sized for the default camera view.

    Parameters
    ----------
    kind : str
        ``"apriltag"`` or ``"charuco"``.
    screen : Screen, optional
        The screen (default the phone's): on other pitches the physical sizes are kept as
        close as whole LCD pixels allow.

    Returns
    -------
    PeerPattern
        The pattern (sizes in screen px).

    Raises
    ------
    ConfigError
        An unknown ``kind``.
    """
    scr = Screen() if screen is None else screen
    if kind not in PEER_KINDS:
        raise ConfigError("peer.kind", kind, f"one of {', '.join(PEER_KINDS)}")
    # the defaults are laid out for the phone screen's pitch; on other pitches keep the
    # physical sizes (and so the tags per view) as close as whole LCD pixels allow
    k = PHONE_PITCH_MM / scr.pitch_mm
    if kind == "apriltag":
        _, n_ids, cells = TAG_FAMILIES["tag36h11"]
        cell = max(1, round(2 * k))
        pitch = max(round(35 * k), cells * cell + cell)
        while (scr.width_px // pitch) * (scr.height_px // pitch) > n_ids:
            pitch += 1
        return PeerPattern(scr, "apriltag", TagGridDesign(cell_px=cell, pitch_px=pitch))
    n_markers, cells = CHARUCO_DICTIONARIES["DICT_5X5_1000"]
    cell = max(1, round(2 * k))
    marker = cells * cell
    square = max(round(20 * k), marker + 2)
    square += (square - marker) % 2
    while ((scr.width_px // square) * (scr.height_px // square)) // 2 > n_markers:
        square += 2
    return PeerPattern(scr, "charuco", CharucoDesign(square_px=square, marker_px=marker))
