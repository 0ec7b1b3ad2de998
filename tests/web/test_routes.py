"""Routes and security of the web app, without a browser (Starlette's TestClient)."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from spiralpos.web.app import CSP, STATIC_TYPES, WebOptions, create_app

from ._support import make_fake

testclient = pytest.importorskip("starlette.testclient", reason="httpx is not installed")
BASE = "http://127.0.0.1:8000"


def client(asset, source=None, **opts):
    app = create_app(asset, source=source, options=WebOptions(**opts))
    return testclient.TestClient(app, base_url=BASE)


@pytest.fixture
def plain(asset):
    with client(asset) as c:
        yield c


def test_pages_and_pattern_are_served(plain, pattern_dir):
    for path in ("/", "/display"):
        r = plain.get(path)
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/html")
        assert 'src="/pattern.png"' in r.text
    r = plain.get("/monitor")
    assert r.status_code == 200 and "spiralpos monitor" in r.text
    png = plain.get("/pattern.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content == (pattern_dir / "pattern.png").read_bytes()  # byte for byte
    js = plain.get("/pattern.json")
    assert js.json()["screen"]["width_px"] == 1136
    assert js.content == (pattern_dir / "pattern.json").read_bytes()


def test_default_pattern_when_none_given(default_pattern):
    from spiralpos.web.pattern_asset import load_pattern_asset

    a = load_pattern_asset(None)
    with client(a) as c:
        img = cv2.imdecode(np.frombuffer(c.get("/pattern.png").content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape == (640, 1136) and np.array_equal(img, default_pattern.framebuffer)


def test_every_static_asset_and_nothing_else(plain):
    from importlib import resources

    folder = resources.files("spiralpos.web").joinpath("static")
    names = sorted(e.name for e in folder.iterdir() if e.is_file())
    assert {
        "display.html",
        "display.js",
        "display.css",
        "monitor.html",
        "monitor.js",
        "monitor.css",
        "display.webmanifest",
    } <= set(names)
    for name in names:
        r = plain.get(f"/static/{name}")
        assert r.status_code == 200, name
        assert r.headers["content-type"] == STATIC_TYPES[name[name.rfind(".") :]]
        assert r.content == folder.joinpath(name).read_bytes()
    for name in ("__init__.py", "app.py", "missing.js", "DISPLAY.HTML"):
        assert plain.get(f"/static/{name}").status_code == 404


def test_security_headers(plain):
    r = plain.get("/")
    assert r.headers["content-security-policy"] == CSP
    assert "script-src 'self'" in CSP and "unsafe-inline" not in CSP
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["x-frame-options"] == "DENY"


def test_foreign_host_header_is_refused(asset):
    # A loopback server answers to loopback names only (DNS rebinding).
    with client(asset) as c:
        assert c.get("/", headers={"host": "evil.example:8000"}).status_code == 400
        assert c.get("/", headers={"host": "localhost:8000"}).status_code == 200
        assert c.get("/", headers={"host": "[::1]:8000"}).status_code == 200
    with client(asset, allowed_hosts=("localhost", "192.0.2.7")) as c:
        assert c.get("/", headers={"host": "192.0.2.7:8000"}).status_code == 200
        assert c.get("/", headers={"host": "evil.example:8000"}).status_code == 400
    from spiralpos.errors import ConfigError

    with pytest.raises(ConfigError, match="no wildcard"):
        WebOptions(allowed_hosts=("*",))


def test_no_source_means_no_live_api(plain):
    for path in ("/api/state", "/api/events", "/api/frame"):
        r = plain.get(path)
        assert r.status_code == 404 and "no live source" in r.json()["error"]
    cfg = plain.get("/api/config").json()
    assert cfg["monitor"] is None and cfg["control"]["enabled"] is False
    assert cfg["pattern"]["width_px"] == 1136 and cfg["pattern"]["height_px"] == 640


def test_state_and_frame_from_the_source(asset):
    src = make_fake(asset)
    with client(asset, src) as c:
        c.get("/api/state")  # starts the source
        for _ in range(200):
            st_ = c.get("/api/state").json()
            if st_["update"] is not None:
                break
            import time

            time.sleep(0.02)
        u = st_["update"]
        assert u["seq"] >= 1 and u["fix"]["success"] is True
        assert abs(u["fix"]["x_mm"] - asset.pattern.design.centre_mm[0]) < 0.01
        assert u["stages"][0]["simulated"] is True
        assert [a["name"] for a in u["stages"][0]["axes"]] == ["x", "y"]
        assert u["overlay"]["version"] == 1 and u["overlay"]["frame_px"] == [320, 256]
        f = c.get("/api/frame")
        assert f.status_code == 200 and f.headers["content-type"] == "image/png"
        img = cv2.imdecode(np.frombuffer(f.content, np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == (256, 320)
        assert len(st_["trace"]) >= 1


# --- control endpoints ------------------------------------------------------------------

GOTO = {"x_mm": 40.0, "y_mm": 20.0}


def test_control_endpoints_do_not_exist_without_allow_control(asset):
    src = make_fake(asset)
    with client(asset, src) as c:
        for path in ("/api/goto", "/api/halt"):
            assert c.post(path, json=GOTO).status_code == 404
            assert c.get(path).status_code == 404
        # --allow-hardware alone does not create them either
    with client(asset, src, allow_hardware=True) as c:
        assert c.post("/api/goto", json=GOTO).status_code == 404
    assert src.gotos == []


def test_control_moves_a_simulated_stage(asset):
    src = make_fake(asset)
    with client(asset, src, allow_control=True) as c:
        assert c.get("/api/config").json()["control"]["enabled"] is True
        r = c.post("/api/goto", json=GOTO)
        assert r.status_code == 200 and r.json()["target_mm"] == [40.0, 20.0]
        assert c.post("/api/halt", json={}).status_code == 200
        assert c.get("/api/goto").status_code == 405
    assert src.gotos == [(40.0, 20.0)]


def test_hardware_stage_needs_allow_hardware(asset):
    hw = make_fake(asset, simulated_stage=False)
    with client(asset, hw, allow_control=True) as c:
        for path in ("/api/goto", "/api/halt"):
            r = c.post(path, json=GOTO)
            assert r.status_code == 403 and "--allow-hardware" in r.json()["error"]
        cfg = c.get("/api/config").json()["control"]
        assert cfg["enabled"] is False and "--allow-hardware" in cfg["reason"]
    assert hw.gotos == []
    with client(asset, hw, allow_control=True, allow_hardware=True) as c:
        assert c.post("/api/goto", json=GOTO).status_code == 200
    assert hw.gotos == [(40.0, 20.0)]


def test_control_refuses_cross_site_and_non_json(asset):
    src = make_fake(asset)
    with client(asset, src, allow_control=True) as c:
        r = c.post("/api/goto", json=GOTO, headers={"origin": "http://evil.example"})
        assert r.status_code == 403
        assert c.post("/api/goto", json=GOTO, headers={"origin": "http://127.0.0.1:8000"}).status_code == 200
        # a plain HTML form can post text/plain or urlencoded without a preflight: refused
        r = c.post("/api/goto", content=json.dumps(GOTO), headers={"content-type": "text/plain"})
        assert r.status_code == 415
        r = c.post("/api/goto", data={"x_mm": "1", "y_mm": "2"})
        assert r.status_code == 415
    assert src.gotos == [(40.0, 20.0)]


@pytest.mark.parametrize(
    "body",
    [
        '{"x_mm": NaN, "y_mm": 1}',
        '{"x_mm": 1}',
        "[1, 2]",
        "{",
        '{"x_mm": "a", "y_mm": 1}',
        '{"x_mm": Infinity, "y_mm": 1}',
        '{"x_mm": 1e400, "y_mm": 1}',
    ],
)
def test_bad_goto_bodies(asset, body):
    src = make_fake(asset)
    with client(asset, src, allow_control=True) as c:
        r = c.post("/api/goto", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert src.gotos == []


def test_goto_outside_the_stage_range_is_refused(asset):
    src = make_fake(asset)
    with client(asset, src, allow_control=True) as c:
        r = c.post("/api/goto", json={"x_mm": 500.0, "y_mm": 10.0})
    assert r.status_code == 422 and "outside" in r.json()["error"]
    assert src.gotos == []


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    body=st.recursive(
        st.none() | st.booleans() | st.floats(allow_nan=True) | st.text(max_size=5),
        lambda ch: st.lists(ch, max_size=3) | st.dictionaries(st.sampled_from(["x_mm", "y_mm", "z"]), ch, max_size=3),
        max_leaves=6,
    )
)
def test_goto_never_fails_on_any_json(asset, body):
    src = make_fake(asset)
    with client(asset, src, allow_control=True) as c:
        r = c.post("/api/goto", content=json.dumps(body), headers={"content-type": "application/json"})
    assert r.status_code in (200, 422)
    if r.status_code == 200:
        ((x, y),) = src.gotos
        assert math.isfinite(x) and math.isfinite(y)
        assert 0 <= x <= asset.pattern.screen.width_mm and 0 <= y <= asset.pattern.screen.height_mm
    else:
        assert src.gotos == []


@pytest.mark.parametrize(
    "png", ["../../../../../etc/passwd", "/dev/zero", "sub/pattern.png", "fifo.png", "big.png", "wrong.png"]
)
def test_pattern_png_stays_in_its_folder_and_is_bounded(tmp_path, pattern_dir, png):
    """'png': '/dev/zero' read without bound and '../../etc/passwd' was served as /pattern.png."""
    import os
    import shutil
    import struct

    from spiralpos.errors import PatternFileError
    from spiralpos.web.pattern_asset import load_pattern_asset

    d = tmp_path / "pat"
    shutil.copytree(pattern_dir, d)
    (d / "sub").mkdir()
    shutil.copy(d / "pattern.png", d / "sub" / "pattern.png")
    os.mkfifo(d / "fifo.png")
    ihdr = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR"
    (d / "big.png").write_bytes(ihdr + struct.pack(">II", 30000, 30000) + b"\x08\x00\x00\x00\x00")
    (d / "wrong.png").write_bytes(ihdr + struct.pack(">II", 100, 100) + b"\x08\x00\x00\x00\x00")
    js = json.loads((d / "pattern.json").read_text())
    js["png"] = png
    (d / "pattern.json").write_text(json.dumps(js))
    with pytest.raises(PatternFileError) as ei:
        load_pattern_asset(d)
    assert "\n" not in str(ei.value)


def test_a_deep_or_huge_pattern_json_is_one_line(tmp_path):
    from spiralpos.errors import PatternFileError
    from spiralpos.web.pattern_asset import load_pattern_asset

    (tmp_path / "pattern.json").write_text("[" * 100_000)
    with pytest.raises(PatternFileError, match="nested"):
        load_pattern_asset(tmp_path)
    (tmp_path / "pattern.json").write_text(json.dumps({"pattern": {"zones": [{}] * 1_000_000}}))
    with pytest.raises(PatternFileError, match="more than"):  # over the 1 MB cap
        load_pattern_asset(tmp_path)
    (tmp_path / "pattern.json").write_text(json.dumps({"pattern": {"zones": [{}] * 5000}}))
    with pytest.raises(PatternFileError, match="5000 zones, more than 1000"):
        load_pattern_asset(tmp_path)


def test_a_pattern_json_field_of_the_wrong_kind_is_one_line(tmp_path, pattern_dir):
    import shutil

    from spiralpos.errors import PatternFileError
    from spiralpos.web.pattern_asset import load_pattern_asset

    d = tmp_path / "pat"
    shutil.copytree(pattern_dir, d)
    js = json.loads((d / "pattern.json").read_text())
    js["pattern"]["centre_mm"] = "ab"  # a traceback from display before
    (d / "pattern.json").write_text(json.dumps(js))
    with pytest.raises(PatternFileError) as ei:
        load_pattern_asset(d)
    assert "\n" not in str(ei.value)
