"""Goto and halt through the monitor (issue 25): a goto while one runs is refused (409) or
supersedes it when asked and says so; halt ends the queued and the running move and no
stage command goes out after it; every bad body is a 4xx."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from spiralpos.web.app import MAX_BODY_BYTES, WebOptions, create_app
from spiralpos.web.rig_source import RigSource
from spiralpos.web.source import MoveBusyError

testclient = pytest.importorskip("starlette.testclient", reason="httpx is not installed")
BASE = "http://127.0.0.1:8000"


class Blocking:
    """The rig's locator, held at the first fix taken after a stage command, until released."""

    def __init__(self, src):
        self.src, self.inner = src, src._inner_locate
        self.entered, self.release = threading.Event(), threading.Event()

    def __call__(self, frame, prior=None):
        st = self.src._stage
        if self.src._running is not None and sum(st.steps_commanded) > 0 and not self.release.is_set():
            self.entered.set()
            assert self.release.wait(60)
        return self.inner(frame, prior)


def _start(src):
    stop = threading.Event()
    t = threading.Thread(target=src.run, args=(lambda u: None, stop), daemon=True)
    t.start()
    return t, stop


def test_goto_while_one_runs_then_halt_stops_everything(default_pattern):
    src = RigSource.simulated(default_pattern, rng=np.random.default_rng(21), locator="stub")
    blk = Blocking(src)
    src._inner_locate = blk
    t, stop = _start(src)
    try:
        src.goto(40.0, 30.0)  # A
        assert blk.entered.wait(60)  # A has sent its first command, now locating
        with pytest.raises(MoveBusyError, match="under way"):
            src.goto(35.0, 25.0)  # B, not asked to replace: refused, not dropped
        ans = src.goto(35.0, 25.0, replace=True)  # B supersedes A, and says so
        assert ans["superseded"] == [40.0, 30.0]
        ans = src.halt()  # halt while B waits (and A still runs)
        assert [35.0, 25.0] in ans["halted"]
        sent = list(src._stage.steps_commanded)
        blk.release.set()
        for _ in range(200):  # the worker goes back to idle fixes
            if src._running is None and src._pending is None:
                break
            threading.Event().wait(0.05)
        assert src._running is None and src._pending is None
        assert src._stage.steps_commanded == sent  # not one command after the halt
        assert src._last_move == "move stopped"
        truth = np.array(src._stage.true_position_mm())
        assert abs(truth[0] - 25.0) < 20  # it did not run B (or A) to the end
    finally:
        stop.set()
        t.join(10)


def test_halt_before_the_worker_takes_the_move_cancels_it(default_pattern):
    src = RigSource.simulated(default_pattern, rng=np.random.default_rng(22), locator="stub")
    src.goto(40.0, 30.0)
    src.goto(41.0, 30.0, replace=True)  # the two both used to answer ok; only one ran
    assert src.halt()["halted"] == [[41.0, 30.0]]
    t, stop = _start(src)
    try:
        for _ in range(100):
            if src._ctl.fixes.frames_grabbed >= 2:
                break
            threading.Event().wait(0.05)
        assert src._stage.steps_commanded == [0, 0]
    finally:
        stop.set()
        t.join(10)


def test_api_goto_busy_is_409_and_replace_says_superseded(asset):
    from ._support import make_fake

    src = make_fake(asset, speed_mm_per_s=0.001)
    app = create_app(asset, source=src, options=WebOptions(allow_control=True))
    x0, y0 = asset.pattern.design.centre_mm
    with testclient.TestClient(app, base_url=BASE) as c:
        r = c.post("/api/goto", json={"x_mm": x0 + 1, "y_mm": y0})
        assert r.status_code == 200 and r.json()["superseded"] is None
        r = c.post("/api/goto", json={"x_mm": x0 + 2, "y_mm": y0})
        assert r.status_code == 409 and "under way" in r.json()["error"]
        r = c.post("/api/goto", json={"x_mm": x0 + 2, "y_mm": y0, "replace": True})
        assert r.status_code == 200 and r.json()["superseded"] == [x0 + 1, y0]
        r = c.post("/api/halt", json={})
        assert r.status_code == 200 and r.json()["halted"] == [[x0 + 2, y0]]


@pytest.mark.parametrize(
    "body, code",
    [
        (b"[" * 100_000, 413),  # was a 500 RecursionError
        (b"[" * 3000, 422),  # under the size cap: depth cap
        (b'{"x_mm": 1, "y_mm": 2, "pad": "' + b"a" * (MAX_BODY_BYTES + 1) + b'"}', 413),
        (b'{"x_mm": true, "y_mm": 2}', 422),
        (b'{"x_mm": 1, "y_mm": 2, "replace": "yes"}', 422),
        (b'{"x_mm": 1e400, "y_mm": 2}', 422),
        (b"\xff\xfe", 422),
    ],
)
def test_bad_bodies_are_4xx(asset, body, code):
    from ._support import make_fake

    src = make_fake(asset)
    app = create_app(asset, source=src, options=WebOptions(allow_control=True))
    with testclient.TestClient(app, base_url=BASE) as c:
        r = c.post("/api/goto", content=body, headers={"content-type": "application/json"})
        assert r.status_code == code
        json.loads(r.text)
    assert src.gotos == []


def test_a_stop_that_reports_a_fault_is_a_503_with_the_reason(asset):
    from spiralpos.errors import DeviceError

    from ._support import make_fake

    src = make_fake(asset)

    def failing_halt():
        raise DeviceError("GRBL on /dev/x: stop ended in ALARM:3 (reset while in motion)")

    src.halt = failing_halt
    app = create_app(asset, source=src, options=WebOptions(allow_control=True))
    with testclient.TestClient(app, base_url=BASE) as c:
        r = c.post("/api/halt", json={})
    assert r.status_code == 503 and "ALARM:3" in r.json()["error"]
