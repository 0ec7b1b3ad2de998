"""benchmarks/peers.py runs end to end on a couple of poses (nothing written)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "peers.py"


def test_peers_benchmark_runs_on_two_poses(capsys):
    spec = importlib.util.spec_from_file_location("bench_peers", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_peers"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    try:
        status = mod.main(
            [
                "--poses",
                "2",
                "--no-tune",
                "--no-write",
                "--square-poses",
                "0",
                "--calibration-poses",
                "0",
                "--repeats",
                "1",
            ]
        )
    finally:
        sys.modules.pop("bench_peers", None)
    out = capsys.readouterr().out
    assert status == 0
    for label in ("AprilTag 36h11", "ChArUco 5x5", "paper design, method 3", "spiralpos"):
        assert label in out
    # both peers found their pose in both frames
    for line in out.splitlines():
        if line.startswith(("| AprilTag", "| ChArUco")):
            assert "| 2/2 |" in line, line
