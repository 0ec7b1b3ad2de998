"""Screen and pattern: validation, exact-area rendering, pattern.json round trip."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos import ArmZone, Pattern, PatternDesign, Screen, load_pattern, pattern_preset
from spiralpos.errors import ConfigError, PatternFileError
from spiralpos.raster import band_coverage, ink_coverage, is_ink


def test_default_screen_is_the_papers_panel():
    s = Screen()
    assert (s.width_px, s.height_px) == (1136, 640)
    assert s.pitch_mm == pytest.approx(0.077914, abs=1e-6)
    assert s.width_mm == pytest.approx(88.51, abs=0.01)
    assert s.height_mm == pytest.approx(49.86, abs=0.01)
    np.testing.assert_allclose(s.pixel_centre_mm(0, 0), [s.pitch_mm / 2, s.pitch_mm / 2])
    np.testing.assert_allclose(s.pixel_centre_mm(2, 5), [5.5 * s.pitch_mm, 2.5 * s.pitch_mm])


def test_band_coverage_closed_form_cases():
    # axis-aligned band of width 1 centred on the pixel covers it exactly
    assert band_coverage(0.0, 1.0, 0.0, 0.5) == pytest.approx(1.0)
    # a band edge through the centre covers half
    assert band_coverage(0.5, 1.0, 0.0, 0.5) == pytest.approx(0.5)
    assert band_coverage(0.5, 0.6, 0.8, 0.5) == pytest.approx(0.5)
    # far away: nothing
    assert band_coverage(3.0, 0.6, 0.8, 1.0) == 0.0
    # diagonal half-plane at the corner: triangle of area 1/8... for a width-huge band
    c = band_coverage(10.0 + math.sqrt(2) / 2 - math.sqrt(2) / 4, math.sqrt(0.5), math.sqrt(0.5), 10.0)
    assert c == pytest.approx(0.125, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(d=st.floats(-3, 3), ang=st.floats(0, 2 * math.pi), hw=st.floats(0.05, 2.0))
def test_band_coverage_matches_brute_force(d, ang, hw):
    n = 200
    g = (np.arange(n) + 0.5) / n - 0.5
    x, y = np.meshgrid(g, g)
    nx, ny = math.cos(ang), math.sin(ang)
    brute = np.mean(np.abs(d + nx * x + ny * y) < hw)
    assert band_coverage(d, nx, ny, hw) == pytest.approx(brute, abs=0.012)
    assert 0.0 <= band_coverage(d, nx, ny, hw) <= 1.0


def test_ink_area_against_analytic_area(default_pattern):
    """Inside an annulus the lines' area is N w sqrt(1+b^2)/b (r_out - r_in) exactly."""
    pat = default_pattern
    des, scr = pat.design, pat.screen
    cov = ink_coverage(pat)
    p = scr.pitch_mm
    rows, cols = np.mgrid[0 : scr.height_px, 0 : scr.width_px]
    r = np.hypot((cols + 0.5) * p - des.centre_mm[0], (rows + 0.5) * p - des.centre_mm[1])
    w = des.line_width_px * p
    for r_in, r_out, arms in ((1.3, 5.7, 1), (6.3, 19.7, 5), (20.3, 24.6, 15)):
        sel = (r >= r_in) & (r < r_out)
        measured = cov[sel].sum() * p * p
        analytic = arms * w * math.hypot(1, des.b) / des.b * (r_out - r_in)
        assert measured == pytest.approx(analytic, rel=2e-3), (r_in, r_out)
    # the marker disk is solid
    assert cov[r < 0.9].min() == 1.0
    # disk plus the first half millimetre of the single arm that starts at its edge
    inner = cov[r < 1.5].sum() * p * p
    expected = math.pi * des.marker_radius_mm**2 + w * math.hypot(1, des.b) / des.b * (1.5 - 1.0)
    assert inner == pytest.approx(expected, rel=5e-3)


def test_exact_area_against_supersampling(default_pattern, rng):
    pat = default_pattern
    cov = ink_coverage(pat)
    p = pat.screen.pitch_mm
    # pixels where a line passes (partial coverage), including zone and marker boundaries
    ii, jj = np.nonzero((cov > 0.02) & (cov < 0.98))
    pick = rng.choice(ii.size, 300, replace=False)
    n = 64
    o = (np.arange(n) + 0.5) / n
    ox, oy = np.meshgrid(o, o)
    for k in pick:
        i, j = ii[k], jj[k]
        brute = is_ink(pat, (j + ox) * p, (i + oy) * p).mean()
        assert cov[i, j] == pytest.approx(brute, abs=0.02)


def test_framebuffer_encodes_linear_light_through_gamma(default_pattern):
    pat = default_pattern
    fb = pat.framebuffer
    assert fb.dtype == np.uint8 and fb.shape == (640, 1136)
    emission = (fb / 255.0) ** pat.screen.gamma
    cov = ink_coverage(pat)
    # 8-bit quantisation through gamma 2.2 is coarsest at the bright end: < 1 % of full scale
    np.testing.assert_allclose(emission, 1 - cov, atol=0.01)
    assert fb.max() == 255 and fb.min() == 0


