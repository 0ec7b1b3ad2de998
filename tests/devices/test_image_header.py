"""Image files are measured from their header before anything is decoded (issue 25)."""

import os
import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.devices.cameras import ImageFolderCamera
from spiralpos.devices.cameras.imageheader import check_image_file, image_header_size
from spiralpos.errors import DeviceError


@pytest.mark.parametrize("ext", ["png", "jpg", "tif", "bmp", "pgm"])
@pytest.mark.parametrize("shape, dtype", [((37, 53), np.uint8), ((21, 33, 3), np.uint8), ((21, 33), np.uint16)])
def test_header_size_matches_the_decoded_image(tmp_path, ext, shape, dtype):
    if dtype == np.uint16 and ext in ("jpg", "bmp"):
        pytest.skip("8-bit only format")
    img = (np.random.default_rng(0).random(shape) * 200).astype(dtype)
    p = tmp_path / f"a.{ext}"
    if ext == "pgm" and len(shape) == 3:
        img = img[..., 0]
    assert cv2.imwrite(str(p), img)
    back = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert image_header_size(p) == (back.shape[1], back.shape[0])


def _bomb_png(path, w, h):
    """A valid PNG header announcing w x h 16-bit RGB pixels, with almost no data."""
    ihdr = struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0)
    chunk = lambda t, d: struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d))  # noqa: E731
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")
    )


def test_a_decompression_bomb_and_a_fifo_are_refused_unread(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    _bomb_png(folder / "a_bomb.png", 20000, 20000)  # 4.7 GB decoded, 24.5 s: before
    os.mkfifo(folder / "b_fifo.png")  # used to hang the reader
    cv2.imwrite(str(folder / "c_ok.png"), np.zeros((8, 8), np.uint8))
    cam = ImageFolderCamera(folder, plane="grey").open()
    with pytest.raises(DeviceError, match="more than 50000000 pixels"):
        cam.grab()
    cam._index = 1
    with pytest.raises(DeviceError, match="not a regular file"):
        cam.grab()
    cam._index = 2
    assert cam.grab().image.shape == (8, 8)
    with pytest.raises(DeviceError, match="readable header"):
        (tmp_path / "x.png").write_bytes(b"not an image at all")
        check_image_file(tmp_path / "x.png")


@given(st.binary(max_size=300))
@settings(max_examples=100, deadline=None)
def test_any_bytes_give_a_size_or_none(tmp_path_factory, data):
    for magic in (b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8", b"II*\x00", b"MM\x00*", b"BM", b"P5"):
        p = tmp_path_factory.mktemp("h") / "f"
        p.write_bytes(magic + data)
        r = image_header_size(p)
        assert r is None or (len(r) == 2 and all(isinstance(v, int) for v in r))
