"""benchmarks/rolling_shutter.py runs end to end on one pose (nothing written)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "rolling_shutter.py"


def test_rolling_shutter_benchmark_runs_on_one_pose(capsys):
    spec = importlib.util.spec_from_file_location("bench_rolling_shutter", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_rolling_shutter"] = mod
    try:
        spec.loader.exec_module(mod)
        status = mod.main(
            [
                "--poses",
                "1",
                "--lengths",
                "0,0.1",
                "--exposed",
                "0.1:0.5",
                "--ramped",
                "0.2:0.9,0.2:0.9:0.5",
                "--calibration-frames",
                "6",
                "--no-write",
            ]
        )
    finally:
        sys.modules.pop("bench_rolling_shutter", None)
    out = capsys.readouterr().out
    assert status == 0
    # a still frame: the square lattice's fix (the reading below the gate); 0.1 px: corrected
    assert "| 0 px | rolling_shutter | 1 of 1 | 0 |" in out and "| 0 of 1, " in out
    assert "| 0.1 px | rolling_shutter | 1 of 1 | 0 |" in out and "| 1 of 1, " in out
    assert "| 0.1 px | global shutter | " in out
    # rows exposed over half the move: 0.1 px during the readout, 0.1 px of smear in each row
    assert "| 0.1 px | 0.5 of the move | 0.1 px | 1 of 1 | 0 |" in out
    # a speed ramped from 0.1 to 1.9 times its mean over a 0.2 px readout: read and corrected
    assert "| 0.2 px | 0.1 to 1.9 x the mean | 1 of 1 | 0 |" in out and "| 1 of 1, 0." in out
    # ... and with the rows exposed over half the move
    assert "| 0.2 px | 0.1 to 1.9 x the mean, rows exposed over 0.5 of the move | 1 of 1 | 0 |" in out
    assert "with `rolling_shutter` (5 ok fixes)" in out
