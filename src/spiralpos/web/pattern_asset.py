"""The pattern the display page shows: its PNG and JSON as bytes, read once at start-up.

Serving bytes held in memory (not a path on disk) is what makes path traversal through
the pattern routes impossible: no request ever reaches the file system.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from ..errors import PatternFileError
from ..pattern import Pattern, load_pattern

__all__ = ["PatternAsset", "load_pattern_asset", "pattern_asset_from"]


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

    Raises
    ------
    PatternFileError
        If the pattern can not be read or its PNG is missing or does not match the JSON.
    """
    if path is None:
        from ..presets import pattern_preset

        return pattern_asset_from(pattern_preset("default"), origin="built-in default")
    p = Path(path)
    pat = load_pattern(p)   # checks the format and the PNG's size and checksum
    if pat.png_path is None:
        raise PatternFileError(f"{p}: pattern.json names no pattern.png beside it; render one "
                               "with `spiralpos pattern --out DIR`")
    png = Path(pat.png_path).read_bytes()
    js = (p / "pattern.json" if p.is_dir() else p).read_bytes()
    return PatternAsset(pat, png, js, pat.screen.width_px, pat.screen.height_px,
                        str(Path(pat.png_path).parent))


def pattern_asset_from(pattern: Pattern, *, origin: str = "in memory") -> PatternAsset:
    """Encode a pattern held in memory (the PNG is lossless: the exact framebuffer)."""
    import cv2

    fb = pattern.framebuffer
    ok, buf = cv2.imencode(".png", fb)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 array
        raise PatternFileError("could not encode the pattern as PNG")
    d = pattern.to_dict()
    d["png"] = "pattern.png"
    d["png_sha256"] = hashlib.sha256(fb.tobytes()).hexdigest()
    js = (json.dumps(d, indent=2) + "\n").encode()
    return PatternAsset(pattern, buf.tobytes(), js, pattern.screen.width_px,
                        pattern.screen.height_px, origin)
