"""The twin camera: frames of what a simulated stage's camera looks at.

The camera rides on the stage; a :class:`Mount` says where on the screen it looks for a
given physical carriage position (the stage axes are turned by ``angle_rad`` against the
screen axes, may be mirrored, and are offset), and how the camera itself is turned and
scaled.  The stage-to-screen calibration has to find exactly these numbers.

A frame is rendered by an injected ``renderer(pose, rng) -> image`` (normally the digital
twin of the screen and camera, :func:`twin_renderer`).  Without one the camera returns a
small flat frame that carries the true pose (``Frame.truth``), which is all a
truth-based stub locator needs, and which keeps controller tests fast.

Injected faults, all seeded: ``drop_probability`` (a dropped frame arrives blank),
``freeze_after`` (after that many frames the camera repeats its last frame forever, with
the same index and timestamp), ``stop_after`` (after that many frames no frame arrives:
``grab`` raises DeviceTimeoutError after its timeout, in simulated time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ...errors import ConfigError, DeviceTimeoutError
from ...pose import Pose
from ..abc import Camera, Frame
from .clock import SimClock

__all__ = ["Mount", "TwinCamera", "twin_renderer"]


@dataclass(frozen=True)
class Mount:
    """How the stage carries the camera over the screen.

    The screen point at the frame centre for carriage position (sx, sy) mm is
    ``offset_mm + R(angle_rad) @ (sx, flip * sy)`` with flip = -1 for a mirrored y axis.

    Parameters
    ----------
    offset_mm : (float, float)
        Screen point seen at carriage (0, 0), mm.
    angle_rad : float
        Angle of the stage x axis to the screen x axis, rad.
    mirror_y : bool
        True if the stage y axis runs against the screen y axis after the rotation.
    camera_theta_rad : float
        The camera's own rotation (pose theta), rad.
    scale_mm_per_px : float
        Object-space pixel size, mm.
    """

    offset_mm: tuple[float, float] = (19.25, 3.5)
    angle_rad: float = 0.004
    mirror_y: bool = False
    camera_theta_rad: float = 0.012
    scale_mm_per_px: float = 0.0052

    def __post_init__(self):
        for name in ("angle_rad", "camera_theta_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"mount.{name}", getattr(self, name), "finite")
        if len(self.offset_mm) != 2 or not all(math.isfinite(v) for v in self.offset_mm):
            raise ConfigError("mount.offset_mm", self.offset_mm, "two finite numbers")
        if not (math.isfinite(self.scale_mm_per_px) and self.scale_mm_per_px > 0):
            raise ConfigError("mount.scale_mm_per_px", self.scale_mm_per_px, "> 0")

    @property
    def matrix(self) -> np.ndarray:
        """2 x 2 map from carriage mm to screen mm."""
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        f = -1.0 if self.mirror_y else 1.0
        return np.array([[c, -s * f], [s, c * f]])

    def screen_mm(self, carriage_mm) -> np.ndarray:
        return np.asarray(self.offset_mm, float) + self.matrix @ np.asarray(carriage_mm, float)

    def carriage_mm(self, screen_mm) -> np.ndarray:
        return np.linalg.solve(self.matrix, np.asarray(screen_mm, float) - np.asarray(self.offset_mm))

    def pose(self, carriage_mm) -> Pose:
        x, y = self.screen_mm(carriage_mm)
        return Pose(float(x), float(y), self.camera_theta_rad, self.scale_mm_per_px)


def twin_renderer(twin) -> Callable:
    """Wrap a :class:`spiralpos.twin.Twin` as a renderer ``(pose, rng) -> image``.

    Parameters
    ----------
    twin : Twin
        The digital twin.

    Returns
    -------
    callable
        ``render(pose, rng)``: the twin's camera frame (DN) at ``pose`` (mm, rad, mm / px),
        its noise drawn from the numpy Generator ``rng``.
    """

    def render(pose, rng):
        return twin.render(pose, rng).image

    return render


class TwinCamera(Camera):
    """A simulated camera on a simulated stage.

    Parameters
    ----------
    stage : SimStage
        The stage it rides on (its true carriage position decides the view).
    mount : Mount
        Geometry of stage and camera over the screen.
    rng : numpy.random.Generator
        Source of every random draw (sensor noise, dropped frames).
    renderer : callable, optional
        ``renderer(pose, rng) -> 2-D image``; None gives flat ``shape_hw`` frames with the
        truth attached.
    shape_hw : (int, int)
        Frame size of the flat frames (a renderer decides its own).
    clock : SimClock, optional
        Defaults to the stage's clock.
    frame_period_s : float
        Simulated time one frame takes (exposure and read-out).
    drop_probability, freeze_after, stop_after :
        Injected faults, see the module docstring.
    """

    def __init__(
        self,
        stage,
        mount: Mount,
        *,
        rng: np.random.Generator,
        renderer=None,
        shape_hw=(8, 8),
        clock: SimClock | None = None,
        frame_period_s: float = 1 / 30,
        drop_probability: float = 0.0,
        freeze_after: int | None = None,
        stop_after: int | None = None,
        timeout_s: float = 2.0,
    ):
        super().__init__()
        if not isinstance(rng, np.random.Generator):
            raise ConfigError("camera.rng", rng, "a numpy.random.Generator")
        if not (isinstance(drop_probability, (int, float)) and 0 <= drop_probability < 1):
            raise ConfigError("camera.drop_probability", drop_probability, "in [0, 1)")
        if not (math.isfinite(frame_period_s) and frame_period_s > 0):
            raise ConfigError("camera.frame_period_s", frame_period_s, "> 0")
        for name, v in (("freeze_after", freeze_after), ("stop_after", stop_after)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise ConfigError(f"camera.{name}", v, "None or an integer >= 0")
        self.stage = stage
        self.mount = mount
        self.rng = rng
        self.renderer = renderer
        self.shape_hw = tuple(int(v) for v in shape_hw)
        self.clock = clock if clock is not None else stage.clock
        self.frame_period_s = float(frame_period_s)
        self.drop_probability = float(drop_probability)
        self.freeze_after = freeze_after
        self.stop_after = stop_after
        self.timeout_s = float(timeout_s)
        self.frames_dropped = 0
        self._index = 0
        self._last: Frame | None = None

    def _open_device(self) -> None:
        self._index = 0
        self._last = None

    def _close_device(self) -> None:
        pass

    def true_pose(self) -> Pose:
        return self.mount.pose(self.stage.true_position_mm())

    def _grab(self, timeout_s: float) -> Frame:
        if self.stop_after is not None and self._index >= self.stop_after:
            self.clock.advance(timeout_s)
            raise DeviceTimeoutError(
                f"twin camera: no frame within {timeout_s:g} s (stopped after {self.stop_after} frames)"
            )
        if self.freeze_after is not None and self._index >= self.freeze_after and self._last is not None:
            self.clock.advance(self.frame_period_s)
            return self._last
        t = self.clock.advance(self.frame_period_s)
        pose = self.true_pose()
        if self.drop_probability > 0 and self.rng.random() < self.drop_probability:
            self.frames_dropped += 1
            shape = self._last.image.shape if self._last is not None else self.shape_hw
            image = np.zeros(shape, np.uint8)  # a dropped frame: blank
        elif self.renderer is None:
            image = np.full(self.shape_hw, 128, np.uint8)
            # A real sensor's noise makes consecutive frames differ; so do these.
            image.flat[0] = 1 + self._index % 251
            image.flat[-1] = 1 + (self._index // 251) % 251
        else:
            image = np.asarray(self.renderer(pose, self.rng))
        frame = Frame(image=image, timestamp_s=t, index=self._index, truth=pose)
        self._index += 1
        self._last = frame
        return frame
