"""The locator's median is numpy's, value and type."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from spiralpos.locator.kernels.order_stats import median


@pytest.mark.parametrize("n", [1, 2, 3, 500, 1501, 9095, 10000])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_median_is_numpys(rng, n, dtype):
    for a in (rng.normal(3.0, 2.0, n).astype(dtype), rng.integers(0, 3, n).astype(dtype)):  # ties too
        m, ref = median(a), np.median(a)
        assert m == ref and type(m) is type(ref)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float32, st.integers(1, 60), elements=st.floats(width=32, allow_nan=True, allow_infinity=True)))
def test_median_of_any_array_is_numpys(a):
    m, ref = median(a), np.median(a)
    assert (np.isnan(m) and np.isnan(ref)) or (m == ref and type(m) is type(ref))
