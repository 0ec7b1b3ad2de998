"""The locate benchmark's per-pose generators and frame cache (no rendering: fast)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark_modules import load_benchmark


@pytest.fixture(scope="module")
def bench():
    return load_benchmark("locate")


@pytest.fixture(scope="module")
def twin(default_pattern):
    from spiralpos.twin import Twin

    return Twin(default_pattern)


def test_pose_pair_depends_on_seed_and_index_only(bench, default_pattern, twin):
    nominal = twin.camera.nominal_scale_mm_per_px
    fwd = [bench.pose_pair(i, 7, default_pattern, nominal) for i in range(12)]
    back = [bench.pose_pair(i, 7, default_pattern, nominal) for i in reversed(range(12))][::-1]
    for (p, m, r), (q, n, s) in zip(fwd, back):
        assert (p, m) == (q, n)
        assert r.integers(0, 2**62) == s.integers(0, 2**62)  # the frames' noise too
    assert [p for p, _, _ in fwd[:8]] == bench._special_poses(default_pattern, nominal)
    other = bench.pose_pair(9, 8, default_pattern, nominal)[0]
    assert other != fwd[9][0]
    for p, m, _ in fwd[8:]:
        assert 0 <= p.x_mm <= default_pattern.screen.width_mm and 0 <= p.y_mm <= default_pattern.screen.height_mm
        assert 0.9 * nominal <= p.scale_mm_per_px <= 1.1 * nominal
        assert 0 < np.hypot(m.x_mm - p.x_mm, m.y_mm - p.y_mm) < 0.1  # the ~10 um move
        assert m.scale_mm_per_px == p.scale_mm_per_px


def test_frame_cache_round_trip_and_refusals(bench, default_pattern, twin, tmp_path, rng):
    nominal = twin.camera.nominal_scale_mm_per_px
    settings = bench.render_settings(twin, 7)
    cache = bench.FrameCache(tmp_path, settings)
    frames = rng.integers(0, 256, (2, 16, 20), dtype=np.uint8)
    pose, moved, _ = bench.pose_pair(10, 7, default_pattern, nominal)
    cache.store(10, pose, moved, frames)
    with open(tmp_path / "poses.csv", "a") as fh:
        fh.write("11,1.0,2.0")  # a line cut short by a stop mid-write

    again = bench.FrameCache(tmp_path, settings)
    assert sorted(again.rows) == [10] and again.has(10) and not again.has(11)
    np.testing.assert_array_equal(again.load(10), frames)
    again.check(10, pose, moved)
    other, other_moved, _ = bench.pose_pair(10, 8, default_pattern, nominal)
    with pytest.raises(bench.CacheMismatch, match="pose 10"):
        again.check(10, other, other_moved)
    with pytest.raises(bench.CacheMismatch, match="seed"):
        bench.FrameCache(tmp_path, bench.render_settings(twin, 8))


def test_front_end_decimation_follows_the_period_and_the_lines():
    from spiralpos.locator.frontend import front_end_decimation

    assert front_end_decimation(15.0, 30.0) == 4  # the paper rig: a quarter period
    assert front_end_decimation(100.0, 200.0) == 8  # at most 8
    assert front_end_decimation(2.0, 4.0) == 1
    assert front_end_decimation(15.0, 6.0) == 2  # thin lines: >= 3 decimated px wide


def test_floor_passes_and_the_speed_report(bench, default_pattern, twin, rng):
    from spiralpos.locator import locate
    from spiralpos.pose import Pose

    frame = twin.render(Pose(30.1, 20.2, 0.3, 0.0052), rng).image
    fix = locate(frame, default_pattern)
    assert fix.ok
    got = bench._floor_blurs(frame, fix, default_pattern)
    assert got["ok"] and got["blur_ms"] > 0
    for key in ("decimation", "weighted", "sums36", "product12"):
        assert 0 < got[key] < 1e3 and np.isfinite(got[key]), key
    assert not bench._floor_blurs(frame, replace_status(fix), default_pattern)["ok"]
    row = {"blur_ms": got["blur_ms"], "cold": bench._fix_dict(fix), "track": None}
    text = "\n".join(bench._speed_report([row], [got], 30.0, 12.0))
    floor = got["decimation"] + got["weighted"] + got["sums36"]
    assert f"{floor:.2f} blurs before the front end" in text
    assert f"leaves {5 - floor:.2f} blurs" in text
    assert "Where a cold fix's time goes (median blurs per stage over its 1 ok fixes; the whole fix 30.0)" in text
    assert "lattice " in text and "spiral fit " in text
    assert "tracking fix's time" not in text  # no tracking fixes in these rows


def replace_status(fix):
    from spiralpos.locator.fix import no_fix

    return no_fix("test", method=fix.method, diagnostics=fix.diagnostics)


def test_speed_figure_is_drawn(bench, tmp_path):
    stages = {"plane": 0.1, "front end": 3.0, "lattice": 7.0, "spiral fit": 1.5, "total": 12.0}
    row = {
        "blur_ms": 1.0,
        "cold": {"status": "ok", "stages_ms": stages},
        "track": {"status": "ok", "stages_ms": stages},
    }
    floor = {"ok": True, "decimation": 0.4, "weighted": 1.2, "sums36": 2.8, "product12": 1.4}
    out = tmp_path / "speed.png"
    bench.speed_figure(out, [row], [floor])
    assert out.stat().st_size > 5000
    n, med = bench.stage_blurs([row], "track")
    assert n == 1 and med["lattice"] == 7.0 and "total" not in med
