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


@pytest.fixture(scope="session")
def spiralpos_cli():
    """Run the installed ``spiralpos`` console script; returns a CompletedProcess."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    script = Path(sys.executable).parent / "spiralpos"
    exe = str(script) if script.exists() else shutil.which("spiralpos")
    if exe is None:
        pytest.fail("the spiralpos console script is not installed (pip install -e .)")

    def run(*args, timeout=300, **kw):
        return subprocess.run(
            [exe, *map(str, args)], capture_output=True, text=True, timeout=timeout, check=False, **kw
        )

    return run
