"""A simulated rig with a controller, for the control tests (imported by name)."""

from spiralpos.control import Controller, calibrate_stage
from spiralpos.control.rig import sim_rig


def make(seed=3, calibrate=True, **kw):
    rig = sim_rig(seed, **kw)
    rig.stage.enable()
    rig.camera.open()
    cal = calibrate_stage(rig.stage, rig.camera, rig.locate).calibration if calibrate else rig.true_calibration()
    ctl = Controller(rig.stage, rig.camera, rig.locate, cal, clock=rig.clock)
    return rig, ctl
