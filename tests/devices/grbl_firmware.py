"""The real GRBL 1.1h firmware as a PC program, for the driver's tests (imported by name).

``../shared/grbl-sim`` (beside the project; ``SPIRALPOS_GRBL_SIM_SRC`` overrides) holds the
firmware, the grbl-sim harness and ``build.sh``.  The program is built once per test
session with gcc (about 10-20 s) into a temporary folder, or taken from ``GRBL_SIM`` if
that names a built one (``.ci/run`` builds it first).  Where the sources, gcc or make are
missing, :func:`firmware_or_skip` skips with a message saying which.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

SRC = Path(os.environ.get("SPIRALPOS_GRBL_SIM_SRC", Path(__file__).resolve().parents[2].parent / "shared" / "grbl-sim"))

_built: dict = {}


def _why_not() -> str | None:
    if not (SRC / "build.sh").is_file():
        return f"the GRBL firmware sources are not at {SRC} (set SPIRALPOS_GRBL_SIM_SRC)"
    for tool in ("gcc", "make", "patch"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed: the real-firmware GRBL tests need it to build grbl-sim"
    return None


def firmware_or_skip() -> Path:
    """Path of the built grbl_sim.exe (built on first use), or pytest.skip."""
    if "exe" in _built:
        return _built["exe"]
    if "skip" in _built:
        pytest.skip(_built["skip"])
    given = os.environ.get("GRBL_SIM")
    if given and Path(given).is_file() and os.access(given, os.X_OK):
        _built["exe"] = Path(given)
        return _built["exe"]
    why = _why_not()
    if why is not None:
        _built["skip"] = why
        pytest.skip(why)
    out = Path(tempfile.mkdtemp(prefix="spiralpos-grbl-sim-"))
    r = subprocess.run(
        ["sh", str(SRC / "build.sh"), str(out)], capture_output=True, text=True, timeout=600, check=False
    )
    exe = out / "grbl_sim.exe"
    if r.returncode != 0 or not exe.is_file():
        pytest.fail(f"building grbl-sim failed ({r.returncode}): {r.stderr[-2000:]}")
    _built["exe"] = exe
    return exe


def simbridge():
    """The harness's simbridge module, pointed at the built program."""
    exe = firmware_or_skip()
    if "mod" not in _built:
        spec = importlib.util.spec_from_file_location("spiralpos_simbridge", SRC / "simbridge.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        _built["mod"] = mod
    mod = _built["mod"]
    mod.SIM = str(exe)
    return mod


def start(workdir, **kw):
    """A running SimGrbl (see ../shared/grbl-sim/simbridge.py) in ``workdir``."""
    return simbridge().SimGrbl(str(workdir), **kw)
