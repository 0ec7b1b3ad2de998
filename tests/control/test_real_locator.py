"""The loop closed on the real locator: twin frames, spiralpos.locate (about 15 s)."""

import numpy as np

from spiralpos.control import Controller
from spiralpos.control.rig import sim_rig


def test_real_locator_on_twin_frames_closes_the_loop():
    rig = sim_rig(8, missed_step_probability=0.05, backlash_um=3.0, locator="real")
    rig.stage.enable()
    rig.camera.open()
    ctl = Controller(rig.stage, rig.camera, rig.locate, rig.true_calibration(), clock=rig.clock)
    res = ctl.move_to(38.0, 31.0)
    assert res.success and res.error_um <= res.tolerance_um
    true_um = np.hypot(*(rig.true_xy_mm() - (38.0, 31.0))) * 1e3
    # the locator's own error (a few nm with every harmonic's offset calibrated) adds to
    # the loop's; it must not push the true error out of the tolerance
    assert true_um <= res.tolerance_um + 0.02
    assert rig.camera._last.image.shape == (1024, 1280)
    assert "lattice offset" in rig.locate.name
