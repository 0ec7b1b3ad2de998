"""The demo on the twin, plain and with faults (the paper's point)."""

from spiralpos.control.demo import run_demo


def test_demo_tour(tmp_path):
    calls = []
    r = run_demo(tmp_path, seed=1, progress=lambda i, n, m: calls.append((i, n, m)), locator="stub")
    assert r.ok and not r.faults
    assert r.plot_path.exists() and r.plot_path.stat().st_size > 10_000
    assert r.json_path.exists()
    assert all(m["true_error_um"] <= r.summary["tolerance_um"] for m in r.moves)
    assert calls[-1][0] == calls[-1][1] and len(r.lines) >= 3


def test_demo_faults_shows_the_drift(tmp_path):
    r = run_demo(tmp_path, faults=True, seed=2, locator="stub")
    assert r.ok and r.faults
    s = r.summary
    assert s["absolute_error_um"]["max"] <= s["tolerance_um"]
    assert s["dead_reckoning_error_um"]["before_power_cycle_max"] > 5.0
    assert s["dead_reckoning_error_um"]["after_power_cycle_max"] > 1000.0
    assert r.plot_path.name == "control-demo-faults.png" and r.plot_path.exists()
