"""The pattern the display page shows: its PNG and JSON as bytes, read once at start-up.

Serving bytes held in memory (not a path on disk) is what makes path traversal through
the pattern routes impossible: no request ever reaches the file system.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from ..errors import PatternFileError, SpiralposError
from ..pattern import Pattern, load_pattern

__all__ = ["PatternAsset", "load_pattern_asset", "pattern_asset_from", "png_header_size"]

MAX_PATTERN_JSON_BYTES = 1 << 20  # a pattern.json is about 1 KB
MAX_PNG_BYTES = 64 << 20
MAX_SCREEN_PIXELS = 8192 * 8192
MAX_ZONES = 1000


def png_header_size(path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR, read without decoding; PatternFileError if not a PNG.

    Parameters
    ----------
    path : str or PathLike
        The file.

    Returns
    -------
    (int, int)
        The image's width and height, px.

    Raises
    ------
    PatternFileError
        The file is not a PNG.
    """
    with open(path, "rb") as fh:
        head = fh.read(24)
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise PatternFileError(f"{path}: not a PNG file")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _precheck(p: Path) -> None:
    """pattern.json and its pattern.png, checked before either is parsed or decoded: regular
    files of bounded size, the PNG inside the pattern's own folder, sizes that agree."""
    from ..jsonfile import check_regular_file, read_json_object

    js = p / "pattern.json" if p.is_dir() else p
    check_regular_file(js, "pattern.json", PatternFileError, MAX_PATTERN_JSON_BYTES)
    d = read_json_object(js, "pattern.json", PatternFileError)
    design = d.get("pattern")
    zones = design.get("zones") if isinstance(design, dict) else None
    if isinstance(zones, list) and len(zones) > MAX_ZONES:
        raise PatternFileError(f"{js}: {len(zones)} zones, more than {MAX_ZONES}")
    name = d.get("png")
    if not isinstance(name, str):
        return
    folder = js.parent.resolve()
    png = (js.parent / name).resolve()
    if png.parent != folder:
        raise PatternFileError(f"{js}: png {name!r} is not a file in the pattern's own folder")
    if not png.exists():
        return  # load_pattern says what is missing
    check_regular_file(png, "pattern.png", PatternFileError, MAX_PNG_BYTES)
    w, h = png_header_size(png)
    scr = d.get("screen") if isinstance(d.get("screen"), dict) else {}
    want = (scr.get("width_px"), scr.get("height_px"))
    if w * h > MAX_SCREEN_PIXELS:
        raise PatternFileError(f"{png}: {w} x {h} px, more than {MAX_SCREEN_PIXELS} pixels")
    if all(isinstance(v, int) for v in want) and (w, h) != want:
        raise PatternFileError(f"{png}: {w} x {h} px, pattern.json says {want[0]} x {want[1]}")


@dataclass(frozen=True)
class PatternAsset:
    """A pattern ready to serve.

    Parameters
    ----------
    pattern : Pattern
        The pattern (for the monitor's overlay).
    png : bytes
        pattern.png exactly as on disk (or as encoded for the built-in default).
    json : bytes
        pattern.json.
    width_px, height_px : int
        Size of the PNG, device pixels it must cover.
    origin : str
        Where it came from, for messages: a directory or ``"built-in default"``.
    """

    pattern: Pattern
    png: bytes
    json: bytes
    width_px: int
    height_px: int
    origin: str

    @property
    def png_sha256(self) -> str:
        return hashlib.sha256(self.png).hexdigest()


def load_pattern_asset(path=None) -> PatternAsset:
    """Read the pattern in ``path`` (a directory or its pattern.json); the default if None.

    Parameters
    ----------
    path : str or PathLike, optional
        The pattern's folder or its pattern.json; None: the built-in default pattern.

    Returns
    -------
    PatternAsset
        The pattern with its PNG and JSON bytes.

    Raises
    ------
    PatternFileError
        If the pattern can not be read or its PNG is missing or does not match the JSON.
    """
    if path is None:
        from ..presets import pattern_preset

        return pattern_asset_from(pattern_preset("default"), origin="built-in default")
    p = Path(path)
    _precheck(p)  # bounded: before anything is decoded
    try:
        pat = load_pattern(p)  # checks the format and the PNG's size and checksum
    except SpiralposError:
        raise
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError) as exc:
        # a field of the wrong kind ("centre_mm": "ab"): one line, not a traceback
        raise PatternFileError(f"{p}: not a valid pattern.json ({type(exc).__name__}: {str(exc)[:200]})") from None
    if pat.png_path is None:
        raise PatternFileError(
            f"{p}: pattern.json names no pattern.png beside it; render one with `spiralpos pattern --out DIR`"
        )
    png = Path(pat.png_path).read_bytes()
    js = (p / "pattern.json" if p.is_dir() else p).read_bytes()
    return PatternAsset(pat, png, js, pat.screen.width_px, pat.screen.height_px, str(Path(pat.png_path).parent))


def pattern_asset_from(pattern: Pattern, *, origin: str = "in memory") -> PatternAsset:
    """Encode a pattern held in memory (the PNG is lossless: the exact framebuffer; RGB with
    the one primary lit for a single-primary pattern, :attr:`Pattern.display_image`).

    Parameters
    ----------
    pattern : Pattern
        The pattern.
    origin : str
        Where it came from, for messages.

    Returns
    -------
    PatternAsset
        The pattern with its PNG and pattern.json bytes (the PNG's checksum in the JSON).
    """
    import cv2

    img = pattern.display_image
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 array
        raise PatternFileError("could not encode the pattern as PNG")
    d = pattern.to_dict()
    d["png"] = "pattern.png"
    d["png_sha256"] = pattern.display_sha256
    js = (json.dumps(d, indent=2) + "\n").encode()
    return PatternAsset(pattern, buf.tobytes(), js, pattern.screen.width_px, pattern.screen.height_px, origin)
