"""``np.median`` of the locator's small arrays, the same value without its overhead.

A fix takes five to seven medians of 500-10,000 values (edge strengths, residuals, noise
bins).  ``np.median`` spent 60-400 us on each here, a partition of the same array 30-50
us: it returns exactly what ``np.median`` returns (the middle element, or the mean of the
two middle ones by ``np.mean``, in the input's dtype), tested against it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["median"]


def median(a) -> np.floating:
    """``np.median(a)`` of a 1-D or flattened finite array (NaN: ``np.median`` itself).

    Parameters
    ----------
    a : array_like
        The values (any unit); flattened.

    Returns
    -------
    numpy.floating
        Their median, in their unit (NaN for an empty array or one with a NaN).
    """
    x = np.asarray(a).ravel()
    n = x.size
    if n == 0 or not np.issubdtype(x.dtype, np.floating):
        return np.median(x)
    m = n // 2
    # the last position too, as numpy does: NaN sorts last, and a NaN makes the median NaN
    if n % 2:
        p = np.partition(x, [m, n - 1])
        v = p[m]
    else:
        p = np.partition(x, [m - 1, m, n - 1])
        v = np.mean(p[m - 1 : m + 1])
    if np.isnan(p[-1]):
        return np.median(x)
    return v
