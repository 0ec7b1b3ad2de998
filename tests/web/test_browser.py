"""The pages in a real browser: Debian's chromium, headless, driven by Playwright.

* the phone screen (568 x 320 CSS px at device scale factor 2): the screenshot is
  pattern.png, pixel for pixel;
* a 1920 x 1080 monitor at factor 1: the mismatch notice is shown, with both sizes and
  the command that renders a matching pattern — and that command's pattern, served at a
  real fractional device pixel ratio (2.625), is shown pixel for pixel;
* the monitor page: the position shown follows the (simulated) stage.
"""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest

from spiralpos.web.app import WebOptions, create_app
from spiralpos.web.server import ServerThread

from ._support import launch_chromium, make_fake

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def server(asset):
    src = make_fake(asset, rate_hz=15.0)
    app = create_app(asset, source=src, options=WebOptions(allow_control=True))
    with ServerThread(app) as srv:
        yield srv


def png_grey(png: bytes, region=(slice(None), slice(None))) -> np.ndarray:
    """The grey levels of a PNG (in ``region``), checking that they are grey there."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)[region]
    if img.ndim == 3:
        b, g, r = img[..., 0], img[..., 1], img[..., 2]
        assert np.array_equal(b, g) and np.array_equal(g, r), "a grey pattern stays grey"
        img = b
    return img


def open_display(page, url, *, wait_for_hint=False):
    """Load the pattern page; the hint goes by itself after 3 s, or at once on Escape."""
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url + "/")
    page.wait_for_function("() => document.documentElement.dataset.state !== undefined")
    if not wait_for_hint:
        page.keyboard.press("Escape")
    page.wait_for_selector("#hint", state="hidden", timeout=10_000)
    return errors


def display_state(page) -> dict:
    return page.evaluate("() => Object.assign({}, window.spiralposDisplay)")


def test_phone_screen_shows_the_pattern_pixel_for_pixel(browser, server, asset):
    ctx = browser.new_context(viewport={"width": 568, "height": 320}, device_scale_factor=2)
    page = ctx.new_page()
    errors = open_display(page, server.url, wait_for_hint=True)
    s = display_state(page)
    assert s["state"] == "exact", s
    assert s["viewport_device_px"] == [1136, 640] and s["image_device_px"] == [1136, 640]
    assert page.locator("#notice").is_hidden()
    # no scrollbars, nothing scrolled
    assert page.evaluate(
        "[document.documentElement.scrollWidth, document.documentElement.scrollHeight, scrollX, scrollY]"
    ) == [568, 320, 0, 0]
    shot = png_grey(page.screenshot())
    ctx.close()
    expect = png_grey(asset.png)
    assert shot.shape == expect.shape == (640, 1136)
    assert np.array_equal(shot, expect), f"{np.count_nonzero(shot != expect)} pixels differ"
    assert errors == []


def test_monitor_sized_screen_shows_the_mismatch(browser, server, asset):
    ctx = browser.new_context(viewport={"width": 1920, "height": 1080}, device_scale_factor=1)
    page = ctx.new_page()
    errors = open_display(page, server.url)
    s = display_state(page)
    assert s["state"] == "mismatch" and s["fits"] is False and s["one_to_one"] is True
    notice = page.locator("#notice")
    assert notice.is_visible()
    text = notice.inner_text()
    assert "1136 x 640" in text and "1920 x 1080 device px" in text
    assert "spiralpos pattern --for-screen 1920 1080 1 --ppi PPI --out DIR" in text
    assert page.locator("#extent").is_visible()  # where the pattern ends
    # Outside the notice and the extent line the pattern is still drawn one to one.
    png = page.screenshot()
    ctx.close()
    assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED).shape[:2] == (1080, 1920)
    region = (slice(4, 200), slice(4, 600))
    assert np.array_equal(png_grey(png, region), png_grey(asset.png, region))
    assert errors == []


def test_the_notice_command_renders_a_pattern_that_fits_a_fractional_dpr(playwright_or_skip, server, tmp_path):
    """A real device scale factor of 2.625 (an Android phone), not an emulated one."""
    from spiralpos.cli.main import main
    from spiralpos.web.pattern_asset import load_pattern_asset

    b = launch_chromium(playwright_or_skip, ["--force-device-scale-factor=2.625"])
    try:

        def page_at(url):
            ctx = b.new_context(no_viewport=True)
            page = ctx.new_page()
            # the window's size in CSS px, with the real (forced) scale factor kept (0)
            ctx.new_cdp_session(page).send(
                "Emulation.setDeviceMetricsOverride",
                {"width": 411, "height": 240, "deviceScaleFactor": 0, "mobile": False},
            )
            return ctx, page, open_display(page, url)

        ctx, page, errors = page_at(server.url)
        s = display_state(page)
        assert s["dpr"] == 2.625 and s["measured"] is True and s["state"] == "mismatch"
        cmd = (
            re.search(r"spiralpos pattern (--for-screen \S+ \S+ \S+) --ppi PPI", page.locator("#notice").inner_text())
            .group(1)
            .split()
        )
        ctx.close()
        assert main(["pattern", *cmd, "--ppi", "420", "--out", str(tmp_path)]) == 0
        fitted = load_pattern_asset(tmp_path)
        assert (fitted.width_px, fitted.height_px) == tuple(s["viewport_device_px"])

        with ServerThread(create_app(fitted)) as srv2:
            ctx, page, errors = page_at(srv2.url)
            s2 = display_state(page)
            shot = png_grey(page.screenshot())
            ctx.close()
        assert s2["state"] == "exact" and s2["measured"] is True, s2
        assert np.array_equal(shot, png_grey(fitted.png))
        assert errors == []
    finally:
        b.close()


def test_monitor_position_follows_the_stage(browser, server):
    ctx = browser.new_context(viewport={"width": 1280, "height": 900})
    page = ctx.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/monitor")
    page.wait_for_function("() => window.spiralposMonitor.updates >= 3", timeout=10_000)
    x0 = page.evaluate("window.spiralposMonitor.x_mm")
    text0 = page.locator("#fix-x").inner_text()
    assert re.fullmatch(r"\d+\.\d{4} mm", text0)
    assert page.locator("#goto").is_visible()
    page.fill("#goto-x", f"{x0 + 1.5:.3f}")
    page.fill("#goto-y", "20")
    page.click("#goto button[type=submit]")
    page.wait_for_function(f"() => window.spiralposMonitor.x_mm > {x0 + 1.4}", timeout=10_000)
    text1 = page.locator("#fix-x").inner_text()
    assert text1 != text0 and abs(float(text1.split()[0]) - (x0 + 1.5)) < 0.1
    assert page.locator("#link").inner_text() == "live"
    assert "going to" in page.locator("#goto-result").inner_text()
    # the frame was drawn (not the empty black canvas) and the stage table lists x and y
    lit = page.evaluate("""() => { const c = document.getElementById('frame');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0; for (let i = 0; i < d.length; i += 4) n += d[i] > 128; return n; }""")
    assert lit > 1000
    assert page.locator("#stages tr[data-axis=x]").count() == 1
    assert page.locator("#stages tr[data-axis=y]").count() == 1
    ctx.close()
    assert errors == []


def test_monitor_follows_the_simulated_rig(browser, asset):
    """The real chain: simulated stage, twin camera, spiralpos.locate, controller."""
    import numpy as np

    from spiralpos.web.rig_source import RigSource

    src = RigSource.simulated(asset.pattern, rng=np.random.default_rng(11), calibration_frames=2)
    app = create_app(asset, source=src, options=WebOptions(allow_control=True))
    with ServerThread(app) as srv:
        ctx = browser.new_context(viewport={"width": 1280, "height": 1000})
        page = ctx.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(srv.url + "/monitor")
        page.wait_for_function("() => window.spiralposMonitor.updates >= 2", timeout=30_000)
        x0 = page.evaluate("window.spiralposMonitor.x_mm")
        y0 = page.evaluate("window.spiralposMonitor.y_mm")
        page.fill("#goto-x", f"{x0 - 2.0:.4f}")
        page.fill("#goto-y", f"{y0 + 1.0:.4f}")
        page.click("#goto button[type=submit]")
        page.wait_for_function(
            f"() => Math.abs(window.spiralposMonitor.x_mm - {x0 - 2.0}) < 0.005 && "
            f"Math.abs(window.spiralposMonitor.y_mm - {y0 + 1.0}) < 0.005",
            timeout=60_000,
        )
        shown = float(page.locator("#fix-x").inner_text().split()[0])
        assert abs(shown - (x0 - 2.0)) < 0.005
        assert "spiralpos.locate" in page.locator("#source-name").inner_text()
        assert page.locator("#truth").is_visible()
        assert "arms used" in page.locator("#details").inner_text()
        err_um = float(page.locator("#err-x").inner_text().split()[0])
        assert abs(err_um) < 1.0
        ctx.close()
    assert errors == []
