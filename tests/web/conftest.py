"""Fixtures of the web tests: a saved pattern, its asset, and chromium driven by Playwright."""

from __future__ import annotations

import pytest

from ._support import chromium_path, launch_chromium


@pytest.fixture(scope="session")
def pattern_dir(tmp_path_factory, default_pattern):
    """The default pattern saved as pattern.png + pattern.json, as `spiralpos pattern` does."""
    d = tmp_path_factory.mktemp("pattern")
    default_pattern.save(d)
    return d


@pytest.fixture(scope="session")
def asset(pattern_dir):
    from spiralpos.web.pattern_asset import load_pattern_asset

    return load_pattern_asset(pattern_dir)


@pytest.fixture(scope="module")
def playwright_or_skip():
    if chromium_path() is None:
        pytest.skip("chromium is not installed (apt-get install -y chromium); browser tests skipped")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    with sync_api.sync_playwright() as p:
        yield p


@pytest.fixture(scope="module")
def browser(playwright_or_skip):
    b = launch_chromium(playwright_or_skip)
    yield b
    b.close()
