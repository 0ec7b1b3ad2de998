"""The browser side of spiralpos: the pattern page for the positioning screen and a monitor.

* :mod:`.pattern_asset` — the chosen pattern.png / pattern.json, read once and served as bytes.
* :mod:`.source` — the small interface a live data source implements for the monitor
  (:class:`~.source.MonitorSource`, :class:`~.source.MonitorUpdate`) and the
  :class:`~.source.Hub` that fans its updates out to the browsers.
* :mod:`.fake_source` — a cheap stand-in source (tests, and a demo without the rig).
* :mod:`.rig_source` — the adapter to the simulated rig (stage, twin camera, locator).
* :mod:`.overlay` — the overlay JSON drawn over the camera frame.
* :mod:`.app` — the ASGI application (Starlette); :mod:`.server` — running it with uvicorn.

Nothing here is imported by the core; the web libraries are imported by :mod:`.app` and
:mod:`.server` only.
"""

__all__ = ["create_app", "WebOptions"]


def __getattr__(name):
    # The ASGI app pulls in Starlette: load it on first use, not on ``import spiralpos.web``.
    if name in __all__:
        from . import app

        return getattr(app, name)
    raise AttributeError(f"module 'spiralpos.web' has no attribute {name!r}")
