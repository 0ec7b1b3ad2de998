"""The paper's published numbers and its unit conversion, as data.

Source: de Francisco Ortiz, Ortiz, Bueno, "New Global Referencing Approach in a Camera-LCD
Micro Positioning System", Sensors 2020, Tables 1, 2, 3, 4 and 5 and section 2.6.
Values are copied as printed (Table 2 to 4 significant digits, Table 5 to more).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "MM_PER_UNIT",
    "SCREEN_WIDTH_PX",
    "SCREEN_WIDTH_MM",
    "SCREEN_WIDTH_UNITS",
    "PAPER_A",
    "PAPER_B",
    "PAPER_ALPHA_DEG",
    "EXAMPLE_CENTRE",
    "EXAMPLE_ROI_CENTRE",
    "EXAMPLE_OFFSET_POINTS",
    "TABLE1",
    "Table2Row",
    "TABLE2",
    "TABLE4",
    "Table5Row",
    "TABLE5",
    "units_to_mm",
    "mm_to_units",
    "roi_units_to_screen_mm",
]

# Section 2.6 / Table 3: 640 px = 51.70 mm = 4.202453987724 Matlab units.
SCREEN_WIDTH_PX = 640
SCREEN_WIDTH_MM = 51.70
SCREEN_WIDTH_UNITS = 4.202453987724
#: 1 Matlab unit in mm, as printed (51.70 / 4.202453987724 = 12.302335...).
MM_PER_UNIT = 12.30233577

# The spiral of every simulation (sections 2.1, 2.6): r = a e^(b t), a = 1 unit, b = 0.05.
PAPER_A = 1.0
PAPER_B = 0.05
PAPER_ALPHA_DEG = 87.1376  # Eq. (2), as printed

# The worked example of section 2.1 (Figures 2-3, Table 1).
EXAMPLE_CENTRE = (4.0, 4.0)
EXAMPLE_ROI_CENTRE = (2.5, 2.5)
EXAMPLE_OFFSET_POINTS = 20

#: Table 1: the selected points of method 1, (x, y) in Matlab units.
TABLE1 = {
    "P_m": (2.25185, 2.54879),
    "P_0": (2.38209, 2.39567),
    "P_n": (2.52098, 2.25308),
}


@dataclass(frozen=True)
class Table2Row:
    """One row of Table 2: distance d between samples and the mean errors, Matlab units."""

    d: float
    o1: float
    o2: float
    o3: float


#: Table 2 (100 random trials per row).  d is the distance between consecutive samples.
TABLE2 = (
    Table2Row(0.1002, 0.0523, 0.5876, 2.578e-3),
    Table2Row(0.0501, 0.0252, 0.3372, 1.393e-3),
    Table2Row(0.0101, 0.0051, 0.0561, 8.013e-7),
    Table2Row(0.0051, 0.0025, 0.0318, 3.168e-8),
    Table2Row(0.0012, 5.942e-4, 6.431e-3, 1.106e-9),
    Table2Row(5.113e-4, 2.835e-4, 3.602e-3, 9.548e-10),
    Table2Row(1.102e-4, 1.000e-4, 8.903e-4, 7.602e-10),
    Table2Row(6.008e-5, 5.897e-5, 6.788e-4, 5.460e-10),
    Table2Row(2.003e-5, 1.707e-5, 1.985e-4, 3.551e-10),
    Table2Row(6.008e-6, 7.934e-6, 7.140e-5, 1.403e-10),
    Table2Row(2.003e-6, 5.264e-6, 6.317e-5, 1.101e-10),
)

#: Table 4: method 3, 1000 trials, "a = 1, b = 0.05, d = 0.05 mm"; mean and standard
#: deviation of the centre error in mm (printed as "x 10^-6 mm").
TABLE4 = {"d_mm": 0.05, "trials": 1000, "mean_mm": 0.3996e-6, "std_mm": 0.2188e-6}


@dataclass(frozen=True)
class Table5Row:
    """One row of Table 5: Table 2 converted to mm (d in units and mm, errors in mm)."""

    d_units: float
    d_mm: float
    o1_mm: float
    o2_mm: float
    o3_mm: float


TABLE5 = (
    Table5Row(0.100200000, 1.232694044, 0.643412161, 7.228852498, 0.0317104638),
    Table5Row(0.050100000, 0.616347022, 0.310018861, 4.148347621, 0.0171334753),
    Table5Row(0.010100000, 0.124253591, 0.062741912, 0.690161035, 0.0000098582),
    Table5Row(0.005100000, 0.062741912, 0.030755839, 0.391214275, 0.0000003897),
    Table5Row(0.001200000, 0.014762803, 0.007310417, 0.079113369, 0.0000000136),
    Table5Row(0.000511270, 0.006289815, 0.003487343, 0.044308583, 0.0000000117),
    Table5Row(0.000110170, 0.001355348, 0.001230725, 0.010953013, 0.0000000094),
    Table5Row(0.000060084, 0.000739174, 0.000725494, 0.008350535, 0.0000000067),
    Table5Row(0.000020026, 0.000246367, 0.000210014, 0.002442264, 0.0000000044),
    Table5Row(0.000006008, 0.000073908, 0.000097597, 0.000878375, 0.0000000017),
    Table5Row(0.000002003, 0.000024635, 0.000064745, 0.000776931, 0.0000000014),
)


def units_to_mm(value_units):
    """Matlab units to mm with the paper's factor 12.30233577 mm per unit.

    Parameters
    ----------
    value_units : float or ndarray
        Lengths, Matlab units.

    Returns
    -------
    float or ndarray
        The lengths, mm.
    """
    return value_units * MM_PER_UNIT


def mm_to_units(value_mm):
    """mm to Matlab units (inverse of :func:`units_to_mm`).

    Parameters
    ----------
    value_mm : float or ndarray
        Lengths, mm.

    Returns
    -------
    float or ndarray
        The lengths, Matlab units.
    """
    return value_mm / MM_PER_UNIT


def roi_units_to_screen_mm(xy_units, *, roi_top_left_mm, roi_height_units: float):
    """The one boundary between the paper's frame and the project's screen frame.

    The paper's ROI frame has its origin at the ROI's lower-left corner, y up, in Matlab
    units; the screen frame is in mm, y down.  A ROI whose top-left corner sits at
    ``roi_top_left_mm`` on the screen maps (x, y) to
    (x0 + x k, y0 + (H - y) k), k = 12.30233577 mm per unit, H the ROI height in units.

    Parameters
    ----------
    xy_units : array_like (..., 2)
        Points in the ROI frame, Matlab units (y up).
    roi_top_left_mm : (float, float)
        The ROI's top-left corner on the screen, mm.
    roi_height_units : float
        The ROI's height H, Matlab units.

    Returns
    -------
    ndarray (..., 2)
        The points on the screen, mm (y down).
    """
    import numpy as np

    p = np.asarray(xy_units, dtype=float)
    x0, y0 = roi_top_left_mm
    return np.stack([x0 + p[..., 0] * MM_PER_UNIT, y0 + (roi_height_units - p[..., 1]) * MM_PER_UNIT], axis=-1)


def _consistent() -> bool:  # pragma: no cover - documents the paper's own arithmetic
    return math.isclose(SCREEN_WIDTH_MM / SCREEN_WIDTH_UNITS, MM_PER_UNIT, rel_tol=1e-7)
