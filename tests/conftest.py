"""Shared fixtures: every random draw comes from a seeded generator passed in."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20201409)


@pytest.fixture(scope="session")
def default_pattern():
    from spiralpos import pattern_preset

    pat = pattern_preset("default")
    _ = pat.framebuffer  # render once per session
    return pat
