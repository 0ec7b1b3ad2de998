"""The simulated rig in one call: stage, twin camera, locator and their true calibration.

Default geometry (the paper's rig, design notes section 1): a 50 mm x 50 mm stage of
28BYJ-class geared steppers (4096 steps per mm) carries a 1280 x 1024 camera at
5.2 um/px over the 88.5 x 49.9 mm phone screen; the stage x axis runs along the screen's
long side, turned by 4 mrad, the camera by 12 mrad.  The screen is shorter (49.9 mm)
than the y stroke, so the y soft limits stop at 42 mm, where the view (5.3 mm high) still
lies on the screen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..devices.simulators import Mount, SimAxis, SimClock, SimStage, TwinCamera
from ..errors import ConfigError
from .calibration import StageCalibration
from .stub import TruthLocator

__all__ = ["SimRig", "sim_rig", "TwinLocator", "Y_SOFT_LIMIT_MM"]

Y_SOFT_LIMIT_MM = 42.0


@dataclass(frozen=True)
class SimRig:
    """A simulated rig: devices, a locator callable, the true calibration, the clock."""

    stage: SimStage
    camera: TwinCamera
    mount: Mount
    clock: SimClock
    locate: object
    locator_name: str

    def true_calibration(self) -> StageCalibration:
        """The calibration an exact measurement of this rig would give (no backlash term)."""
        spm = [a.true_steps_per_mm for a in self.stage.axes]
        a = self.mount.matrix @ np.diag([1 / spm[0], 1 / spm[1]])
        return StageCalibration(a, self.mount.offset_mm, [a_.backlash_mm * s for a_, s in zip(self.stage.axes, spm)])

    def true_xy_mm(self) -> np.ndarray:
        """Where the camera really looks, screen mm."""
        return self.mount.screen_mm(self.stage.true_position_mm())


def sim_rig(
    seed: int = 0,
    *,
    missed_step_probability: float = 0.0,
    backlash_um: float = 0.0,
    drop_probability: float = 0.0,
    steps_per_mm: float = 4096.0,
    steps_per_mm_error=(0.0, 0.0),
    mount: Mount | None = None,
    start_mm=(25.0, 21.0),
    renderer=None,
    locate=None,
    locator_name: str | None = None,
    stub_sigma_um: float = 0.02,
    max_step_rate_hz: float = 1000.0,
    realtime: bool = False,
    locator: str = "stub",
) -> SimRig:
    """Build a seeded simulated rig.

    Parameters
    ----------
    seed : int
        Seeds independent generators for the stage, the camera and the stub locator.
    missed_step_probability : float
        Probability that one commanded step is lost, 0 .. 1.
    backlash_um : float
        Play between motor and carriage per axis, um.
    drop_probability : float
        Probability that a frame arrives blank, 0 .. 1.
    steps_per_mm : float
        Nominal steps per mm of both axes.
    steps_per_mm_error : (float, float)
        Per axis the relative error of the nominal value: true = nominal * (1 + error).
    mount : Mount, optional
        How the stage carries the camera over the screen (default ``Mount()``).
    start_mm : (float, float)
        The carriage's start position, mm.
    renderer : callable, optional
        ``renderer(pose, rng) -> image`` for the camera (the twin); None: flat frames.
    locate : callable, optional
        ``locate(frame, prior) -> fix``; None: as ``locator`` says.
    locator_name : str, optional
        The locator's name for the reports (default its ``name``).
    stub_sigma_um : float
        The stub locator's position noise per axis, um.
    max_step_rate_hz : float
        Fastest step rate the motors follow, Hz; faster stepping stalls them.
    realtime : bool
        Run moves in a thread in real time instead of at once.
    locator : {'stub', 'real'}
        'stub': the truth-based stub on flat frames (fast); 'real': the digital twin renders
        every frame (1280 x 1024) and ``spiralpos.locate`` finds it, with the camera's
        lattice offset calibrated first on a few twin frames at known poses (about 1 s
        per frame on one core).

    Returns
    -------
    SimRig
        The stage, camera, mount, clock and locator.

    Raises
    ------
    ConfigError
        An unknown ``locator``, a ``seed`` that is not an integer, or a setting out of
        range.
    """
    if locator not in ("stub", "real"):
        raise ConfigError("rig.locator", locator, "'stub' or 'real'")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError("rig.seed", seed, "an integer")
    ss = np.random.SeedSequence(int(seed))
    rs, rc, rl, rk = (np.random.default_rng(s) for s in ss.spawn(4))
    if len(steps_per_mm_error) != 2:
        raise ConfigError("rig.steps_per_mm_error", steps_per_mm_error, "two numbers")
    axes = tuple(
        SimAxis(
            steps_per_mm=steps_per_mm,
            steps_per_mm_error=e,
            backlash_mm=backlash_um * 1e-3,
            missed_step_probability=missed_step_probability,
            max_step_rate_hz=max_step_rate_hz,
        )
        for e in steps_per_mm_error
    )
    clock = SimClock()
    limits = ((0, int(math.floor(50.0 * steps_per_mm))), (0, int(math.floor(Y_SOFT_LIMIT_MM * steps_per_mm))))
    stage = SimStage(axes, rng=rs, clock=clock, start_mm=start_mm, limits_steps=limits, realtime=realtime)
    mount = mount if mount is not None else Mount()
    if locator == "real" and locate is None:
        locate = TwinLocator(mount, rk)
        renderer = locate.render
        locator_name = "spiralpos.locate on twin frames"
    camera = TwinCamera(stage, mount, rng=rc, renderer=renderer, clock=clock, drop_probability=drop_probability)
    if locate is None:
        locate = TruthLocator(rl, sigma_um=stub_sigma_um)
        locator_name = TruthLocator.name
    return SimRig(stage, camera, mount, clock, locate, locator_name or getattr(locate, "name", "locator"))


_TWIN_CACHE: dict = {}


def _twin():
    # The default pattern and its twin take a second or two to build; they are
    # deterministic, so one per process is enough.
    if "twin" not in _TWIN_CACHE:
        from ..presets import pattern_preset
        from ..twin import Twin

        pattern = pattern_preset("default")
        _TWIN_CACHE["twin"] = (pattern, Twin(pattern))
    return _TWIN_CACHE["twin"]


class TwinLocator:
    """The digital twin as the rig's camera renderer and ``spiralpos.locate`` as its locator.

    Built on first use (the twin and the default pattern take seconds), so that a command
    that refuses its input does so at once.  The locator's one per-camera constant, the
    lattice offset (where this sensor sees the centroid of an LCD pixel's light, design
    notes section 4), is calibrated first on ``calibration_frames`` twin frames at known
    random poses, as it would be on a real rig against a reference.
    """

    def __init__(self, mount: Mount, rng: np.random.Generator, *, calibration_frames: int = 8):
        self.mount = mount
        self.rng = rng
        self.calibration_frames = int(calibration_frames)
        self.camera_info = None
        self.name = "spiralpos.locate on twin frames"
        self._render = None

    def _build(self):
        from ..calibration import calibrate_camera
        from ..devices.simulators.camera import twin_renderer
        from ..locator import CameraInfo, locate
        from ..pose import Pose

        pattern, twin = _twin()
        self._pattern, self._locate = pattern, locate
        self._render = twin_renderer(twin)
        m = self.mount
        base = CameraInfo(scale_mm_per_px=m.scale_mm_per_px)
        w, h = pattern.screen.width_mm, pattern.screen.height_mm
        xy = self.rng.uniform((0.3 * w, 0.2 * h), (0.7 * w, 0.8 * h), (self.calibration_frames, 2))
        poses = [Pose(float(x), float(y), m.camera_theta_rad, m.scale_mm_per_px) for x, y in xy]
        # every lattice harmonic's offset, not only the fundamental's: the fundamental of
        # the stripe axis scatters by ~70 nm from view to view, its 3rd harmonic by ~2 nm
        self.camera_info = calibrate_camera([self._render(p, self.rng) for p in poses], poses, pattern, base)
        off = self.camera_info.lattice.offset_mm
        self.name = (
            f"spiralpos.locate on twin frames (lattice offsets of every harmonic calibrated on "
            f"{self.calibration_frames} reference frames; fundamental {off[0] * 1e3:+.3f}, "
            f"{off[1] * 1e3:+.3f} um)"
        )

    def render(self, pose, rng):
        if self._render is None:
            self._build()
        return self._render(pose, rng)

    def __call__(self, frame, prior=None):
        if self._render is None:
            self._build()
        return self._locate(frame.image, self._pattern, camera=self.camera_info, prior=prior)
