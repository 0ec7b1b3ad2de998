"""Helpers of the web tests (fixtures are in conftest.py)."""

from __future__ import annotations

import os
import shutil

import numpy as np

CHROMIUM = os.environ.get("SPIRALPOS_CHROMIUM", "/usr/bin/chromium")
# Flags for Debian's chromium in a container (design notes, section 5);
# --force-color-profile=srgb keeps grey levels as they are in the PNG.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
    "--force-color-profile=srgb",
]


def chromium_path() -> str | None:
    if os.path.exists(CHROMIUM):
        return CHROMIUM
    return shutil.which("chromium")


def make_fake(asset, *, seed=7, **kw):
    from spiralpos.web.fake_source import FakeSource

    return FakeSource(asset.pattern, rng=np.random.default_rng(seed), **kw)


def launch_chromium(playwright, extra_args=()):
    return playwright.chromium.launch(
        executable_path=chromium_path(), headless=True, args=CHROMIUM_ARGS + list(extra_args)
    )
