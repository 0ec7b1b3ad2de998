"""`spiralpos paper ...` through the installed console script."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(sys.executable).with_name("spiralpos")


def _run(*args, timeout=120):
    if not SCRIPT.exists():
        pytest.skip(f"console script not installed next to {sys.executable}")
    return subprocess.run([str(SCRIPT), "paper", *args], capture_output=True, text=True, timeout=timeout, check=False)


@pytest.mark.parametrize("table", ["table2", "table5"])
def test_tables_json(table):
    p = _run(table, "--trials", "2", "--seed", "3", "--json")
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert len(lines) == 1  # ONE JSON object
    obj = json.loads(lines[0])
    assert obj["table"] == table and obj["trials"] == 2 and obj["seed"] == 3
    assert len(obj["rows"]) == 11
    row = obj["rows"][0]
    for key in ("d", "o1", "o2", "o3", "paper_o1", "paper_o2", "paper_o3", "failures"):
        assert key in row
    assert set(row["failures"]) == {"o1", "o2", "o3"}


def test_table4_json_and_text():
    p = _run("table4", "--trials", "5", "--json")
    assert p.returncode == 0, p.stderr
    obj = json.loads(p.stdout)
    (row,) = obj["rows"]
    assert row["paper_o1"] is None and row["paper_o3"] == 0.3996e-6 and obj["units"] == "mm"
    p = _run("table4", "--trials", "5")
    assert p.returncode == 0 and "method 3" in p.stdout and "3.996e-07" in p.stdout


def test_table2_text_prints_ours_beside_the_papers_with_progress_on_stderr():
    p = _run("table2", "--trials", "2")
    assert p.returncode == 0, p.stderr
    assert "5.230e-02" in p.stdout and "2.578e-03" in p.stdout  # the paper's cells
    assert "trial" in p.stderr  # the tqdm bar
    assert len(p.stdout.strip().splitlines()) == 13


def test_interpretation_options():
    p = _run("table2", "--trials", "2", "--json", "--sampling", "t", "--offset-points", "20")
    assert p.returncode == 0, p.stderr
    obj = json.loads(p.stdout)
    assert obj["protocol"]["sampling"] == "t" and obj["protocol"]["offset_arc"] is None


def test_figures(tmp_path):
    p = _run("figures", "--trials", "2", "--out", str(tmp_path), "--no-progress")
    assert p.returncode == 0, p.stderr
    names = sorted(x.name for x in tmp_path.glob("*.png"))
    assert names == [
        "paper-fig10-method1.png",
        "paper-fig15-method3.png",
        "paper-fig17-mm.png",
        "paper-o3-interpretations.png",
    ]
    for x in tmp_path.glob("*.png"):
        assert x.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args",
    [
        ("table2", "--trials", "0"),
        ("table2", "--trials", "-5"),
        ("table4", "--trials", "nan"),
        ("table2", "--trials", "abc"),
        ("table2", "--offset-points", "0"),
    ],
)
def test_bad_input_one_line_exit_2(args):
    p = _run(*args)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "error" in err[0] and "Traceback" not in p.stderr
    assert p.stdout == ""


def _write_samples(path, nan_at=None):
    import numpy as np

    from spiralpos.geometry import LogSpiral

    sp = LogSpiral(a_mm=1.0, b=0.05, centre_mm=(4.0, 4.0))
    k = math.hypot(1.0, 0.05) / 0.05
    t = sp.t_at_arc_length(k * math.exp(0.05 * 16.489) + 0.001 * np.arange(-100, 101))
    pts = sp.point_mm(t)
    if nan_at is not None:
        pts[nan_at, 0] = np.nan
    np.savetxt(path, pts, delimiter=",")
    return path


def test_centre_on_user_points(tmp_path):
    path = _write_samples(tmp_path / "pts.csv")
    p = _run("centre", "--points", str(path), "--roi-centre", "2.5", "2.5", "--json")
    assert p.returncode == 0, p.stderr
    obj = json.loads(p.stdout)
    for key, tol in (("o1", 1e-3), ("o3", 1e-4)):
        res = obj["methods"][key]
        assert res["success"], res["message"]
        assert math.dist(res["centre"], (4.0, 4.0)) < tol


@pytest.mark.parametrize("extra", [[], ["--roi-centre", "nan", "1"], ["--b", "-1"]])
def test_centre_bad_input_one_line_exit_2(tmp_path, extra):
    path = _write_samples(tmp_path / "pts.csv", nan_at=None if extra else 7)
    p = _run("centre", "--points", str(path), *extra)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "error" in err[0] and "Traceback" not in p.stderr
