"""One conformance suite for every Camera backend."""

import sys
import threading
import time
import types

import cv2
import numpy as np
import pytest

from spiralpos.devices.cameras import ImageFolderCamera, OpenCVCamera, extract_plane
from spiralpos.devices.cameras.genicam import GenICamCamera
from spiralpos.devices.simulators import Mount, SimStage, TwinCamera
from spiralpos.errors import ConfigError, DeviceError, DeviceTimeoutError


# -- a fake harvesters package ---------------------------------------------------------------
class _Comp:
    def __init__(self, img, fmt):
        self.data = img.reshape(-1)
        self.height, self.width = img.shape[:2]
        self.data_format = fmt


class _Buf:
    def __init__(self, img, fmt):
        self.payload = types.SimpleNamespace(components=[_Comp(img, fmt)])

    def __enter__(self):
        return self

    def __exit__(self, *a):
        pass


class TimeoutException(Exception):
    pass


class _Acquirer:
    stop_after = None

    def __init__(self):
        self.n = 0
        self.started = False

    def start(self):
        self.started = True

    def stop(self):
        self.started = False

    def destroy(self):
        pass

    def fetch(self, timeout):
        if self.stop_after is not None and self.n >= self.stop_after:
            time.sleep(min(timeout, 0.05))
            raise TimeoutException("GenTL timeout")
        self.n += 1
        img = np.zeros((6, 8, 3), np.uint8)
        img[..., 1] = self.n
        return _Buf(img, "RGB8")


class _Harvester:
    last = None

    def __init__(self):
        self.files = []
        self.device_info_list = []
        _Harvester.last = self

    def add_file(self, f):
        self.files.append(f)

    def update(self):
        self.device_info_list = ["cam0"]

    def create(self, i):
        self.ia = _Acquirer()
        return self.ia

    def reset(self):
        pass


@pytest.fixture
def fake_harvesters(monkeypatch):
    pkg = types.ModuleType("harvesters")
    core = types.ModuleType("harvesters.core")
    core.Harvester = _Harvester
    pkg.core = core
    monkeypatch.setitem(sys.modules, "harvesters", pkg)
    monkeypatch.setitem(sys.modules, "harvesters.core", core)
    return _Harvester


# -- backends ----------------------------------------------------------------------------------
def _folder(tmp_path):
    for i in range(6):
        img = np.zeros((12, 16, 3), np.uint8)
        img[..., 1] = 10 * i + 1  # green plane
        img[..., 2] = 200
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), img)
    return ImageFolderCamera(tmp_path)


def _video(tmp_path):
    path = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for i in range(6):
        w.write(np.full((24, 32, 3), 30 * i, np.uint8))
    w.release()
    return OpenCVCamera(str(path))


def _twin(tmp_path):
    st = SimStage(rng=np.random.default_rng(0), start_mm=(10.0, 10.0))
    return TwinCamera(st, Mount(), rng=np.random.default_rng(1), shape_hw=(12, 16))


def _genicam(tmp_path):
    return GenICamCamera(str(tmp_path / "producer.cti"))


BACKENDS = {"folder": _folder, "video": _video, "twin": _twin, "genicam": _genicam}


@pytest.fixture(params=list(BACKENDS))
def camera(request, tmp_path, fake_harvesters):
    cam = BACKENDS[request.param](tmp_path)
    yield cam
    cam.close()


def test_grab_before_open_is_an_error(camera):
    with pytest.raises(DeviceError, match="closed"):
        camera.grab()


def test_frames_are_2d_with_rising_index_and_time(camera):
    with camera:
        frames = [camera.grab() for _ in range(4)]
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert all(b.timestamp_s >= a.timestamp_s for a, b in zip(frames, frames[1:]))
    assert all(f.image.ndim == 2 and f.image.dtype in (np.uint8, np.uint16) for f in frames)
    assert not camera.is_open
    with pytest.raises(DeviceError):
        camera.grab()


def test_open_twice_and_close_twice_are_harmless(camera):
    camera.open()
    camera.open()
    camera.grab()
    camera.close()
    camera.close()


