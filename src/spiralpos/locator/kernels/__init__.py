"""The locator's compiled passes (numba), the bottom layer: they import nothing of spiralpos.

* :mod:`.spiral` -- the spiral fit's residuals, robust costs, Gauss-Newton systems, the
  front end's crossings and openings;
* :mod:`.lattice` -- the lattice stage's weighting, demeaning and harmonic sums;
* :mod:`.model` -- the polish's image model and its normal equations;
* :mod:`.order_stats` -- the median of the locator's small arrays (NumPy).

Each compiled function has a NumPy reference it is tested against (tests/locator/
test_locator_kernels*.py).  Nothing is compiled at import; numba compiles on first call
and caches to disk.
"""
