"""The reproduction: a reduced Table 2 against the full run, the JSON schema, the protocol."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from spiralpos.errors import ConfigError
from spiralpos.geometry import LogSpiral
from spiralpos.paper import data
from spiralpos.paper.reproduce import TABLE2_D, format_table, reproduction_summary, table2, table4
from spiralpos.paper.simulate import Protocol, foot_parameter, run_row, sample_arm

# The full run: `spiralpos paper table2` (100 trials per row, seed 0, default protocol):
# d, mean errors (O1, O2, O3), and the per-trial standard deviation relative to the mean
# (the spread the tolerance below is derived from).
FULL_RUN = [
    (0.1002, (0.05027, 0.6191, 0.002502), (0.00372, 0.0146, 0.00121)),
    (0.0501, (0.02515, 0.317, 0.001251), (0.0034, 0.00304, 0.00111)),
    (0.0101, (0.005074, 0.06487, 0.0002524), (0.00443, 0.00344, 0.00146)),
    (0.0051, (0.002563, 0.03281, 0.0001274), (0.00433, 0.00385, 0.00143)),
    (0.0012, (0.0006028, 0.007726, 2.998e-05), (0.00429, 0.00418, 0.00142)),
    (0.0005113, (0.0002569, 0.003294, 1.278e-05), (0.0045, 0.00445, 0.00149)),
    (0.0001102, (5.537e-05, 0.0007099, 2.754e-06), (0.00411, 0.0041, 0.00136)),
    (6.008e-05, (3.019e-05, 0.000387, 1.501e-06), (0.00428, 0.00428, 0.00142)),
    (2.003e-05, (1.007e-05, 0.0001291, 5.008e-07), (0.00488, 0.00488, 0.00175)),
    (6.008e-06, (3.018e-06, 3.869e-05, 1.613e-07), (0.00411, 0.00411, 0.16)),
    (2.003e-06, (1.006e-06, 1.29e-05, 1.337e-07), (0.00373, 0.00375, 1.31)),
]
REDUCED_TRIALS = 8


@pytest.fixture(scope="module")
def reduced():
    return table2(trials=REDUCED_TRIALS, seed=1)


def test_reduced_table2_within_tolerance_of_the_full_run(reduced):
    # An independent seed; a mean of n trials lies within 6 sigma / sqrt(n) of the full
    # run's mean (sigma: its measured per-trial spread), plus 0.2 % for the 4 digits stored.
    assert [r["d"] for r in reduced["rows"]] == list(TABLE2_D)
    for row, (d, means, rel_std) in zip(reduced["rows"], FULL_RUN):
        assert row["d"] == d
        for k, mean, s in zip(("o1", "o2", "o3"), means, rel_std):
            tol = max(6.0 * s / math.sqrt(REDUCED_TRIALS), 2e-3)
            assert row["failures"][k] == 0
            assert row[k] == pytest.approx(mean, rel=tol), (d, k)


def test_reproduced_values_beside_the_papers(reduced):
    rows = reduced["rows"]
    for row, paper in zip(rows, data.TABLE2):
        assert (row["paper_o1"], row["paper_o2"], row["paper_o3"]) == (paper.o1, paper.o2, paper.o3)
    # Method 1 reproduces Table 2 within 5 % for d >= 0.0012 (the linear regime, d / 2).
    for row in rows[:5]:
        assert row["o1"] == pytest.approx(row["paper_o1"], rel=0.05)
    # Method 2 within 21 % there (one-sided window, 60 lines, w = 1/j).
    for row in rows[:5]:
        assert row["o2"] == pytest.approx(row["paper_o2"], rel=0.21)
    # Method 3 matches the first two rows (b d / 2) and not the paper's fall below them.
    for row in rows[:2]:
        assert row["o3"] == pytest.approx(row["paper_o3"], rel=0.12)
        assert row["o3"] == pytest.approx(data.PAPER_B * row["d"] / 2, rel=0.02)
    assert rows[2]["o3"] > 100 * rows[2]["paper_o3"]


def test_json_schema(reduced, capsys):
    from spiralpos.cli.common import print_json

    print_json(reduced)
    obj = json.loads(capsys.readouterr().out)
    assert obj["table"] == "table2" and obj["units"] == "Matlab units"
    assert obj["trials"] == REDUCED_TRIALS and obj["seed"] == 1
    assert len(obj["rows"]) == 11
    for row in obj["rows"]:
        for key in ("d", "o1", "o2", "o3", "paper_o1", "paper_o2", "paper_o3"):
            assert isinstance(row[key], float)
        assert set(row["failures"]) == {"o1", "o2", "o3"}
        assert all(isinstance(v, int) for v in row["failures"].values())
        assert set(row["median"]) == set(row["std"]) == set(row["time_s"]) == {"o1", "o2", "o3"}
    text = format_table(reduced)
    assert text.count("\n") == 12 and "paper" in text


def test_failures_are_counted_never_averaged():
    # 20 samples of 2e-6 units: method 3 is rounding-limited there and refuses every trial.
    proto = Protocol(offset_arc=None, offset_points=20)
    row = run_row(2.003e-6, 4, 0, 10, proto)
    assert row.failures["o3"] == 4 and math.isnan(row.mean["o3"])
    assert row.failures["o1"] == 0 and math.isfinite(row.mean["o1"])
    assert any("ill-conditioned" in r for r in row.failure_reasons["o3"])


def test_table4_literal_mm_reading():
    t4 = table4(trials=20, seed=0)
    (row,) = t4["rows"]
    assert row["d"] == pytest.approx(0.05) and row["d_units"] == pytest.approx(0.05 / 12.30233577)
    assert row["paper_o3"] == 0.3996e-6 and row["paper_std_o3"] == 0.2188e-6
    # ours: b d / 2 in mm, far above the paper's 4e-7 mm
    assert row["o3"] == pytest.approx(data.PAPER_B * 0.05 / 2, rel=0.02)


def test_summary_is_short_and_names_the_headlines():
    text = reproduction_summary(trials=3, seed=0)
    lines = text.splitlines()
    assert 3 <= len(lines) <= 8
    assert "Table 2" in text and "Table 4" in text and "failures" in text


def test_unit_conversion_is_the_papers():
    assert data.units_to_mm(data.SCREEN_WIDTH_UNITS) == pytest.approx(51.70, rel=1e-8)
    assert data.units_to_mm(1.0) == 12.30233577
    assert data.mm_to_units(1.0) == pytest.approx(0.0812853769385687, rel=1e-8)  # Table 3
    for r2, r5 in zip(data.TABLE2, data.TABLE5):
        assert data.units_to_mm(r2.o1) == pytest.approx(r5.o1_mm, rel=2e-3)
        # the paper's d columns differ by <= 3e-4
        assert data.units_to_mm(r5.d_units) == pytest.approx(r5.d_mm, rel=5e-4)
    # the one boundary to the screen frame: y flips, origin moves to the ROI's top-left
    xy = data.roi_units_to_screen_mm([[0.0, 5.0], [1.0, 0.0]], roi_top_left_mm=(10.0, 20.0), roi_height_units=5.0)
    np.testing.assert_allclose(xy, [[10.0, 20.0], [10.0 + 12.30233577, 20.0 + 5 * 12.30233577]])


def test_foot_parameter_is_the_nearest_point(rng):
    for _ in range(20):
        c = rng.uniform(0.0, 5.0, size=2)
        if math.hypot(*(c - 2.5)) < 0.3:
            continue
        sp = LogSpiral(a_mm=1.0, b=0.05, centre_mm=(float(c[0]), float(c[1])))
        t = foot_parameter(sp, (2.5, 2.5))
        best = float(np.hypot(*(sp.point_mm(t) - 2.5)))
        tt = np.linspace(t - 40.0, t + 40.0, 400001)
        dense = np.min(np.hypot(*(sp.point_mm(tt) - 2.5).T))
        assert best <= dense + 1e-12


@pytest.mark.parametrize("sampling", ["arc", "t"])
def test_samples_are_d_apart(rng, sampling):
    sp = LogSpiral(a_mm=1.0, b=0.05, centre_mm=(4.0, 4.0))
    t0 = foot_parameter(sp, (2.5, 2.5))
    pts = sample_arm(sp, t0, 1e-3, 50, 0.3, sampling)
    steps = np.hypot(*np.diff(pts, axis=0).T)
    if sampling == "arc":
        # chords of arcs of exactly d: d (1 - (kappa d)^2 / 24)
        np.testing.assert_allclose(steps, 1e-3, rtol=1e-7)
    else:
        assert steps[50] == pytest.approx(1e-3, rel=1e-3)
        assert np.all(np.diff(steps) > 0)  # equal steps of t: further apart outwards


def test_protocol_rejects_bad_values():
    for kw in (
        {"b": 0.0},
        {"roi_size": -1.0},
        {"sampling": "pixels"},
        {"offset_arc": -0.1},
        {"min_centre_distance": 3.0},
        {"newton_start": "guess"},
    ):
        with pytest.raises(ConfigError):
            Protocol(**kw)
    with pytest.raises(ConfigError):
        table2(trials=0)
    with pytest.raises(ConfigError):
        run_row(math.nan, 2, 0, 0, Protocol())
