"""benchmarks/robustness.py runs end to end on one pose per part (nothing written), and its
tally judges fixes as documented."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

BENCH = Path(__file__).resolve().parents[2] / "benchmarks" / "robustness.py"


def _load():
    spec = importlib.util.spec_from_file_location("bench_robustness", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_robustness"] = mod
    spec.loader.exec_module(mod)
    return mod


def _fix(ok, x=0.0, y=0.0, sx=1e-6, sy=1e-6, reason=""):
    return SimpleNamespace(ok=ok, x_mm=x, y_mm=y, sigma_x_mm=sx, sigma_y_mm=sy, reason=reason)


def test_tally_judges_as_documented():
    mod = _load()
    try:
        truth = SimpleNamespace(x_mm=0.0, y_mm=0.0)
        still, moving = mod.Tally(still=True), mod.Tally(still=False)
        for t in (still, moving):
            t.add("a", _fix(True, x=4e-6), truth)  # 4 sigma: not wrong
            t.add("a", _fix(True, x=6e-6), truth)  # 6 sigma: wrong
            t.add("b", _fix(True, x=2e-4, sx=1e-4), truth)  # 2 sigma, 200 nm
            t.add("b", _fix(False, reason="frame saturated: 5.1 % of the pixels"), truth)
            t.add("b", _fix(False, reason="frame saturated: 7.9 % of the pixels"), truth)
        assert still.cases["a"]["wrong"] == 1 and moving.cases["a"]["wrong"] == 1
        assert still.cases["b"]["wrong"] == 1 and moving.cases["b"]["wrong"] == 0  # 100 nm: still frames only
        assert moving.cases["b"]["reasons"] == {"frame saturated": 2}
        row = moving.rows()[1]
        assert row.startswith("| b | 1 of 3 | 0 | 2.00 | 200.0 nm |") and "frame saturated (2)" in row
        assert math.isclose(max(moving.cases["a"]["z"]), 6.0)
    finally:
        sys.modules.pop("bench_robustness", None)


def test_robustness_benchmark_runs_on_one_pose(capsys):
    mod = _load()
    try:
        status = mod.main(
            [
                "--tracking-poses",
                "1",
                "--motion-poses",
                "1",
                "--condition-poses",
                "1",
                "--rolling-poses",
                "1",
                "--tilt-poses",
                "1",
                "--tilt-cases",
                "4",
                "--calibration-frames",
                "6",
                "--no-write",
            ]
        )
    finally:
        sys.modules.pop("bench_robustness", None)
    out = capsys.readouterr().out
    assert status == 0
    for title in (
        "### Tracking: moves and bad priors",
        "### Motion blur",
        "### Rolling shutter",
        "### Conditions changed since the calibration",
        "### Tilted camera",
    ):
        assert title in out
    assert "| prior turned 3 mrad | 1 of 1" in out and "| exposure x2 | 0 of 1 | 0 |" in out
    assert "| 1 degree, telecentric, projection in camera.json, cold | 1 of 1 | 0 |" in out
    assert "| 1 degree, telecentric, without it, cold | 0 of 1 | 0 |" in out
    assert "| 1 degree, telecentric, tilted 0.1 degree more since, cold | " in out
    assert "| 1 degree, telecentric, tilted 0.1 degree more during a track, tracked | " in out
    assert "| 1 degree, telecentric, tilted 0.015 degree more during a track, tracked | " in out
    # the readout modelled: a move the global-shutter camera.json refuses is a fix
    assert "| move 0.1 px during the readout, cold | 0 of 1 | 0 |" in out
    assert "| move 0.1 px, rolling_shutter in camera.json, cold | 1 of 1 | 0 |" in out
    assert "| move 0.1 px, rolling_shutter in camera.json, tracked | 1 of 1 | 0 |" in out
    assert "Wrong fixes in all parts: 0." in out
