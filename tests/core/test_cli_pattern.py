"""``spiralpos pattern`` through the console script."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from spiralpos import load_pattern, pattern_preset


def test_pattern_writes_png_and_json(spiralpos_cli, tmp_path, default_pattern):
    res = spiralpos_cli("pattern", "--out", tmp_path / "p")
    assert res.returncode == 0, res.stderr
    png = cv2.imread(str(tmp_path / "p" / "pattern.png"), cv2.IMREAD_UNCHANGED)
    assert png.shape == (640, 1136) and png.dtype == np.uint8
    np.testing.assert_array_equal(png, default_pattern.framebuffer)
    assert load_pattern(tmp_path / "p" / "pattern.json") == default_pattern
    assert "1136 x 640" in res.stdout


def test_pattern_report_prints_worst_case(spiralpos_cli, tmp_path):
    res = spiralpos_cli("pattern", "--out", tmp_path, "--report", "--step-mm", "2")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "arm-map.png").stat().st_size > 10_000
    line = next(ln for ln in res.stdout.splitlines() if "worst" in ln)
    worst = int(line.split("worst ")[1].split(" arms")[0])
    assert worst >= 3  # the default design's promise, also checked on a fine grid in the docs


def test_paper_preset_report_shows_its_gaps(spiralpos_cli, tmp_path):
    res = spiralpos_cli("pattern", "--preset", "paper", "--out", tmp_path, "--report", "--step-mm", "2")
    assert res.returncode == 0, res.stderr
    assert "worst 0 arms" in res.stdout  # one arm leaves views with nothing to see


def test_for_screen_renders_device_pixels(spiralpos_cli, tmp_path):
    res = spiralpos_cli("pattern", "--for-screen", "568", "320", "2", "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    d = json.loads((tmp_path / "pattern.json").read_text())
    assert (d["screen"]["width_px"], d["screen"]["height_px"]) == (1136, 640)
    res = spiralpos_cli("pattern", "--for-screen", "960", "540", "2", "--ppi", "163.18", "--out", tmp_path / "m")
    assert res.returncode == 0, res.stderr
    pat = load_pattern(tmp_path / "m")
    assert pat.framebuffer.shape == (1080, 1920)


def test_overrides_are_applied(spiralpos_cli, tmp_path):
    res = spiralpos_cli(
        "pattern",
        "--out",
        tmp_path,
        "--zones",
        "1:1,6:5,20:11",
        "--line-width-px",
        "2.5",
        "--polarity",
        "light-on-dark",
    )
    assert res.returncode == 0, res.stderr
    des = load_pattern(tmp_path).design
    assert des.arms == 11 and des.line_width_px == 2.5 and des.polarity == "light-on-dark"


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--b", "0"], "pattern.b"),
        (["--b", "-1"], "pattern.b"),
        (["--zones", "1:0"], "arms"),
        (["--zones", "1:x"], "--zones"),
        (["--line-width-px", "0"], "line_width_px"),
        (["--centre-mm", "200", "10"], "centre_mm"),
        (["--preset", "nonsense"], "preset"),
        (["--screen", "nonsense"], "screen"),
        (["--for-screen", "568", "320", "1.37"], "--for-screen"),
    ],
)
def test_bad_input_is_one_line_exit_2(spiralpos_cli, tmp_path, args, needle):
    res = spiralpos_cli("pattern", "--out", tmp_path, *args)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "must be" in lines[0]


def test_default_preset_matches_library(default_pattern):
    assert pattern_preset() == default_pattern
