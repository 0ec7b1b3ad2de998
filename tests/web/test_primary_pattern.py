"""A single-primary pattern on the display page: its RGB pattern.png served and shown
pixel for pixel, as the white pattern's grey one is."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from spiralpos.pattern import Pattern
from spiralpos.web.app import WebOptions, create_app
from spiralpos.web.pattern_asset import load_pattern_asset, pattern_asset_from

testclient = pytest.importorskip("starlette.testclient", reason="httpx is not installed")


@pytest.fixture(scope="module")
def green_dir(tmp_path_factory, default_pattern):
    pat = Pattern(default_pattern.screen, default_pattern.design, primary="green")
    pat.__dict__["framebuffer"] = default_pattern.framebuffer  # the same design
    d = tmp_path_factory.mktemp("green")
    pat.save(d)
    return d


def _decode(png: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)


def test_green_pattern_png_is_served_byte_for_byte(green_dir, default_pattern):
    asset = load_pattern_asset(green_dir)
    app = create_app(asset, source=None, options=WebOptions())
    with testclient.TestClient(app, base_url="http://127.0.0.1:8000") as c:
        r = c.get("/pattern.png")
        js = c.get("/pattern.json").json()
    assert r.status_code == 200 and r.content == (green_dir / "pattern.png").read_bytes()
    img = _decode(r.content)
    assert img.shape == (640, 1136, 3)
    np.testing.assert_array_equal(img[..., 1], default_pattern.framebuffer)
    assert not img[..., 0].any() and not img[..., 2].any()
    assert js["pattern"]["primary"] == "green" and js["screen"]["subpixel_layout"] == "rgb-stripe"


def test_in_memory_asset_of_a_green_pattern_is_rgb(green_dir):
    asset = load_pattern_asset(green_dir)
    again = pattern_asset_from(asset.pattern)
    np.testing.assert_array_equal(_decode(again.png), asset.pattern.display_image)


@pytest.mark.browser
def test_phone_screen_shows_the_green_pattern_pixel_for_pixel(browser, green_dir):
    from spiralpos.web.server import ServerThread

    asset = load_pattern_asset(green_dir)
    with ServerThread(create_app(asset, source=None, options=WebOptions())) as srv:
        ctx = browser.new_context(viewport={"width": 568, "height": 320}, device_scale_factor=2)
        page = ctx.new_page()
        page.goto(srv.url + "/")
        page.wait_for_function("() => document.documentElement.dataset.state !== undefined")
        page.keyboard.press("Escape")
        page.wait_for_selector("#hint", state="hidden", timeout=10_000)
        state = page.evaluate("() => Object.assign({}, window.spiralposDisplay)")
        shot = _decode(page.screenshot())[..., :3]
        ctx.close()
    assert state["state"] == "exact", state
    expect = _decode(asset.png)
    assert shot.shape == expect.shape == (640, 1136, 3)
    assert np.array_equal(shot, expect), f"{np.count_nonzero(np.any(shot != expect, axis=2))} pixels differ"