@pytest.mark.parametrize("t", [0, -1, float("nan")])
def test_bad_timeout_is_a_config_error(camera, t):
    with camera:
        with pytest.raises(ConfigError):
            camera.grab(t)


# -- stopping delivery: DeviceTimeoutError within a bounded time --------------------------------
class _StuckCapture:
    """A capture whose read() blocks (a camera that stopped delivering)."""

    def __init__(self, source):
        self.release_evt = threading.Event()
        self.n = 0

    def isOpened(self):
        return True

    def read(self):
        self.n += 1
        if self.n > 2:
            self.release_evt.wait(5.0)
            return False, None
        return True, np.full((4, 5, 3), self.n, np.uint8)

    def release(self):
        self.release_evt.set()


def test_opencv_camera_that_stops_times_out_bounded():
    cam = OpenCVCamera(0, capture_factory=_StuckCapture, timeout_s=0.2)
    with cam:
        cam.grab()
        cam.grab()
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match=r"no frame within 0\.2 s"):
            cam.grab()
        assert time.monotonic() - t0 < 1.0


def test_twin_camera_that_stops_times_out(tmp_path):
    cam = _twin(tmp_path)
    cam.stop_after = 1
    with cam:
        cam.grab()
        with pytest.raises(DeviceTimeoutError):
            cam.grab(0.5)


def test_genicam_camera_that_stops_times_out(tmp_path, fake_harvesters):
    cam = _genicam(tmp_path)
    with cam:
        cam.grab()
        fake_harvesters.last.ia.stop_after = 1
        with pytest.raises(DeviceTimeoutError):
            cam.grab(0.1)


def test_genicam_without_harvesters_is_one_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "harvesters", None)
    monkeypatch.setitem(sys.modules, "harvesters.core", None)
    with pytest.raises(DeviceError, match="needs harvesters"):
        GenICamCamera("x.cti").open()


def test_missing_webcam_is_an_error_not_a_silent_capture():
    # cv2.VideoCapture(index) without a camera does not raise; isOpened() is False.
    class Closed:
        def __init__(self, src):
            pass

        def isOpened(self):
            return False

        def release(self):
            pass

    with pytest.raises(DeviceError, match="can not open camera"):
        OpenCVCamera(0, capture_factory=Closed).open()
    with pytest.raises(DeviceError, match="no such file"):
        OpenCVCamera("/nonexistent/video.avi").open()


def test_video_end_and_folder_end_are_device_errors(tmp_path):
    cam = _video(tmp_path)
    with cam:
        for _ in range(6):
            cam.grab()
        with pytest.raises(DeviceError, match="ended"):
            cam.grab()
    cam.loop = True
    with cam:
        assert len([cam.grab() for _ in range(8)]) == 8


def test_colour_plane_choice(tmp_path):
    cam = _folder(tmp_path)
    with cam:
        assert int(cam.grab().image[0, 0]) == 1  # green of frame 0
    cam.plane = "red"
    with cam:
        assert int(cam.grab().image[0, 0]) == 200
    bgr = np.zeros((2, 2, 3), np.uint8)
    bgr[..., 0] = 100  # blue
    assert extract_plane(bgr, "blue")[0, 0] == 100
    assert extract_plane(bgr, "grey")[0, 0] == round(0.114 * 100)
    with pytest.raises(ConfigError):
        extract_plane(bgr, "purple")


def test_twin_camera_faults(tmp_path):
    cam = _twin(tmp_path)
    cam.drop_probability = 0.5
    with cam:
        frames = [cam.grab() for _ in range(200)]
    blank = sum(not f.image.any() for f in frames)
    assert 70 < blank < 130 and cam.frames_dropped == blank
    assert all(f.truth is not None for f in frames)
    cam = _twin(tmp_path)
    cam.freeze_after = 3
    with cam:
        frames = [cam.grab() for _ in range(6)]
    assert [f.index for f in frames] == [0, 1, 2, 2, 2, 2]
