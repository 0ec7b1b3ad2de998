"""The monitor's adapter to the simulated rig (stage, twin camera, locator, controller)."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from spiralpos.errors import ConfigError, LimitError
from spiralpos.web.rig_source import RigSource, encode_frame


def collect(src, n, timeout_s=60.0):
    """Run the source until it has published n updates; return them."""
    out, stop = [], threading.Event()

    def publish(u):
        out.append(u)
        if len(out) >= n:
            stop.set()

    t = threading.Thread(target=src.run, args=(publish, stop), daemon=True)
    t.start()
    t.join(timeout_s)
    stop.set()
    t.join(10)
    assert len(out) >= n, f"only {len(out)} updates in {timeout_s} s"
    return out


@pytest.fixture(scope="module")
def real_src(default_pattern):
    return RigSource.simulated(default_pattern, rng=np.random.default_rng(3), calibration_frames=2)


def test_real_locator_on_the_twin(real_src, default_pattern):
    ups = collect(real_src, 3)
    first, u = ups[0], ups[-1]
    assert first.fix.status == "no_fix" and "calibrating" in first.fix.message and first.frame is None
    assert u.fix.success and u.frame_size_px == (1280, 1024)
    assert u.frame[:2] == b"\xff\xd8"  # JPEG
    # With the lattice offset calibrated on the twin the fix is on the truth to well within
    # a micrometre (without it, 8.8 um off in x on the paper's rig).
    assert math.hypot(u.fix.x_mm - u.truth["x_mm"], u.fix.y_mm - u.truth["y_mm"]) < 1e-3
    assert abs(u.details["lattice offset (um)"][0]) > 1.0
    assert u.fix.sigma_x_mm > 0 and math.isfinite(u.fix.sigma_theta_rad)
    roles = {it["role"] for it in u.overlay["items"]}
    assert "arm" in roles and "centre" in roles
    assert u.details["edge points"] > 0 and u.details["method"] == "production"
    st = u.stages[0]
    assert st.simulated and [a.name for a in st.axes] == ["x", "y"]
    assert st.axes[0].position_mm == pytest.approx(25.0) and st.axes[1].position_mm == pytest.approx(21.0)


def test_goto_runs_the_closed_loop(default_pattern):
    src = RigSource.simulated(default_pattern, rng=np.random.default_rng(4), locator="stub")
    lim = src.describe()["limits_mm"]
    with pytest.raises(LimitError):
        src.goto(lim["x"][1] + 5.0, 20.0)
    with pytest.raises(ConfigError):
        src.goto(math.nan, 20.0)
    src.goto(40.0, 20.0)
    ups = collect(src, 4)
    last = ups[-1]
    assert last.fix.x_mm == pytest.approx(40.0, abs=2e-3) and last.fix.y_mm == pytest.approx(20.0, abs=2e-3)
    assert math.hypot(last.truth["x_mm"] - 40.0, last.truth["y_mm"] - 20.0) < 2e-3
    assert "move to (40.0000, 20.0000) mm: ok" in last.details["last move"]
    assert last.stages[0].axes[0].position_mm != pytest.approx(25.0)


def test_halt_cancels_a_pending_move(default_pattern):
    src = RigSource.simulated(default_pattern, rng=np.random.default_rng(5), locator="stub")
    src.goto(60.0, 40.0)
    src.halt()
    ups = collect(src, 2)
    assert math.hypot(ups[-1].truth["x_mm"] - 60.0, ups[-1].truth["y_mm"] - 40.0) > 1.0


def test_create_checks_its_locator(default_pattern):
    with pytest.raises(ConfigError):
        RigSource.simulated(default_pattern, rng=np.random.default_rng(0), locator="magic")
    with pytest.raises(ConfigError):
        RigSource.simulated(default_pattern, rng=np.random.default_rng(0), calibration_frames=1)


def test_encode_frame_scales_16_bit():
    import cv2

    img = np.arange(64 * 64, dtype=np.uint16).reshape(64, 64) % 4096
    back = cv2.imdecode(np.frombuffer(encode_frame(img), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert back.shape == (64, 64) and back.max() >= 250


def test_a_hardware_session_needs_allow_hardware(default_pattern):
    """A session of kind 'grbl' (made of simulated devices here) counts as real hardware."""
    testclient = pytest.importorskip("starlette.testclient", reason="httpx is not installed")
    from spiralpos.control.rig import sim_rig
    from spiralpos.control.session import Session
    from spiralpos.web.app import WebOptions, create_app
    from spiralpos.web.pattern_asset import pattern_asset_from

    rig = sim_rig(8)
    rig.stage.enable()
    rig.camera.open()
    closed = []
    session = Session(
        rig.stage, rig.camera, rig.locate, rig.locator_name, rig.true_calibration(), rig.clock, "grbl", rig
    )
    session.close = lambda: closed.append(True)
    src = RigSource.from_session(session, default_pattern)
    assert src.simulated_stage is False and src.describe()["simulated_stage"] is False
    asset = pattern_asset_from(default_pattern)
    for allow_hw, code in ((False, 403), (True, 200)):
        app = create_app(asset, source=src, options=WebOptions(allow_control=True, allow_hardware=allow_hw))
        with testclient.TestClient(app, base_url="http://127.0.0.1") as c:
            assert c.post("/api/goto", json={"x_mm": 45.0, "y_mm": 25.0}).status_code == code
    ups = collect(src, 3)
    assert closed == [True]  # the devices are closed when the source stops
    assert ups[-1].stages[0].simulated is False
    assert math.hypot(ups[-1].truth["x_mm"] - 45.0, ups[-1].truth["y_mm"] - 25.0) < 2e-3
    session.calibration = None
    with pytest.raises(ConfigError):
        RigSource.from_session(session, default_pattern)
