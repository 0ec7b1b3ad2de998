"""GenICam cameras through ``harvesters`` (an optional extra: ``spiralpos[genicam]``).

A GenTL producer (a ``.cti`` file from the camera maker, or e.g. the open mvGenTL
producer) is loaded, the camera ``device_index`` is opened and streams; a grab fetches
one buffer with a timeout (a camera that stops delivering raises DeviceTimeoutError).
Mono8/Mono10/Mono12/Mono16 come out as they are; RGB8 and BGR8 give the chosen plane.
"""

from __future__ import annotations

import time

import numpy as np

from ...errors import ConfigError, DeviceError, DeviceTimeoutError
from ..abc import Camera, Frame
from .opencv import PLANES, extract_plane

__all__ = ["GenICamCamera"]


def _harvester_class():
    try:
        from harvesters.core import Harvester
    except ImportError:
        raise DeviceError("the GenICam backend needs harvesters: pip install 'spiralpos[genicam]'") from None
    return Harvester


class GenICamCamera(Camera):
    """A GenICam camera.

    Parameters
    ----------
    cti_path : str
        GenTL producer file.
    device_index : int
        Which of the producer's cameras.
    plane : str
        Colour plane for colour pixel formats.
    timeout_s : float
        Bound on one grab.
    """

    def __init__(self, cti_path: str, *, device_index: int = 0, plane: str = "green", timeout_s: float = 2.0):
        super().__init__()
        if plane not in PLANES:
            raise ConfigError("camera.plane", plane, f"one of {', '.join(PLANES)}")
        self.cti_path = str(cti_path)
        self.device_index = int(device_index)
        self.plane = plane
        self.timeout_s = float(timeout_s)
        self._h = None
        self._ia = None
        self._index = 0

    def _open_device(self) -> None:
        Harvester = _harvester_class()
        h = Harvester()
        try:
            h.add_file(self.cti_path)
            h.update()
            n = len(h.device_info_list)
            if self.device_index >= n:
                raise DeviceError(f"GenICam: camera {self.device_index} not found ({n} camera(s) on {self.cti_path})")
            create = getattr(h, "create", None) or h.create_image_acquirer
            ia = create(self.device_index)
            ia.start()
        except DeviceError:
            h.reset()
            raise
        except Exception as exc:
            h.reset()
            raise DeviceError(f"GenICam ({self.cti_path}): {exc}") from None
        self._h, self._ia = h, ia
        self._index = 0

    def _close_device(self) -> None:
        ia, self._ia = self._ia, None
        h, self._h = self._h, None
        try:
            if ia is not None:
                ia.stop()
                ia.destroy()
        finally:
            if h is not None:
                h.reset()

    def _grab(self, timeout_s: float) -> Frame:
        try:
            with self._ia.fetch(timeout=timeout_s) as buf:
                comp = buf.payload.components[0]
                fmt = str(getattr(comp, "data_format", "Mono8"))
                h, w = int(comp.height), int(comp.width)
                data = np.asarray(comp.data)
                if fmt.startswith("Mono"):
                    img = data.reshape(h, w).copy()
                elif fmt in ("RGB8", "BGR8"):
                    img = extract_plane(data.reshape(h, w, 3), self.plane, order=fmt[:3].lower())
                else:
                    raise DeviceError(f"GenICam pixel format {fmt} is not supported (use Mono or RGB8/BGR8)")
        except DeviceError:
            raise
        except Exception as exc:
            if "timeout" in type(exc).__name__.lower():
                raise DeviceTimeoutError(f"GenICam camera: no frame within {timeout_s:g} s") from None
            raise DeviceError(f"GenICam camera: {exc}") from None
        frame = Frame(img, time.monotonic(), self._index)
        self._index += 1
        return frame
