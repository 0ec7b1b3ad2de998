"""Single-primary patterns: the same design with one primary lit, pattern.png in RGB."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos import load_pattern
from spiralpos.errors import ConfigError, PatternFileError
from spiralpos.pattern import PRIMARIES, SUBPIXEL_LAYOUTS, Pattern, Screen


@pytest.fixture(scope="module")
def green(default_pattern):
    pat = Pattern(default_pattern.screen, default_pattern.design, primary="green")
    # the same design: the framebuffer is the white pattern's (rendering it again costs ~1 s)
    pat.__dict__["framebuffer"] = default_pattern.framebuffer
    return pat


def test_green_png_lights_only_the_green_channel(tmp_path, green, default_pattern):
    green.save(tmp_path)
    img = cv2.imread(str(tmp_path / "pattern.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (640, 1136, 3) and img.dtype == np.uint8
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    np.testing.assert_array_equal(g, default_pattern.framebuffer)
    assert not b.any() and not r.any()
    d = json.loads((tmp_path / "pattern.json").read_text())
    assert d["pattern"]["primary"] == "green" and d["screen"]["subpixel_layout"] == "rgb-stripe"
    assert d["png_sha256"] == hashlib.sha256(img.tobytes()).hexdigest()
    back = load_pattern(tmp_path)
    assert back == green and back.primary == "green" and back != default_pattern
    np.testing.assert_array_equal(back.framebuffer, default_pattern.framebuffer)
    np.testing.assert_array_equal(back.display_image, img)


@pytest.mark.parametrize("primary,channel", [("red", 2), ("blue", 0)])
def test_red_and_blue_pngs(tmp_path, default_pattern, primary, channel):
    pat = Pattern(default_pattern.screen, default_pattern.design, primary=primary)
    pat.__dict__["framebuffer"] = default_pattern.framebuffer
    pat.save(tmp_path)
    img = cv2.imread(str(tmp_path / "pattern.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(img[..., channel], default_pattern.framebuffer)
    assert not np.delete(img, channel, axis=2).any()
    assert load_pattern(tmp_path).primary == primary


def test_white_pattern_files_as_before(tmp_path, default_pattern):
    default_pattern.save(tmp_path)
    img = cv2.imread(str(tmp_path / "pattern.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (640, 1136)  # grey, one channel
    d = json.loads((tmp_path / "pattern.json").read_text())
    assert d["png_sha256"] == hashlib.sha256(default_pattern.framebuffer.tobytes()).hexdigest()
    # white on the default panel: the file as before single-primary patterns existed
    assert "primary" not in d["pattern"] and "subpixel_layout" not in d["screen"]
    old = load_pattern(tmp_path)
    assert old.primary == "white" and old.screen.subpixel_layout == "rgb-stripe" and old == default_pattern
    # ... and the fields, where written, read back
    d["pattern"]["primary"], d["screen"]["subpixel_layout"] = "white", "rgb-stripe"
    (tmp_path / "pattern.json").write_text(json.dumps(d))
    assert load_pattern(tmp_path) == default_pattern


def test_png_lighting_another_primary_is_refused(tmp_path, green):
    green.save(tmp_path)
    img = cv2.imread(str(tmp_path / "pattern.png"), cv2.IMREAD_UNCHANGED)
    img[10, 10, 2] = 1  # one red level
    cv2.imwrite(str(tmp_path / "pattern.png"), img)
    with pytest.raises(PatternFileError, match="other than green"):
        load_pattern(tmp_path)
    cv2.imwrite(str(tmp_path / "pattern.png"), img[..., 1])  # grey where RGB is due
    with pytest.raises(PatternFileError, match="RGB"):
        load_pattern(tmp_path)


def test_subpixel_centres_by_the_layout():
    scr = Screen()
    assert scr.subpixel_centre("green") == (0.0, 0.0)
    assert scr.subpixel_centre("red") == pytest.approx((-1 / 3, 0.0))
    assert scr.subpixel_centre("blue") == pytest.approx((1 / 3, 0.0))
    assert scr.subpixel_centre("white") is None
    assert set(SUBPIXEL_LAYOUTS["rgb-stripe"]) == set(PRIMARIES) - {"white"}


@settings(max_examples=40, deadline=None)
@given(st.text(max_size=12).filter(lambda t: t not in PRIMARIES))
def test_bad_primary_is_a_config_error(default_pattern, text):
    with pytest.raises(ConfigError, match="primary"):
        Pattern(default_pattern.screen, default_pattern.design, primary=text)
    with pytest.raises(ConfigError, match="primary"):
        Screen().subpixel_centre(text)


@settings(max_examples=30, deadline=None)
@given(st.text(max_size=16).filter(lambda t: t not in SUBPIXEL_LAYOUTS))
def test_bad_layout_is_a_config_error(text):
    with pytest.raises(ConfigError, match="subpixel_layout"):
        Screen(subpixel_layout=text)


def test_cli_primary_green(spiralpos_cli, tmp_path, default_pattern):
    res = spiralpos_cli("pattern", "--primary", "green", "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    assert "green primary alone" in res.stdout
    pat = load_pattern(tmp_path)
    assert pat.primary == "green" and pat.design == default_pattern.design
    np.testing.assert_array_equal(pat.framebuffer, default_pattern.framebuffer)


@pytest.mark.parametrize("value", ["purple", "Green", ""])
def test_cli_bad_primary_is_one_line_exit_2(spiralpos_cli, tmp_path, value):
    res = spiralpos_cli("pattern", "--primary", value, "--out", tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "primary" in lines[0] and "must be" in lines[0]
    assert not (tmp_path / "pattern.png").exists()


def test_replace_keeps_the_design(green, default_pattern):
    red = replace(green, primary="red")
    assert red.design == default_pattern.design and red.primary == "red"
