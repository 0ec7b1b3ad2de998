"""The public API: the names a user imports, where they live, and that importing the
package stays light (the locator, OpenCV and numba load on first use)."""

from __future__ import annotations

import subprocess
import sys


def test_top_level_names_are_the_packages_own():
    import spiralpos
    from spiralpos import calibration, locator

    assert spiralpos.locate is locator.locate and spiralpos.Fix is locator.Fix
    assert spiralpos.CameraInfo is locator.CameraInfo and spiralpos.load_camera is locator.load_camera
    assert spiralpos.Limits is locator.Limits and locator.Limits() == locator.DEFAULT_LIMITS
    assert spiralpos.calibrate_camera is calibration.calibrate_camera
    assert spiralpos.fit_camera is calibration.fit_camera
    for name in spiralpos.__all__:
        assert getattr(spiralpos, name) is not None, name


def test_importing_spiralpos_loads_neither_the_locator_nor_its_libraries():
    heavy = ("cv2", "numba", "scipy", "spiralpos.locator")
    code = f"import sys, spiralpos; print(sorted(m for m in {heavy!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
