"""Frames from OpenCV: a webcam (index), a video file, or a folder of images replayed.

The paper's front end starts with a colour-plane extraction; ``plane`` picks it
('green' by default: on an RGB-stripe LCD the green sub-pixel sits at the pixel centre,
design notes section 4), or 'red', 'blue', 'grey' (luma).  OpenCV delivers BGR, even for
grey files; a frame is always the 2-D chosen plane.

``cv2.VideoCapture`` does not raise for a missing camera (``isOpened()`` is False): that
is turned into a DeviceError here.  ``read()`` can block for ever on a dead camera, so it
runs in a worker thread and a grab waits at most its timeout (DeviceTimeoutError).
"""

from __future__ import annotations

import concurrent.futures as _cf
import time
from pathlib import Path

import numpy as np

from ...errors import ConfigError, DeviceError, DeviceTimeoutError
from ..abc import Camera, Frame
from .imageheader import check_image_file

__all__ = ["PLANES", "extract_plane", "OpenCVCamera", "ImageFolderCamera", "IMAGE_SUFFIXES"]

PLANES = ("green", "red", "blue", "grey")
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg", ".pgm")


def extract_plane(image: np.ndarray, plane: str = "green", *, order: str = "bgr") -> np.ndarray:
    """The 2-D colour plane of an image (H x W x 3 or 4 in ``order``, or already 2-D).

    Parameters
    ----------
    image : ndarray
        (H, W), or (H, W, 3) / (H, W, 4) in ``order``, DN.
    plane : str
        ``"green"``, ``"red"``, ``"blue"`` or ``"grey"`` (ITU-R BT.601 luma, rounded).
    order : str
        The channels' order, ``"bgr"`` or ``"rgb"``.

    Returns
    -------
    ndarray (H, W)
        The plane, in the image's dtype, DN (a 2-D image as it is).

    Raises
    ------
    ConfigError
        An unknown ``plane``.
    DeviceError
        The image is not (H, W) or (H, W, 3 or 4).
    """
    if plane not in PLANES:
        raise ConfigError("camera.plane", plane, f"one of {', '.join(PLANES)}")
    img = np.asarray(image)
    if img.ndim == 2:
        return img
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise DeviceError(f"camera delivered an image of shape {img.shape}, not H x W (x 3)")
    idx = {"bgr": {"blue": 0, "green": 1, "red": 2}, "rgb": {"red": 0, "green": 1, "blue": 2}}[order]
    if plane == "grey":
        b, g, r = (img[..., idx[c]].astype(np.float32) for c in ("blue", "green", "red"))
        y = 0.114 * b + 0.587 * g + 0.299 * r  # ITU-R BT.601 luma
        return np.clip(np.rint(y), 0, np.iinfo(img.dtype).max).astype(img.dtype)
    return np.ascontiguousarray(img[..., idx[plane]])


class OpenCVCamera(Camera):
    """A ``cv2.VideoCapture`` source.

    Parameters
    ----------
    source : int or str
        Webcam index, or a video file path (or anything VideoCapture opens).
    plane : str
        Colour plane, see :data:`PLANES`.
    timeout_s : float
        Bound on one grab.
    loop : bool
        Rewind a video file at its end instead of raising.
    capture_factory : callable, optional
        ``capture_factory(source) -> capture`` (default ``cv2.VideoCapture``).
    """

    def __init__(
        self, source, *, plane: str = "green", timeout_s: float = 2.0, loop: bool = False, capture_factory=None
    ):
        super().__init__()
        if plane not in PLANES:
            raise ConfigError("camera.plane", plane, f"one of {', '.join(PLANES)}")
        self.source = source
        self.plane = plane
        self.timeout_s = float(timeout_s)
        self.loop = bool(loop)
        self._factory = capture_factory
        self._cap = None
        self._pool = None
        self._index = 0
        self._is_file = isinstance(source, (str, Path)) and Path(source).is_file()

    def _open_device(self) -> None:
        if self._factory is None:
            import cv2

            if (
                isinstance(self.source, (str, Path))
                and not str(self.source).isdigit()
                and "://" not in str(self.source)
                and not Path(self.source).exists()
            ):
                raise DeviceError(f"camera source {self.source!s}: no such file")
            src = int(self.source) if str(self.source).isdigit() else str(self.source)
            cap = cv2.VideoCapture(src)
        else:
            cap = self._factory(self.source)
        if not cap.isOpened():
            cap.release()
            raise DeviceError(
                f"can not open camera {self.source!r} (OpenCV VideoCapture did not "
                f"open it: no such camera, unreadable file, or no permission)"
            )
        self._cap = cap
        self._pool = _cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="OpenCVCamera")
        self._index = 0

    def _close_device(self) -> None:
        cap, self._cap = self._cap, None
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        if cap is not None:
            cap.release()

    def _grab(self, timeout_s: float) -> Frame:
        deadline = time.monotonic() + timeout_s
        rewound = False
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise DeviceTimeoutError(f"camera {self.source!r}: no frame within {timeout_s:g} s")
            fut = self._pool.submit(self._cap.read)
            try:
                ok, img = fut.result(timeout=left)
            except _cf.TimeoutError:
                # The worker is stuck in read(); a new one is needed for the next grab.
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = _cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="OpenCVCamera")
                raise DeviceTimeoutError(f"camera {self.source!r}: no frame within {timeout_s:g} s") from None
            if ok and img is not None:
                break
            if self._is_file:
                if self.loop and not rewound:
                    import cv2

                    self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    rewound = True
                    continue
                raise DeviceError(f"video {self.source!s} ended after {self._index} frames")
            time.sleep(min(0.01, max(0.0, deadline - time.monotonic())))
        t = time.monotonic()
        frame = Frame(extract_plane(img, self.plane), t, self._index)
        self._index += 1
        return frame


class ImageFolderCamera(Camera):
    """Replays the images of a folder, in name order, as frames.

    Parameters
    ----------
    folder : str or Path
        Folder with images (``IMAGE_SUFFIXES``).
    plane : str
        Colour plane.
    loop : bool
        Start again after the last image instead of raising DeviceError.
    """

    def __init__(self, folder, *, plane: str = "green", loop: bool = False, timeout_s: float = 2.0):
        super().__init__()
        if plane not in PLANES:
            raise ConfigError("camera.plane", plane, f"one of {', '.join(PLANES)}")
        self.folder = Path(folder)
        self.plane = plane
        self.loop = bool(loop)
        self.timeout_s = float(timeout_s)
        self.files: list[Path] = []
        self._index = 0

    def _open_device(self) -> None:
        if not self.folder.is_dir():
            raise DeviceError(f"image folder {self.folder}: not a folder")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise DeviceError(f"image folder {self.folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self._index = 0

    def _close_device(self) -> None:
        pass

    def _grab(self, timeout_s: float) -> Frame:
        import cv2

        k = self._index
        if k >= len(self.files):
            if not self.loop:
                raise DeviceError(f"replay of {self.folder} ended after {len(self.files)} images")
            k %= len(self.files)
        path = self.files[k]
        check_image_file(path)  # a FIFO, a device or a decompression bomb: refused unread
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DeviceError(f"{path}: OpenCV can not read this image")
        frame = Frame(extract_plane(img, self.plane), time.monotonic(), self._index)
        self._index += 1
        return frame
