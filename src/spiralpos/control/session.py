"""Open the devices a command asks for: a simulated rig or real hardware, in one place.

Used by ``spiralpos goto``, ``track`` and ``calibrate-stage``.  Everything that can be
checked before a device opens is checked first; a device that can not be opened raises
one :class:`~spiralpos.errors.DeviceError` line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError, DeviceError
from .calibration import StageCalibration

__all__ = ["Session", "open_session", "open_camera", "real_locator", "SIM_FAULTS"]

#: the fault levels of the issue's target (benchmarks/control.py)
SIM_FAULTS = {"missed_step_probability": 0.05, "backlash_um": 3.0, "drop_probability": 0.02}


@dataclass
class Session:
    """The devices, locator and calibration of one command (:func:`open_session`).

    Attributes
    ----------
    stage : Stage or None
        The enabled stage (None when the command needs none).
    camera : Camera
        The open camera.
    locate : callable
        ``locate(frame, prior) -> fix``.
    locator_name : str
        The locator's name, for the reports.
    calibration : StageCalibration or None
        The stage-to-screen calibration.
    clock : callable or SimClock
        The time source, s.
    kind : str
        ``"sim"``, ``"daq"`` or ``"grbl"``.
    rig : SimRig or None
        The simulated rig, with ``--sim``.
    notes : list of str
        Lines for the user about what was chosen.
    """

    stage: object
    camera: object
    locate: object
    locator_name: str
    calibration: StageCalibration | None
    clock: object
    kind: str
    rig: object = None
    notes: list = field(default_factory=list)

    def close(self):
        for dev in (self.camera, self.stage):
            if dev is not None:
                try:
                    dev.close()
                except Exception:  # closing must not hide the error that brought us here
                    pass


def open_camera(spec: str, *, plane: str = "green", timeout_s: float = 2.0):
    """A camera from a command-line spec.

    Parameters
    ----------
    spec : str
        A webcam index, a video file, an image folder, or ``genicam:PRODUCER.cti[:INDEX]``.
    plane : str
        The colour plane the camera delivers (``"green"``, ``"red"``, ``"blue"``,
        ``"grey"``).
    timeout_s : float
        The longest wait for a frame, s.

    Returns
    -------
    Camera
        The camera, not yet opened.

    Raises
    ------
    DeviceError
        ``spec`` is none of those.
    """
    from ..devices.cameras import ImageFolderCamera, OpenCVCamera

    if spec.startswith("genicam:"):
        from ..devices.cameras.genicam import GenICamCamera

        rest = spec[len("genicam:") :]
        cti, _, idx = rest.partition(":") if not rest.endswith(".cti") else (rest, "", "")
        return GenICamCamera(cti, device_index=int(idx or 0), plane=plane, timeout_s=timeout_s)
    if spec.isdigit():
        return OpenCVCamera(int(spec), plane=plane, timeout_s=timeout_s)
    p = Path(spec)
    if p.is_dir():
        return ImageFolderCamera(p, plane=plane, timeout_s=timeout_s)
    if p.is_file():
        return OpenCVCamera(str(p), plane=plane, timeout_s=timeout_s)
    raise DeviceError(f"camera {spec!r}: not a webcam index, video file, image folder or genicam:FILE.cti")


def real_locator(pattern):
    """``spiralpos.locate`` bound to a pattern as ``(frame, prior) -> Fix``.

    Parameters
    ----------
    pattern : Pattern
        The pattern on the screen.

    Returns
    -------
    callable
        ``run(frame, prior=None) -> Fix``, named ``"spiralpos.locate"``.

    Raises
    ------
    DeviceError
        The locator is not available in this installation.
    """
    try:
        import spiralpos

        locate = spiralpos.locate
    except (ImportError, AttributeError) as exc:
        raise DeviceError(
            f"the spiral locator is not available ({exc}); only --sim with the stub locator works"
        ) from None

    def run(frame, prior=None):
        return locate(frame.image, pattern, prior=prior)

    run.name = "spiralpos.locate"
    return run


def open_session(
    *,
    sim: bool = True,
    daq: str | None = None,
    grbl: str | None = None,
    camera: str | None = None,
    calibration: str | None = None,
    seed: int = 0,
    faults: bool = False,
    pattern=None,
    need_stage: bool = True,
    need_calibration: bool = True,
    locator: str = "real",
    grbl_home: bool = False,
    grbl_unlock: bool = False,
) -> Session:
    """Build the stage, camera, locator and calibration a command asked for.

    Parameters
    ----------
    sim : bool
        Not read: the simulated rig is used whenever neither ``daq`` nor ``grbl`` is given.
    daq : str, optional
        The NI-DAQmx device of a real stage (``--daq``).
    grbl : str, optional
        The serial port of a GRBL board (``--grbl``).
    camera : str, optional
        The camera spec (:func:`open_camera`); required with a real stage, refused with
        the simulated rig.
    calibration : str, optional
        A stage calibration file from ``spiralpos calibrate-stage``; the simulated rig's
        exact one when not given with ``--sim``.
    seed : int
        The simulated rig's seed.
    faults : bool
        The simulated rig with missed steps, backlash and dropped frames (``SIM_FAULTS``).
    pattern : Pattern, optional
        The pattern on the screen for the real locator (default the default preset).
    need_stage : bool
        Open the real stage (False: camera and locator only).
    need_calibration : bool
        A real stage needs ``calibration``.
    locator : str
        The simulated rig's locator, ``"real"`` or ``"stub"``.
    grbl_home, grbl_unlock : bool
        What to do with a GRBL board locked in Alarm at connect (homing enabled): send
        ``$H``, or ``$X``; neither, the connection fails.

    Returns
    -------
    Session
        The open devices (the caller closes them: :meth:`Session.close`).

    Raises
    ------
    ConfigError
        Both ``daq`` and ``grbl``, or a missing or refused ``camera`` / ``calibration``.
    DeviceError
        A device can not be opened (those opened are closed first).
    """
    chosen = [n for n, v in (("--daq", daq), ("--grbl", grbl)) if v is not None]
    if len(chosen) > 1:
        raise ConfigError("stage", " and ".join(chosen), "one of --sim, --daq DEV, --grbl PORT")
    cal = StageCalibration.load(calibration) if calibration is not None else None
    if not chosen:
        from .rig import sim_rig

        if camera is not None:
            raise ConfigError("--camera", camera, "not given with --sim (the twin camera is used)")
        rig = sim_rig(int(seed), locator=locator, **(SIM_FAULTS if faults else {}))
        rig.stage.enable()
        rig.camera.open()
        s = Session(
            rig.stage,
            rig.camera,
            rig.locate,
            rig.locator_name,
            cal if cal is not None else rig.true_calibration(),
            rig.clock,
            "sim",
            rig,
        )
        if cal is None:
            s.notes.append(
                "calibration: the simulated rig's exact one (use --calibration FILE "
                "from 'spiralpos calibrate-stage --sim' to use a measured one)"
            )
        s.notes.append(f"locator: {rig.locator_name}")
        return s
    if camera is None:
        raise ConfigError(
            "--camera", None, "given with a real stage (a webcam index, video file, image folder or genicam:FILE.cti)"
        )
    if need_calibration and cal is None:
        raise ConfigError("--calibration", None, "a file from 'spiralpos calibrate-stage' for a real stage")
    if pattern is None:
        from ..presets import pattern_preset

        pattern = pattern_preset("default")
    stage = None
    cam = None
    try:
        if need_stage:
            if daq is not None:
                from ..devices.stages.daqmx import DaqStage

                stage = DaqStage(daq)
            else:
                from ..devices.stages.grbl import GrblStage

                stage = GrblStage(grbl, home=grbl_home, unlock=grbl_unlock)
            stage.enable()
        cam = open_camera(camera).open()
        locate = real_locator(pattern)
    except BaseException:
        for dev in (cam, stage):
            if dev is not None:
                dev.close()
        raise
    import time

    return Session(stage, cam, locate, "spiralpos.locate", cal, time.monotonic, "daq" if daq is not None else "grbl")


def finite_target(x, y):
    for name, v in (("X", x), ("Y", y)):
        if not math.isfinite(v):
            raise ConfigError(f"target {name}", v, "a finite number of mm")
