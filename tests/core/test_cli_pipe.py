"""A closed pipe (``spiralpos ... --json | head``) is a normal end: exit 0, no traceback."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path


def test_a_reader_that_goes_away_is_a_normal_end():
    script = Path(sys.executable).parent / "spiralpos"
    exe = str(script) if script.exists() else shutil.which("spiralpos")
    assert exe, "the spiralpos console script is not installed (pip install -e .)"
    proc = subprocess.Popen(
        [exe, "paper", "table2", "--trials", "3", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.close()  # the reader is gone before the first line is written
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
