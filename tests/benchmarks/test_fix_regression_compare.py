"""benchmarks/fix_regression.py's compare on tiny synthetic records (no rendering, no locating)."""

from __future__ import annotations

import copy
import json
import math

import pytest

from benchmark_modules import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("fix_regression")


def _fix(config, i, x, status="ok", reason=""):
    return {
        "config": config,
        "i": i,
        "status": status,
        "reason": reason,
        "method": "production",
        "source": "lattice" if status == "ok" else "",
        "x_mm": x,
        "y_mm": 20.0 + i,
        "theta_rad": 0.3,
        "scale_mm_per_px": 0.0052,
        "sigma_x_mm": 1.2e-6,
        "sigma_y_mm": 1.1e-6,
        "sigma_theta_rad": 1e-6,
        "sigma_scale_mm_per_px": 5e-12,
        "covariance[0][0]": 1.44e-12,
        "diagnostics.edge_points": 3000,
        "diagnostics.lattice_keystone_ppm[0]": 3.49,
        "diagnostics.polish_chi2_reduced": math.nan,
        "diagnostics.tracked": config.endswith("track"),
    }


@pytest.fixture
def record(bench):
    cam = {
        "format": "spiralpos.camera",
        "format_version": 1,
        "camera": {
            "scale_mm_per_px": 0.0052,
            "lattice_offset_mm": [-0.0088, 0.0012],
            "harmonic_offsets_mm": [[None, 0.001], [0.002, None]],
            "screen_response": None,
        },
    }
    return {
        "format": bench.FORMAT,
        "settings": {"seed": 2026, "poses": 2},
        "cameras": {"cal": cam},
        "inputs": {
            "calibration_frames_sha256": "ab" * 32,
            "poses": [{"i": i, "pose": [30.0 + i, 20.0, 0.3, 0.0052], "frames_sha256": f"{i:064x}"} for i in range(2)],
        },
        "fixes": [_fix(c, i, 30.0 + i) for i in range(2) for c in ("cal_cold", "cal_track")],
    }


def _run(bench, a, b):
    lines = []
    ok = bench.compare_records(a, b, out=lines.append)
    return ok, "\n".join(lines)


def test_identical_records_pass(bench, record):
    ok, text = _run(bench, record, copy.deepcopy(record))
    assert ok, text
    assert "cal_cold: 2 fixes compared" in text and "cal_track: 2 fixes compared" in text
    assert "compare: PASS" in text


def test_a_position_moved_by_1e_5_nm_fails(bench, record):
    other = copy.deepcopy(record)
    other["fixes"][2]["x_mm"] += 1e-11  # 1e-5 nm
    ok, text = _run(bench, record, other)
    assert not ok
    assert "cal_cold: 2 fixes compared (ok: A 2, B 2); 1 differ" in text
    assert "x_mm 1e-05 nm" in text
    # within 1e-6 nm it passes
    other["fixes"][2]["x_mm"] = record["fixes"][2]["x_mm"] + 5e-13
    assert _run(bench, record, other)[0]


def test_a_status_change_fails(bench, record):
    other = copy.deepcopy(record)
    other["fixes"][1].update(status="no_fix", reason="integrity: keystone")
    ok, text = _run(bench, record, other)
    assert not ok
    assert "status/reason changes: 1" in text and "cal_track pose 0: ok '' -> no_fix 'integrity: keystone'" in text


def test_other_fields_camera_json_and_missing_fixes(bench, record):
    other = copy.deepcopy(record)
    other["fixes"][0]["diagnostics.lattice_keystone_ppm[0]"] *= 1 + 1e-13  # within 1e-12 relative
    assert _run(bench, record, other)[0]
    other["fixes"][0]["diagnostics.lattice_keystone_ppm[0]"] *= 1 + 1e-10
    assert not _run(bench, record, other)[0]

    other = copy.deepcopy(record)
    other["fixes"][0]["diagnostics.polish_chi2_reduced"] = 1.0  # NaN to a number
    assert not _run(bench, record, other)[0]

    other = copy.deepcopy(record)
    other["cameras"]["cal"]["camera"]["lattice_offset_mm"][0] *= 1 + 1e-9
    ok, text = _run(bench, record, other)
    assert not ok and "camera.json cal: 1 of" in text

    other = copy.deepcopy(record)
    del other["fixes"][3]
    ok, text = _run(bench, record, other)
    assert not ok and "cal_track pose 1 (only A)" in text

    other = copy.deepcopy(record)
    other["inputs"]["poses"][1]["frames_sha256"] = "0" * 64
    ok, text = _run(bench, record, other)
    assert not ok and "inputs differ for 1 poses" in text


def test_compare_command_exit_status(bench, record, tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    bench.write_record(a, record)
    back = bench.load_record(a)
    assert [f["x_mm"] for f in back["fixes"]] == [f["x_mm"] for f in record["fixes"]]
    assert all(math.isnan(f["diagnostics.polish_chi2_reduced"]) for f in back["fixes"])
    assert bench.main(["compare", str(a), str(a)]) == 0
    other = copy.deepcopy(record)
    other["fixes"][0]["y_mm"] += 1e-11
    bench.write_record(b, other)
    assert bench.main(["compare", str(a), str(b)]) == 1
    (tmp_path / "c.json").write_text("{}")
    assert bench.main(["compare", str(a), str(tmp_path / "c.json")]) == 2


def test_flatten_keeps_every_field_but_the_timings(bench):
    import numpy as np

    from spiralpos.locator import Diagnostics, Fix

    fix = Fix(
        "ok",
        x_mm=1.0,
        y_mm=2.0,
        theta_rad=0.1,
        scale_mm_per_px=0.005,
        covariance=np.eye(4) * 1e-12,
        source="lattice",
        diagnostics=Diagnostics(edge_points=7, lattice_keystone_ppm=(1.5, -2.0), timings_ms=(("plane", 1.0),)),
    )
    d = bench.fix_record("cal_cold", 3, fix)
    assert d["config"] == "cal_cold" and d["i"] == 3 and d["x_mm"] == 1.0
    assert d["covariance[3][3]"] == 1e-12 and d["covariance[0][1]"] == 0.0
    assert d["diagnostics.edge_points"] == 7 and d["diagnostics.lattice_keystone_ppm[1]"] == -2.0
    assert math.isclose(d["sigma_x_mm"], 1e-6)
    assert not any("timings" in k for k in d)
    json.dumps(d)  # plain Python scalars
