"""The LCD pixel lattice in a camera frame: scale, rotation modulo 90 degrees and phase.

Modules, each importing only those above it in this list:

* :mod:`.core` -- the primitives: the refinement window, the harmonics' sums (one BLAS
  pass), the joint objective and its Newton step, the harmonics' consistency, the
  :class:`~.core.LatticeFine` record;
* :mod:`.curvature` -- the phase's curvature read from those sums: the keystone of a tilt
  and the readout's acceleration;
* :mod:`.readout` -- the lattice of a rolling-shutter readout while the view moves;
* :mod:`.square` -- the search (:func:`coarse_lattice`) and the measurement
  (:func:`measure_lattice`) of the square lattice;
* :mod:`.lens` -- the lattice seen through camera.json's lens and tilt
  (:func:`correct_lattice`), and the straightness of a view (:func:`lattice_bend`).
"""

from __future__ import annotations

from .core import HARMONICS, LatticeFine, pixel_noise_dn, refine_joint, weighted_frame
from .lens import correct_lattice, lattice_bend
from .square import coarse_lattice, find_peaks_coarse, measure_lattice, refine_peaks

__all__ = [
    "HARMONICS",
    "LatticeFine",
    "coarse_lattice",
    "correct_lattice",
    "find_peaks_coarse",
    "lattice_bend",
    "measure_lattice",
    "pixel_noise_dn",
    "refine_joint",
    "refine_peaks",
    "weighted_frame",
]
