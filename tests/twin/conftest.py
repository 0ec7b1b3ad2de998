"""Fixtures for the twin's tests: small synthetic screens whose images are known."""

from __future__ import annotations

import numpy as np
import pytest

from twin_helpers import ArrayPattern


@pytest.fixture
def white_pattern():
    return ArrayPattern(np.full((200, 300), 255, np.uint8))


@pytest.fixture
def edge_pattern():
    """Left half white, right half black: a straight vertical edge at x = 150 p."""
    fb = np.zeros((200, 300), np.uint8)
    fb[:, :150] = 255
    return ArrayPattern(fb)
