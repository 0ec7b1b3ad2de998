"""The paper's three centre-finding methods and the reproduction of its simulations.

Everything in this package works in the paper's Matlab frame (ROI origin at its lower-left
corner, y up, Matlab units of 12.30233577 mm); :func:`data.roi_units_to_screen_mm` is the one
conversion to the project's screen frame.  Plotting lives in :mod:`.figures`, imported only
when figures are asked for.
"""

from .methods import CentreResult, method1_tangent_slope, method2_compensated_slope, method3_general_system

__all__ = [
    "CentreResult",
    "method1_tangent_slope",
    "method2_compensated_slope",
    "method3_general_system",
    "reproduction_summary",
]


def __getattr__(name):
    if name == "reproduction_summary":
        from .reproduce import reproduction_summary

        return reproduction_summary
    raise AttributeError(f"module 'spiralpos.paper' has no attribute {name!r}")
