"""An image file's size from its header, read before anything is decoded.

A 30000 x 30000 PNG of 875 KB decodes to 1.86 GB: the pixel count has to be known, and
refused, before the decoder runs.  PNG, JPEG, TIFF, BMP and PGM headers are read here (a few
hundred bytes at most, a JPEG's markers up to its frame header); anything else is refused.
"""

from __future__ import annotations

import os
import stat
import struct
from pathlib import Path

__all__ = ["image_header_size", "check_image_file", "MAX_IMAGE_PIXELS"]

#: the largest frame a camera source reads (a 50 MP sensor)
MAX_IMAGE_PIXELS = 50_000_000


def _png(fh):
    head = fh.read(24)
    if len(head) == 24 and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    return None


def _jpeg(fh):
    fh.read(2)
    for _ in range(10_000):  # markers before the frame header, bounded
        b = fh.read(1)
        while b and b != b"\xff":
            b = fh.read(1)
        while b == b"\xff":
            b = fh.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue
        seg = fh.read(2)
        if len(seg) < 2:
            return None
        n = struct.unpack(">H", seg)[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            sof = fh.read(5)
            if len(sof) < 5:
                return None
            h, w = struct.unpack(">HH", sof[1:5])
            return (w, h)
        if n < 2:
            return None
        fh.seek(n - 2, os.SEEK_CUR)
    return None


def _tiff(fh):
    head = fh.read(8)
    order = "<" if head[:2] == b"II" else ">"
    (ifd,) = struct.unpack(order + "I", head[4:8])
    fh.seek(ifd)
    raw = fh.read(2)
    if len(raw) < 2:
        return None
    (count,) = struct.unpack(order + "H", raw)
    size = {}
    for _ in range(min(count, 4096)):
        e = fh.read(12)
        if len(e) < 12:
            return None
        tag, typ = struct.unpack(order + "HH", e[:4])
        if tag in (256, 257):
            val = struct.unpack(order + ("H" if typ == 3 else "I"), e[8:10] if typ == 3 else e[8:12])[0]
            size[tag] = val
    return (size[256], size[257]) if 256 in size and 257 in size else None


def _bmp(fh):
    head = fh.read(26)
    if len(head) < 26:
        return None
    w, h = struct.unpack("<ii", head[18:26])
    return (abs(w), abs(h))


def _pgm(fh):
    data = fh.read(256)
    toks = []
    for line in data.split(b"\n"):
        line = line.split(b"#")[0]
        toks += line.split()
        if len(toks) >= 3:
            break
    try:
        return (int(toks[1]), int(toks[2]))
    except (IndexError, ValueError):
        return None


def image_header_size(path) -> tuple[int, int] | None:
    """(width, height) of an image file from its header, or None if it is none we read.

    Parameters
    ----------
    path : str or Path
        A PNG, JPEG, TIFF, BMP or PGM file.

    Returns
    -------
    tuple of int, or None
        The size in pixels, read without decoding.
    """
    with open(path, "rb") as fh:
        magic = fh.read(8)
        fh.seek(0)
        try:
            if magic.startswith(b"\x89PNG\r\n\x1a\n"):
                return _png(fh)
            if magic.startswith(b"\xff\xd8"):
                return _jpeg(fh)
            if magic[:4] in (b"II*\x00", b"MM\x00*"):
                return _tiff(fh)
            if magic.startswith(b"BM"):
                return _bmp(fh)
            if magic[:2] in (b"P2", b"P5"):
                return _pgm(fh)
        except (struct.error, OSError, ValueError):
            return None
    return None


def check_image_file(path, *, max_pixels: int = MAX_IMAGE_PIXELS) -> tuple[int, int]:
    """The size of an image file that may be decoded: a regular file (no FIFO or device),
    a header we read, at most ``max_pixels``.

    Parameters
    ----------
    path : str or Path
        The image file.
    max_pixels : int
        The largest width x height accepted.

    Returns
    -------
    tuple of int
        (width, height).

    Raises
    ------
    DeviceError
        One line saying which check failed.
    """
    from ...errors import DeviceError

    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise DeviceError(f"{p}: can not read ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise DeviceError(f"{p}: not a regular file (FIFOs and devices are refused)")
    size = image_header_size(p)
    if size is None:
        raise DeviceError(f"{p}: not a PNG, JPEG, TIFF, BMP or PGM image with a readable header")
    w, h = size
    if w <= 0 or h <= 0 or w * h > max_pixels:
        raise DeviceError(f"{p}: {w} x {h} px, more than {max_pixels} pixels (refused before decoding)")
    return (w, h)
