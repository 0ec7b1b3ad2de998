"""The overlay lies on the pattern's lines; the fake source moves and refuses bad goals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from spiralpos.errors import ConfigError, LimitError
from spiralpos.pose import Pose, camera_to_screen_mm
from spiralpos.raster import line_distance_mm
from spiralpos.web.overlay import points_item, pose_overlay
from spiralpos.web.source import FixSummary, Hub, MonitorUpdate, json_safe

from ._support import make_fake


@pytest.mark.parametrize("xy", [(44.2552, 24.9325), (60.0, 30.0), (10.0, 8.0), (47.0, 25.5)])
def test_arm_polylines_lie_on_the_drawn_lines(default_pattern, rng, xy):
    pose = Pose(xy[0], xy[1], float(rng.uniform(-3, 3)), 0.0052)
    ov = pose_overlay(default_pattern, pose, (1280, 1024))
    arms = [it for it in ov["items"] if it["role"] == "arm"]
    assert arms, "a view on the screen sees arms"
    uv = np.concatenate([np.array(a["points"]) for a in arms])
    xy_mm = camera_to_screen_mm(pose, uv, (1024, 1280))
    on = default_pattern.screen.contains_mm(xy_mm[:, 0], xy_mm[:, 1])
    d = line_distance_mm(default_pattern, xy_mm[on, 0], xy_mm[on, 1])
    dist = np.abs(d[0] if isinstance(d, tuple) else d.distance_mm)
    # on the line's centre to within the 0.1 px rounding of the JSON (plus float noise)
    assert np.max(dist) < 0.1 * 0.0052 * 1.5
    json.dumps(ov, allow_nan=False)


def test_marker_and_lattice_items(default_pattern):
    cx, cy = default_pattern.design.centre_mm
    pose = Pose(cx + 0.3, cy, 0.0, 0.0052)
    ov = pose_overlay(default_pattern, pose, (1280, 1024))
    (circle,) = [it for it in ov["items"] if it["type"] == "circle"]
    assert circle["centre"] == pytest.approx([640 - 0.3 / 0.0052, 512], abs=0.06)
    assert circle["radius_px"] == pytest.approx(1.0 / 0.0052, abs=0.06)
    (lat,) = [it for it in ov["items"] if it["type"] == "lattice"]
    p_px = default_pattern.screen.pitch_mm / 0.0052
    assert np.hypot(*lat["a"]) == pytest.approx(p_px, rel=1e-3)
    assert np.dot(lat["a"], lat["b"]) == pytest.approx(0, abs=1e-2)
    # a view far from the centre has no marker
    far = pose_overlay(default_pattern, Pose(10.0, 10.0, 0.0, 0.0052), (1280, 1024))
    assert not [it for it in far["items"] if it["type"] == "circle"]


def test_points_item_thins_and_drops_nan():
    pts = np.c_[np.arange(5000.0), np.arange(5000.0)]
    pts[3] = np.nan
    it = points_item(pts, max_points=100)
    assert len(it["points"]) == 100 and all(math.isfinite(v) for p in it["points"] for v in p)


def test_json_safe_and_update_dict():
    assert json_safe({"a": math.nan, "b": [np.float64(1.5), np.int64(2)], "c": np.array([math.inf])}) == {
        "a": None,
        "b": [1.5, 2],
        "c": [None],
    }
    u = MonitorUpdate(t_s=1.0, fix=FixSummary(False, "no-marker", "x"), seq=3)
    d = u.to_dict()
    assert d["fix"]["x_mm"] is None and d["frame"] is None
    json.dumps(d, allow_nan=False)


def test_fake_source_moves_at_its_speed_and_stops(asset):
    src = make_fake(asset, speed_mm_per_s=2.0)
    x0, y0 = asset.pattern.design.centre_mm
    src.goto(x0 + 1.0, y0)
    u = src.step(0.1, 0.25)
    assert u.truth["x_mm"] == pytest.approx(x0 + 0.5)
    assert u.stages[0].axes[0].moving is True and u.stages[0].axes[0].target_mm == pytest.approx(x0 + 1)
    u = src.step(0.2, 10.0)
    assert u.truth["x_mm"] == pytest.approx(x0 + 1.0) and u.stages[0].axes[0].moving is False
    src.goto(x0, y0)
    src.step(0.3, 0.1)
    src.halt()
    u = src.step(0.4, 1.0)
    assert u.truth["x_mm"] == pytest.approx(x0 + 0.8)


@settings(max_examples=40, deadline=None)
@given(x=st.floats(allow_nan=True, allow_infinity=True), y=st.floats(allow_nan=True, allow_infinity=True))
def test_fake_goto_refuses_out_of_range(default_pattern, x, y):
    from spiralpos.web.fake_source import FakeSource

    src = FakeSource(default_pattern, rng=np.random.default_rng(0))
    ok = (
        all(math.isfinite(v) for v in (x, y))
        and 0 <= x <= default_pattern.screen.width_mm
        and 0 <= y <= default_pattern.screen.height_mm
    )
    if ok:
        src.goto(x, y)
        assert src.gotos == [(x, y)]
    else:
        with pytest.raises(LimitError):
            src.goto(x, y)
        assert src.gotos == []


def test_fake_rate_checked(default_pattern):
    from spiralpos.web.fake_source import FakeSource

    with pytest.raises(ConfigError):
        FakeSource(default_pattern, rng=np.random.default_rng(0), rate_hz=0)


def test_hub_reports_a_crashed_source():
    class Broken:
        name = "broken"
        simulated_stage = True

        def describe(self):
            return {}

        def run(self, publish, stop):
            publish(MonitorUpdate(t_s=0.0))
            raise RuntimeError("camera unplugged")

        def goto(self, x_mm, y_mm):
            pass

        def halt(self):
            pass

    hub = Hub(Broken())
    hub.ensure_started()
    hub._thread.join(5)
    assert hub.error == "RuntimeError: camera unplugged"
    assert hub.latest.seq == 1
    hub.stop()
