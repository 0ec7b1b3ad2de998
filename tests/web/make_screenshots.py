"""Screenshots of the web pages for the docs: docs/img/web-monitor.png and web-display-*.png.

Run by hand (not a test): ``.venv/bin/python tests/web/make_screenshots.py``.  It serves the
default pattern and the simulated rig (twin camera, spiralpos.locate) on a free loopback
port, moves the stage twice from the monitor page so that the trace shows the steps, and
photographs the pages with Debian's chromium.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

from web._support import launch_chromium  # noqa: E402


def main() -> int:
    from playwright.sync_api import sync_playwright

    from spiralpos.web.app import WebOptions, create_app
    from spiralpos.web.pattern_asset import load_pattern_asset
    from spiralpos.web.rig_source import RigSource
    from spiralpos.web.server import ServerThread

    out = ROOT / "docs" / "img"
    out.mkdir(parents=True, exist_ok=True)
    asset = load_pattern_asset(None)
    src = RigSource.simulated(asset.pattern, rng=np.random.default_rng(2))
    app = create_app(asset, source=src, options=WebOptions(allow_control=True))
    with ServerThread(app) as srv, sync_playwright() as p:
        b = launch_chromium(p)
        page = b.new_context(viewport={"width": 1280, "height": 860}, color_scheme="light").new_page()
        page.goto(srv.url + "/monitor")
        page.wait_for_function("() => window.spiralposMonitor.updates >= 3", timeout=60_000)
        x0 = page.evaluate("window.spiralposMonitor.x_mm")
        y0 = page.evaluate("window.spiralposMonitor.y_mm")
        for dx, dy in ((0.6, 0.35), (0.25, 0.5)):
            page.fill("#goto-x", f"{x0 + dx:.4f}")
            page.fill("#goto-y", f"{y0 + dy:.4f}")
            page.click("#goto button[type=submit]")
            page.wait_for_function(f"() => Math.abs(window.spiralposMonitor.x_mm - {x0 + dx}) < 0.002", timeout=60_000)
            time.sleep(4)
        page.screenshot(path=str(out / "web-monitor.png"), full_page=True)
        print("wrote", out / "web-monitor.png")
        ctx = b.new_context(viewport={"width": 1280, "height": 720}, device_scale_factor=1)
        page = ctx.new_page()
        page.goto(srv.url + "/")
        page.wait_for_function("() => document.documentElement.dataset.state === 'mismatch'")
        page.keyboard.press("Escape")
        page.screenshot(path=str(out / "web-display-mismatch.png"))
        print("wrote", out / "web-display-mismatch.png")
        b.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