def test_light_on_dark_is_the_complement():
    pat = pattern_preset("paper")
    inv = Pattern(pat.screen, dataclasses.replace(pat.design, polarity="light-on-dark"))
    e1 = (pat.framebuffer / 255.0) ** 2.2
    e2 = (inv.framebuffer / 255.0) ** 2.2
    np.testing.assert_allclose(e1 + e2, 1.0, atol=0.01)


def test_pattern_json_round_trip(tmp_path, default_pattern):
    js = default_pattern.save(tmp_path / "pat")
    back = load_pattern(js)
    assert back == default_pattern
    np.testing.assert_array_equal(back.framebuffer, default_pattern.framebuffer)
    assert load_pattern(tmp_path / "pat") == default_pattern  # the directory works too
    d = json.loads(js.read_text())
    assert d["format_version"] == 1 and d["pattern"]["zones"][-1] == {"r_min_mm": 20.0, "arms": 15}


def test_pattern_json_wrong_version_and_tampered_png(tmp_path, default_pattern):
    js = default_pattern.save(tmp_path / "p")
    d = json.loads(js.read_text())
    d["format_version"] = 99
    (tmp_path / "p" / "v99.json").write_text(json.dumps(d))
    with pytest.raises(PatternFileError, match="format_version"):
        load_pattern(tmp_path / "p" / "v99.json")
    import cv2

    fb = default_pattern.framebuffer.copy()
    fb[0, 0] ^= 1
    cv2.imwrite(str(tmp_path / "p" / "pattern.png"), fb)
    with pytest.raises(PatternFileError, match="sha256"):
        load_pattern(js)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(PatternFileError):
        load_pattern(tmp_path / "bad.json")
    with pytest.raises(PatternFileError):
        load_pattern(tmp_path / "missing.json")


@pytest.mark.parametrize(
    "change,field",
    [
        ({"b": 0.0}, "pattern.b"),
        ({"b": -0.05}, "pattern.b"),
        ({"zones": (ArmZone(1.0, 0),)}, "pattern.zones[0].arms"),
        ({"zones": ()}, "pattern.zones"),
        ({"zones": (ArmZone(1.0, 1), ArmZone(0.5, 5))}, "pattern.zones[1].r_min_mm"),
        ({"line_width_px": 0.0}, "pattern.line_width_px"),
        ({"line_width_px": -2.0}, "pattern.line_width_px"),
        ({"polarity": "grey"}, "pattern.polarity"),
        ({"marker_radius_mm": -1.0}, "pattern.marker_radius_mm"),
    ],
)
def test_invalid_design_names_the_field(change, field):
    base = dataclasses.asdict(PatternDesign())
    base["zones"] = PatternDesign().zones
    base.update(change)
    with pytest.raises(ConfigError) as exc:
        PatternDesign(**base)
    assert exc.value.field == field
    assert "must be" in str(exc.value)


def test_centre_off_screen_and_undrawable_zone_rejected():
    scr = Screen()
    with pytest.raises(ConfigError, match=r"pattern\.centre_mm"):
        Pattern(scr, PatternDesign(centre_mm=(100.0, 10.0)))
    with pytest.raises(ConfigError, match=r"zones\[0\].r_min_mm"):
        # 15 arms from 5 mm would be 1.4 px apart: not drawable
        Pattern(scr, PatternDesign(zones=(ArmZone(5.0, 15),), marker_radius_mm=5.0))


def test_subnormal_b_is_a_config_error():
    # hypothesis found it: e^(2 pi b / N) - 1 underflows to 0 (was a ZeroDivisionError)
    with pytest.raises(ConfigError, match=r"zones\[0\].r_min_mm"):
        Pattern(
            Screen(),
            PatternDesign(
                b=5e-324, zones=(ArmZone(0.0, 12),), line_width_px=1.0, centre_mm=(0.0, 0.0), marker_radius_mm=0.0
            ),
        )


@settings(max_examples=80, deadline=None)
@given(
    b=st.floats(-1, 1),
    arms=st.integers(-2, 30),
    lw=st.floats(-1, 5),
    r0=st.floats(-1, 30),
    cx=st.floats(-10, 100),
    cy=st.floats(-10, 60),
)
def test_any_design_is_valid_or_a_config_error(b, arms, lw, r0, cx, cy):
    try:
        pat = Pattern(
            Screen(),
            PatternDesign(
                b=b,
                zones=(ArmZone(r0, arms),),
                line_width_px=lw,
                centre_mm=(cx, cy),
                marker_radius_mm=max(min(r0, 1.0), 0.0),
            ),
        )
    except ConfigError as exc:
        assert isinstance(exc, ValueError) and exc.field.startswith("pattern.")
        return
    assert pat.design.b > 0 and pat.design.arms >= 1
